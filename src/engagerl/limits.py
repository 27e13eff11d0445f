"""Sizes checked by arithmetic before memory is taken.

Every batch, trace, task schedule and sweep plan computes the bytes it will need and asks
:func:`check_memory` before allocating, so a request that cannot fit is refused at once with
one line giving the size and the limit, not after minutes of swapping or a ``MemoryError``.
The limit is ``ENGAGERL_MAX_MEMORY`` (bytes, or with a suffix K, M, G, T: ``8G``) when set,
otherwise 80 % of the memory available when the check runs.
"""

from __future__ import annotations

import os

from engagerl.errors import UsageError

ENV_VAR = "ENGAGERL_MAX_MEMORY"
MAX_LINE_BYTES = 128 * 1024
"""The longest line a text input (a log, a tracker's recording) may have. Every line the
project writes is far shorter (an OpenFace frame of 714 columns is about 6 KiB; a session log
row with 2000 yaw samples about 20 KiB), so a longer one is a wrong or damaged file, refused
when it is met instead of read whole (a 50 MB line, a sparse file with no line break)."""
MAX_TEXT_BYTES = 16 * 2**20
"""The largest text file read whole (a sweep file, a preset file); logs and recordings are
read line by line instead."""
REWARD_LIMIT = 1e6
"""Rewards a log may hold, as the server takes (``engagerl.serve.app.REWARD_LIMIT``): the
rules' sums of squared rewards stay finite far beyond this, and no task's reward comes near."""
YAW_LIMIT = 180.0
"""Yaw angles are degrees in [-180, 180] (as the server takes them)."""
_SUFFIX = {"": 1, "B": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def parse_bytes(text: str) -> int:
    """``"8G"`` -> 8589934592; plain integers are bytes."""
    t = text.strip().upper().removesuffix("IB").removesuffix("B")
    unit = t[-1:] if t[-1:] in _SUFFIX else ""
    number = t[: len(t) - len(unit)] if unit else t
    try:
        value = float(number) * _SUFFIX[unit]
    except ValueError:
        raise UsageError(f"{ENV_VAR}={text!r} is not a size; give bytes or e.g. 512M, 8G"
                         ) from None
    if not value > 0 or value == float("inf"):
        raise UsageError(f"{ENV_VAR}={text!r} must be a positive size")
    return int(value)


def available_memory() -> int:
    """Bytes of memory available to new allocations (MemAvailable on Linux)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:  # pragma: no cover - not Linux
        pass
    try:  # pragma: no cover
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):  # pragma: no cover
        return 2**34


def memory_limit() -> tuple[int, str]:
    """(limit in bytes, where it comes from)."""
    text = os.environ.get(ENV_VAR)
    if text:
        return parse_bytes(text), f"set by {ENV_VAR}"
    return int(0.8 * available_memory()), f"80 % of available memory; set {ENV_VAR} to change it"


def format_bytes(n: float) -> str:
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def check_memory(nbytes: float, what: str, hint: str = "") -> None:
    """Refuse `what` if it needs more than the memory limit (one line, with both sizes)."""
    limit, source = memory_limit()
    if nbytes > limit:
        raise UsageError(f"{what} needs {format_bytes(nbytes)} of memory, more than the limit "
                         f"of {format_bytes(limit)} ({source})" + (f"; {hint}" if hint else ""))
