"""Worker processes that never outlive their parent, and pools stopped without leftovers.

Shared by the sweep runner's local executor and the scene's parallel runs.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterable
from typing import Any

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(parent: int) -> None:
    """Make this worker exit when its parent process `parent` is gone, however it ended.

    On Linux the kernel sends SIGKILL the moment the parent dies (prctl PR_SET_PDEATHSIG;
    a kernel running in numba holds the GIL, so no Python thread could notice in time).
    Elsewhere a watchdog thread checks the parent once a second.
    """
    import sys

    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0:
                if os.getppid() != parent:  # it died before the call
                    os._exit(1)
                return
        except (OSError, AttributeError):  # pragma: no cover - no usable libc
            pass

    def watch() -> None:  # pragma: no cover - non-Linux fallback
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="engagerl-parent-watch", daemon=True).start()


def worker_init(parent: int) -> None:
    """Initialiser of a spawned worker: Ctrl-C is left to the parent, SIGTERM exits, the
    worker dies with `parent`, and numba runs one thread (the parent runs one worker a core)."""
    # The parent handles Ctrl-C (a terminal sends SIGINT to the whole process group)
    # and stops the workers itself; SIGTERM keeps its default action (exit).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    die_with_parent(parent)
    import numba

    numba.set_num_threads(1)




def stop_pool(pool: Any, *, graceful: bool, procs: Iterable[Any] = ()) -> None:
    """Shut a ``ProcessPoolExecutor`` down. Graceful: wait for the running work. Otherwise
    its worker processes (and `procs`) are terminated, then killed after 2 s: none outlives
    this call."""
    every = list({id(p): p for p in [*procs, *(getattr(pool, "_processes", None) or {}).values()]
                  }.values())
    if graceful:
        pool.shutdown(wait=True, cancel_futures=True)
        return
    pool.shutdown(wait=False, cancel_futures=True)
    for p in every:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + 2.0
    for p in every:
        p.join(max(0.0, deadline - time.monotonic()))
    for p in every:
        if p.is_alive():
            p.kill()
            p.join(1.0)
