"""Executors: run work units and hand back their results, in completion order.

* :class:`InProcessExecutor`: in this process, one numba thread (``--workers 1``).
* :class:`LocalExecutor`: a pool of spawned local processes, one numba thread each. A worker
  that dies is replaced and its chunks are run again (at most ``max_restarts`` times).
* :class:`DaskExecutor`: a running Dask distributed cluster (``--scheduler tcp://...``). Dask
  reschedules the chunks of a worker that dies; results travel back to this process, which
  alone writes files, so the cluster needs no shared file system.

Every executor runs :func:`run_unit`, and a run's random streams depend only on its global
run id, so all of them give the same numbers, bit for bit.
"""

from __future__ import annotations

import os
import signal
import socket
import threading
from collections.abc import Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from engagerl import __version__
from engagerl.errors import UsageError
from engagerl.sweep.plan import WorkUnit


@dataclass(frozen=True)
class UnitResult:
    """Per-run outputs of one work unit (setting-major, ``runs`` per setting)."""

    start: int
    stop: int
    digest: str
    engagement: np.ndarray
    reward: np.ndarray
    seconds: float
    """time spent in the engine"""
    agent_steps: int
    version: str
    host: str


_ENGINE_LOCK = threading.Lock()
_LAYER_CHECKED = False
_SERIALISE = True


def run_unit(unit: WorkUnit, threads: int = 1) -> UnitResult:
    """Run one chunk through the batched engine with `threads` numba threads.

    Concurrent calls in one process (a Dask worker with several threads) run side by side
    when numba's threading layer is thread-safe, and one at a time when it is not (workqueue).
    """
    global _LAYER_CHECKED, _SERIALISE
    import numba

    from engagerl.engine import simulate

    def call() -> Any:
        limit = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
        numba.set_num_threads(max(1, min(threads, limit)))
        return simulate(unit.model, unit.run_params(), runs=unit.n_settings * unit.runs,
                        seed=unit.seed, task=unit.task, run_ids=unit.run_ids(),
                        agent=unit.agent)

    if _SERIALISE:
        with _ENGINE_LOCK:
            res = call()
            if not _LAYER_CHECKED:
                _LAYER_CHECKED = True
                _SERIALISE = numba.threading_layer() == "workqueue"
    else:
        res = call()
    return UnitResult(unit.start, unit.stop, unit.digest, res.mean_engagement, res.mean_reward,
                      res.seconds, unit.agent_steps, __version__, socket.gethostname())


class Executor(Protocol):
    """Runs units; yields (unit, result) as each finishes."""

    description: str

    def run(self, units: Iterable[WorkUnit]) -> Iterator[tuple[WorkUnit, UnitResult]]: ...

    def close(self) -> None: ...


class InProcessExecutor:
    def __init__(self) -> None:
        self.description = "in-process (1 worker)"
        self.workers = 1

    def run(self, units: Iterable[WorkUnit]) -> Iterator[tuple[WorkUnit, UnitResult]]:
        import numba

        before = numba.get_num_threads()
        try:
            for u in units:
                yield u, run_unit(u, 1)
        finally:
            numba.set_num_threads(before)

    def close(self) -> None:
        pass


def _worker_init() -> None:
    # The parent handles Ctrl-C (it cancels what is queued; running chunks finish).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import numba

    numba.set_num_threads(1)


class LocalExecutor:
    """Spawned worker processes (spawn: the OpenMP layer of numba is not fork-safe)."""

    def __init__(self, workers: int, *, max_restarts: int = 3) -> None:
        if workers < 1:
            raise UsageError(f"--workers={workers} must be >= 1")
        self.workers = workers
        self.max_restarts = max_restarts
        self.restarts = 0
        self.description = f"local processes ({workers} workers)"
        self._pool: ProcessPoolExecutor | None = None

    def _new_pool(self) -> ProcessPoolExecutor:
        import multiprocessing as mp

        return ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"),
                                   initializer=_worker_init)

    def run(self, units: Iterable[WorkUnit]) -> Iterator[tuple[WorkUnit, UnitResult]]:
        todo = iter(units)
        window = 2 * self.workers
        inflight: dict[Future[UnitResult], WorkUnit] = {}
        retry: list[WorkUnit] = []
        pool = self._pool = self._new_pool()
        try:
            while True:
                broken = False
                while len(inflight) < window:
                    u = retry.pop() if retry else next(todo, None)
                    if u is None:
                        break
                    try:
                        inflight[pool.submit(run_unit, u, 1)] = u
                    except BrokenProcessPool:  # a worker died since the last wait
                        retry.append(u)
                        broken = True
                        break
                if not broken:
                    if not inflight:
                        return
                    done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                    for f in done:
                        u = inflight.pop(f)
                        try:
                            res = f.result()
                        except BrokenProcessPool:
                            broken = True
                            retry.append(u)
                            continue
                        yield u, res
                if broken:
                    # Every unit still in flight is lost with the pool: run them again.
                    retry.extend(inflight.values())
                    inflight.clear()
                    self.restarts += 1
                    if self.restarts > self.max_restarts:
                        raise RuntimeError(f"local worker processes died {self.restarts} times; "
                                           "giving up (finished chunks are kept)")
                    pool.shutdown(wait=False, cancel_futures=True)
                    pool = self._pool = self._new_pool()
        finally:
            self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class DaskExecutor:
    """A running Dask distributed scheduler; tasks are keyed by the chunk hash."""

    def __init__(self, address: str, *, min_workers: int = 1, timeout: float = 60.0,
                 threads_per_task: int = 1) -> None:
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - dask is a declared extra
            raise ModuleNotFoundError(str(exc), name="distributed") from exc
        try:
            self.client = Client(address, timeout=timeout)
        except (OSError, TimeoutError) as exc:
            raise UsageError(f"cannot reach the Dask scheduler at {address!r}: {exc}") from None
        try:
            self.client.wait_for_workers(min_workers, timeout=timeout)
        except TimeoutError:
            self.client.close()
            raise UsageError(f"the Dask scheduler at {address!r} has fewer than {min_workers} "
                             f"worker(s) after {timeout:.0f} s") from None
        self.address = address
        self.threads_per_task = threads_per_task
        nthreads = self.client.nthreads()
        self.workers = len(nthreads)
        self.slots = max(1, sum(nthreads.values()))
        self.description = (f"Dask at {address} ({self.workers} workers, "
                            f"{self.slots} threads)")

    def run(self, units: Iterable[WorkUnit]) -> Iterator[tuple[WorkUnit, UnitResult]]:
        from distributed import as_completed

        todo = iter(units)
        window = 2 * self.slots
        inflight: dict[str, WorkUnit] = {}

        def submit(u: WorkUnit) -> Any:
            key = f"engagerl-chunk-{u.start}-{u.stop}-{u.digest}"
            inflight[key] = u
            return self.client.submit(run_unit, u, self.threads_per_task, key=key, retries=2)

        first = [submit(u) for u in _take(todo, window)]
        if not first:
            return
        ac = as_completed(first)
        try:
            for fut in ac:
                u = inflight.pop(fut.key)
                res = fut.result()
                if res.version != __version__:
                    raise UsageError(f"Dask worker {res.host} runs engagerl {res.version}, "
                                     f"this process {__version__}: install the same version")
                fut.release()
                nxt = next(todo, None)
                if nxt is not None:
                    ac.add(submit(nxt))
                yield u, res
        finally:
            for f in list(ac.futures):
                f.cancel()

    def close(self) -> None:
        self.client.close()


def _take(it: Iterator[WorkUnit], n: int) -> list[WorkUnit]:
    out = []
    for _ in range(n):
        u = next(it, None)
        if u is None:
            break
        out.append(u)
    return out


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS tells, else the count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def make_executor(*, workers: int | None = None, scheduler: str | None = None) -> Executor:
    """The executor the command line asks for (``--workers``, ``--scheduler``)."""
    if scheduler:
        return DaskExecutor(scheduler, min_workers=workers or 1)
    n = workers if workers is not None else available_cores()
    if n < 1:
        raise UsageError(f"--workers={n} must be >= 1")
    return InProcessExecutor() if n == 1 else LocalExecutor(n)
