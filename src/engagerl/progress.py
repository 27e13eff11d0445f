"""Progress on long commands: a bar on a terminal, and a word while the kernel compiles."""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable, Iterator


def wants_progress(no_progress: bool = False) -> bool:
    """A bar only where a person watches: stderr is a terminal and not ``--no-progress``."""
    return not no_progress and sys.stderr.isatty()


@contextlib.contextmanager
def progress_bar(total: int, desc: str, enabled: bool, unit: str = "run"
                 ) -> Iterator[Callable[[int], None]]:
    """Yield ``advance(n)``; draws a tqdm bar when `enabled` and tqdm is installed."""
    bar = None
    if enabled:
        try:
            from tqdm import tqdm
        except ModuleNotFoundError:  # tqdm comes with the repro/sweep extras
            bar = None
        else:
            bar = tqdm(total=total, desc=desc, unit=unit, unit_scale=True, file=sys.stderr,
                       dynamic_ncols=True, leave=False)
    try:
        yield (bar.update if bar is not None else (lambda n: None))
    finally:
        if bar is not None:
            bar.close()


@contextlib.contextmanager
def compile_notice(enabled: bool = True, after: float = 1.0) -> Iterator[None]:
    """Say what is happening when a call takes more than `after` seconds: on a fresh install
    the first call compiles the kernel (about 30 s, once; later processes load the cache)."""
    timer = None
    if enabled:
        timer = threading.Timer(after, lambda: print(
            "compiling the kernel (first use after an install or update, about 30 s; "
            "later runs load it from the cache) ...", file=sys.stderr, flush=True))
        timer.daemon = True
        timer.start()
    try:
        yield
    finally:
        if timer is not None:
            timer.cancel()
