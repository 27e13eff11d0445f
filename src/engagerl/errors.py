"""Errors that mean "the user asked for something invalid" (exit status 2, no traceback)."""


class UsageError(ValueError):
    """Bad input from a user: the message says what is wrong and what is valid."""
