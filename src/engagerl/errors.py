"""Errors that mean "the user asked for something invalid" (exit status 2, no traceback)."""


class UsageError(ValueError):
    """Bad input from a user: the message says what is wrong and what is valid."""


class Terminated(KeyboardInterrupt):
    """SIGTERM turned into an exception (``timeout``, SLURM and systemd send it), so that
    it unwinds like Ctrl-C: workers are stopped and temporary files removed."""


def os_error_line(exc: OSError) -> str:
    """One line for an operating-system error a user can cause or fix (disk full,
    read-only file system, permissions), naming the file."""
    import errno

    where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
    hint = {
        errno.ENOSPC: "the disk is full; free some space and run the command again",
        errno.EDQUOT: "the disk quota is exceeded; free some space and run the command again",
        errno.EROFS: "the file system is read-only; choose another location",
        errno.EACCES: "permission denied; choose a location you can write to",
        errno.EPERM: "operation not permitted (an immutable file or directory?); "
                     "choose another location",
        errno.ENOENT: "no such file or directory",
        errno.EISDIR: "is a directory",
        errno.ENOTDIR: "a part of the path is not a directory",
    }.get(exc.errno or 0, exc.strerror or str(exc))
    return f"{hint}{where}"
