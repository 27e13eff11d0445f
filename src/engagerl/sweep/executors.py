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

import contextlib
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from engagerl import __version__
from engagerl.errors import UsageError
from engagerl.sweep.plan import WorkUnit
from engagerl.workers import stop_pool, worker_init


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
        # backend="auto": the vectorised lockstep path where it covers the model and task.
        return simulate(unit.model, unit.run_params(), runs=unit.n_settings * unit.runs,
                        seed=unit.seed, task=unit.task, run_ids=unit.run_ids(),
                        agent=unit.agent, backend="auto", precision=unit.precision)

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
    workers: int
    local_slots: int
    """chunks this machine runs at once (0: they run elsewhere); sizes the memory check"""

    def run(self, units: Iterable[WorkUnit]) -> Iterator[tuple[WorkUnit, UnitResult]]: ...

    def drain(self) -> list[tuple[WorkUnit, UnitResult]]:
        """Finished results not handed out yet (written when the sweep is interrupted)."""
        ...

    def close(self) -> None:
        """Stop at once; no process of this executor outlives the call."""
        ...


class InProcessExecutor:
    def __init__(self) -> None:
        self.description = "in-process (1 worker)"
        self.workers = 1
        self.local_slots = 1

    def run(self, units: Iterable[WorkUnit]) -> Iterator[tuple[WorkUnit, UnitResult]]:
        import numba

        before = numba.get_num_threads()
        try:
            for u in units:
                yield u, run_unit(u, 1)
        finally:
            numba.set_num_threads(before)

    def drain(self) -> list[tuple[WorkUnit, UnitResult]]:
        return []

    def close(self) -> None:
        pass


def _exit_text(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


class WorkerDeaths(UsageError):
    """A chunk kept losing its worker process (out of memory, killed): the sweep stops."""


class LocalExecutor:
    """Spawned worker processes (spawn: the OpenMP layer of numba is not fork-safe).

    A worker that dies breaks the pool: a note is printed, a new pool is started and the
    chunks that were in flight run again. A chunk that has been in flight at
    ``max_restarts + 1`` deaths stops the sweep (:class:`WorkerDeaths`, one line).
    """

    def __init__(self, workers: int, *, max_restarts: int = 3,
                 note: Callable[[str], None] | None = None) -> None:
        if workers < 1:
            raise UsageError(f"--workers={workers} must be >= 1")
        self.workers = workers
        self.local_slots = workers
        self.max_restarts = max_restarts
        self.restarts = 0
        """pool restarts so far (each after a worker died)"""
        self.note = note or _print_note
        self.description = f"local processes ({workers} workers)"
        self._pool: ProcessPoolExecutor | None = None
        self._procs: dict[int, Any] = {}
        self._inflight: dict[Future[UnitResult], WorkUnit] = {}

    def _new_pool(self) -> ProcessPoolExecutor:
        import multiprocessing as mp

        return ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"),
                                   initializer=worker_init, initargs=(os.getpid(),))

    def _remember_processes(self, pool: ProcessPoolExecutor) -> None:
        self._procs.update(getattr(pool, "_processes", None) or {})

    def run(self, units: Iterable[WorkUnit]) -> Iterator[tuple[WorkUnit, UnitResult]]:
        todo = iter(units)
        window = 2 * self.workers
        inflight = self._inflight
        retry: list[WorkUnit] = []
        lost: dict[tuple[int, int], int] = {}
        pool = self._pool = self._new_pool()
        self._procs = {}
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
                self._remember_processes(pool)
                if not broken:
                    if not inflight:
                        return
                    done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                    for f in done:
                        try:
                            res = f.result()
                        except BrokenProcessPool:
                            broken = True
                            continue
                        u = inflight.pop(f)
                        yield u, res
                if broken:
                    # Every unit still in flight is lost with the pool: run them again.
                    again = list(inflight.values())
                    inflight.clear()
                    retry.extend(again)
                    self.restarts += 1
                    dead = self._dead_workers()
                    worst = None
                    for u in again:
                        key = (u.start, u.stop)
                        lost[key] = lost.get(key, 0) + 1
                        if lost[key] > self.max_restarts and worst is None:
                            worst = u
                    if worst is not None:
                        raise WorkerDeaths(
                            f"a worker process died ({dead}) {lost[(worst.start, worst.stop)]} "
                            f"times while settings {worst.start}..{worst.stop - 1} were in "
                            "flight; giving up (finished chunks are kept). Out of memory? "
                            "Try fewer --workers or a smaller --chunk-size, then run the same "
                            "command to resume")
                    attempt = max(lost[(u.start, u.stop)] for u in again) + 1 if again else 1
                    self.note(f"a worker process died ({dead}); restarting the workers and "
                              f"running its {len(again)} chunk(s) in flight again (attempt "
                              f"{attempt} of {self.max_restarts + 1} at most per chunk)")
                    self._stop_pool(pool, graceful=False)
                    pool = self._pool = self._new_pool()
                    self._procs = {}
        finally:
            self.close()

    def _dead_workers(self) -> str:
        """How the pool's dead workers ended (the first abnormal exit)."""
        if self._pool is not None:
            self._remember_processes(self._pool)
        deadline = time.monotonic() + 3.0  # the broken pool is reaping its processes
        for p in self._procs.values():
            if p.exitcode is None:
                p.join(max(0.0, deadline - time.monotonic()))
        codes = [p.exitcode for p in self._procs.values() if p.exitcode is not None]
        culprits = [c for c in codes if c != -signal.SIGTERM] or codes
        return _exit_text(culprits[0]) if culprits else "cause unknown"

    def drain(self) -> list[tuple[WorkUnit, UnitResult]]:
        """Results that have arrived but were not handed out yet (kept on an interrupt)."""
        out = []
        for f, u in list(self._inflight.items()):
            if f.done() and not f.cancelled() and f.exception() is None:
                out.append((u, f.result()))
                del self._inflight[f]
        return out

    def _stop_pool(self, pool: ProcessPoolExecutor, *, graceful: bool) -> None:
        stop_pool(pool, graceful=graceful, procs=self._procs.values())

    def close(self) -> None:
        """Stop the workers: at once when chunks are still in flight (an interrupt), after
        their last result otherwise. No worker outlives this call."""
        pool, self._pool = self._pool, None
        if pool is not None:
            busy = any(not f.done() for f in self._inflight)
            self._stop_pool(pool, graceful=not busy)
        self._inflight.clear()


def _print_note(text: str) -> None:
    import sys

    print(f"engagerl sweep: note: {text}", file=sys.stderr, flush=True)


SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss")
"""Address schemes ``--scheduler`` takes (``tcp://`` when none is given)."""
REFUSED_RETRY = 3.0
"""seconds a refused connection to the scheduler is tried again before it is reported: a
scheduler started together with the sweep listens within about a second of its start"""
CONNECT_TIMEOUT = 5.0
"""seconds to reach the scheduler: an unreachable one is reported after at most this long
(a closed port at once), not after the minute that distributed's own default waits"""


def scheduler_host_port(address: str) -> tuple[str, int]:
    """(host, port) of a ``--scheduler`` address, ``[tcp://]HOST:PORT`` (IPv6 hosts in
    brackets); anything else is a one-line :class:`UsageError`, before any connection."""
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    host, colon, port_text = rest.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    example = "e.g. tcp://127.0.0.1:8786"
    if scheme not in SCHEDULER_SCHEMES:
        raise UsageError(f"--scheduler {address!r}: unknown scheme {scheme!r}; valid: "
                         f"{', '.join(SCHEDULER_SCHEMES)} ({example})")
    if not colon or not host or "/" in rest or not port_text.isdigit() or not (
            0 < int(port_text) < 65536):
        raise UsageError(f"--scheduler {address!r} is not a scheduler address; give "
                         f"{scheme}://HOST:PORT with a port in 1..65535 ({example})")
    return host, int(port_text)


def reach_scheduler(address: str, connect_timeout: float = CONNECT_TIMEOUT) -> None:
    """Return once the scheduler at `address` accepts a TCP connection; one line (UsageError)
    for a silent host within `connect_timeout`, and for a closed port within
    :data:`REFUSED_RETRY` (a scheduler started just before the sweep may not listen yet),
    where distributed's Client would retry for its whole timeout."""
    host, port = scheduler_host_port(address)
    give_up = time.monotonic() + min(REFUSED_RETRY, connect_timeout)
    while True:
        try:
            socket.create_connection((host, port), timeout=connect_timeout).close()
            return
        except ConnectionRefusedError:
            if time.monotonic() < give_up:
                time.sleep(0.1)
                continue
            reason = "connection refused"
        except OSError as exc:
            reason = (f"no answer in {connect_timeout:g} s" if isinstance(exc, TimeoutError)
                      else (exc.strerror or str(exc)).lower())
        raise UsageError(f"cannot reach the Dask scheduler at {address!r} ({reason}); is "
                         "it running, and is the address right?") from None


class DaskExecutor:
    """A running Dask distributed scheduler; tasks are keyed by the chunk hash."""

    def __init__(self, address: str, *, min_workers: int = 1, timeout: float = 60.0,
                 threads_per_task: int = 1, quiet: bool = False,
                 connect_timeout: float = CONNECT_TIMEOUT) -> None:
        """``quiet``: silence distributed's own log records (tracebacks of a lost
        connection) for the rest of the process; failures still end in one line.
        ``connect_timeout`` bounds the wait for the scheduler, ``timeout`` the wait for
        ``min_workers`` workers to join it."""
        reach_scheduler(address, connect_timeout)
        if quiet:
            import logging

            import distributed  # noqa: F401 - configures its loggers, which we then quiet

            for name in ["distributed", *logging.root.manager.loggerDict]:
                if name.startswith("distributed"):
                    logging.getLogger(name).setLevel(logging.CRITICAL + 1)
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - dask is a declared extra
            raise ModuleNotFoundError(str(exc), name="distributed") from exc
        try:
            self.client = Client(address, timeout=max(2 * connect_timeout, 10.0))
        except (OSError, TimeoutError, ValueError) as exc:
            raise UsageError(f"cannot reach the Dask scheduler at {address!r}: {exc}") from None
        try:
            self.client.wait_for_workers(min_workers, timeout=timeout)
        except TimeoutError:
            self.client.close()
            raise UsageError(f"the Dask scheduler at {address!r} has fewer than {min_workers} "
                             f"worker(s) after {timeout:.0f} s") from None
        self.address = address
        self.local_slots = 0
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
                try:
                    res = fut.result()
                except Exception as exc:  # every failure of a chunk becomes one line
                    raise self._failure(u, exc) from None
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

    def _failure(self, u: WorkUnit, exc: BaseException) -> UsageError:
        name = type(exc).__name__
        what = f"settings {u.start}..{u.stop - 1}"
        if self.client.status not in ("running", "connecting") or name in (
                "CancelledError", "FutureCancelledError", "CommClosedError"):
            return UsageError(f"lost the Dask scheduler at {self.address} while {what} were "
                              f"running ({name}); finished chunks are kept: restart the "
                              "scheduler and its workers, then run the same command to resume")
        if name == "KilledWorker":
            return UsageError(f"Dask workers kept dying while running {what} ({exc}); giving "
                              "up (finished chunks are kept). Out of memory? Give the workers "
                              "more memory or use a smaller --chunk-size, then run the same "
                              "command to resume")
        line = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        return UsageError(f"{what} failed on a Dask worker: {name}: {line}; finished chunks "
                          "are kept")

    def drain(self) -> list[tuple[WorkUnit, UnitResult]]:
        return []

    def close(self) -> None:
        with contextlib.suppress(Exception):  # a lost scheduler cannot be told goodbye
            self.client.close(timeout=5)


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
        return DaskExecutor(scheduler, min_workers=workers or 1, quiet=True)
    n = workers if workers is not None else available_cores()
    if n < 1:
        raise UsageError(f"--workers={n} must be >= 1")
    return InProcessExecutor() if n == 1 else LocalExecutor(n)
