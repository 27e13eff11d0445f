"""Progress on long commands: a bar on a terminal, and a notice while a kernel compiles."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterator
from typing import TextIO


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


COMPILE_SECONDS = {
    "engagerl.kernels.scalar.simulate_batch": 40,
    "engagerl.kernels.scalar.run_agent": 40,
    "engagerl.kernels.scalar.drive_task": 10,
    "engagerl.kernels.lockstep.softmax._block_loop": 140,
    "engagerl.kernels.lockstep.ktd.simulate_lockstep_ktd": 110,
}
"""About how long each kernel takes to compile on the project's 2-core machine, measured by
``python benchmarks/cold_start.py`` (the scalar loop 37-45 s, the softmax block loop
137 s, the Kalman one 114 s, with the machine shared); a kernel not listed is said to
take "up to a few minutes"."""

_notices: list[object] = []


def compile_listener(stream: TextIO | None = None) -> object:
    """A Numba event listener that writes, to `stream` (stderr by default), a line when one
    of the project's kernels starts to compile (its name, and for about how long) and one
    when it is done; kernels it compiles inside a kernel are part of that one."""
    import time

    import numba.core.event as ev

    class Notices(ev.Listener):
        depth = 0
        started = 0.0
        name = ""

        def on_start(self, event: ev.Event) -> None:
            self.depth += 1
            if self.depth != 1:
                return
            func = event.data["dispatcher"].py_func
            self.name = f"{func.__module__ or 'engagerl.generated'}.{func.__qualname__}"
            self.started = time.perf_counter()
            if self.name.startswith("engagerl."):
                about = COMPILE_SECONDS.get(self.name)
                eta = f"about {about} s" if about else "up to a few minutes"
                print(f"engagerl: compiling {self.name.removeprefix('engagerl.')} "
                      f"({eta} on a 2-core machine; once after an install or update, "
                      f"then loaded from the cache) ...", file=stream or sys.stderr, flush=True)

        def on_end(self, event: ev.Event) -> None:
            self.depth -= 1
            if self.depth == 0 and self.name.startswith("engagerl."):
                print(f"engagerl: compiled {self.name.removeprefix('engagerl.')} in "
                      f"{time.perf_counter() - self.started:.0f} s", file=stream or sys.stderr,
                      flush=True)

    return Notices()


def install_compile_notices() -> None:
    """From now on, say on stderr (terminal or not) when one of the project's kernels
    compiles (:func:`compile_listener`): on a fresh install, or after an update, the first
    command that needs a kernel compiles it, and later ones load Numba's cache. Once per
    process; ``ENGAGERL_COMPILE_NOTICES=0`` in the environment turns the notices off."""
    if not _notices and os.environ.get("ENGAGERL_COMPILE_NOTICES", "1") != "0":
        import numba.core.event as ev

        _notices.append(compile_listener())
        ev.register("numba:compile", _notices[0])
