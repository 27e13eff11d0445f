"""Run a sweep: plan, resume from the results directory, execute, store, show progress.

Before any work: the output directory is checked (:func:`engagerl.io.check_output_dir`) and
locked (:class:`engagerl.io.DirLock`: a second sweep into it is refused, naming the
holder's pid), and the memory a chunk needs is computed by arithmetic and checked against
the limit (:mod:`engagerl.limits`). Chunks are taken lazily, so the plan's size costs
nothing. On Ctrl-C or SIGTERM the sweep stops at once: results that have already arrived
are written, running chunks are stopped (their workers killed) and run again on resume.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from itertools import islice
from pathlib import Path

from engagerl.errors import UsageError, os_error_line
from engagerl.io import DirLock, check_output_dir
from engagerl.limits import check_memory
from engagerl.sweep.executors import Executor, InProcessExecutor, UnitResult
from engagerl.sweep.plan import Plan, WorkUnit
from engagerl.sweep.spec import SweepSpec
from engagerl.sweep.store import SweepStore


@dataclass
class SweepReport:
    name: str
    directory: Path
    n_settings: int
    resumed_settings: int
    """settings already finished when this call started"""
    new_settings: int
    new_chunks: int
    pending_chunks: int
    """chunks still to run after this call (0: the sweep is complete)"""
    agent_steps: int
    """agent-steps run by this call"""
    wall_seconds: float
    engine_seconds: float
    chunk_size: int
    executor: str
    rejected: int = 0
    """chunk files found bad on start and moved to DIR/rejected/ (their settings re-run)"""

    @property
    def complete(self) -> bool:
        return self.pending_chunks == 0

    @property
    def done_settings(self) -> int:
        return self.resumed_settings + self.new_settings

    @property
    def steps_per_second(self) -> float:
        return self.agent_steps / self.wall_seconds if self.wall_seconds > 0 else 0.0

    def summary(self) -> str:
        state = "complete" if self.complete else f"{self.pending_chunks} chunk(s) left"
        return (f"sweep {self.name}: {self.done_settings}/"
                f"{self.n_settings} settings done ({self.new_settings} now, "
                f"{self.resumed_settings} before; {state}); {self.agent_steps:.4g} agent-steps "
                f"in {self.wall_seconds:.1f} s = {self.steps_per_second:.3g} steps/s "
                f"[{self.executor}] -> {self.directory}")


def _note(text: str) -> None:
    print(f"engagerl sweep: note: {text}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM during clean-up (a second Ctrl-C must not leave workers)."""
    block = {signal.SIGINT, signal.SIGTERM}
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, block)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def check_plan_memory(plan: Plan, chunk_size: int, slots: int) -> None:
    """Refuse, by arithmetic, chunks that cannot fit in memory `slots` at a time."""
    spec = plan.spec
    size = min(chunk_size, max(plan.n_settings, 1))
    need = plan.chunk_bytes(size) * max(slots, 1)
    hint = ("use a smaller --chunk-size" if size > 1 else
            f"runs = {spec.runs} per setting is too many for one engine call; use fewer runs")
    if slots > 1:
        hint += " or fewer --workers"
    check_memory(need, f"sweep {spec.name} ({max(slots, 1)} chunk(s) at a time, each "
                       f"{size} setting(s) x {spec.runs} run(s))", hint)


def run_sweep(
    spec: SweepSpec,
    out_dir: str | Path,
    *,
    executor: Executor | None = None,
    chunk_size: int | None = None,
    progress: bool | None = None,
    max_chunks: int | None = None,
    on_chunk: Callable[[WorkUnit, UnitResult, Path], None] | None = None,
    note: Callable[[str], None] | None = None,
) -> SweepReport:
    """Run the settings of `spec` that `out_dir` does not hold yet.

    ``chunk_size`` (settings per work unit) defaults to the sweep file's, else to about
    10^7 agent-steps per chunk. ``max_chunks`` stops after that many new chunks (the rest
    can be resumed later). ``progress``: None shows the bar only on a terminal.
    ``on_chunk`` is called after each chunk file is written (tests use it to interrupt).
    ``note`` receives one-line notes (bad chunk files set aside, ...; default: stderr).

    An interrupt (KeyboardInterrupt, or :class:`engagerl.errors.Terminated` for SIGTERM)
    propagates with the partial :class:`SweepReport` as its ``sweep_report`` attribute.
    """
    note = note or _note
    plan = Plan(spec)
    size = chunk_size or spec.chunk_size or plan.default_chunk_size()
    if size < 1:
        raise UsageError(f"chunk size {size} must be >= 1")
    executor = executor or InProcessExecutor()
    try:
        check_output_dir(out_dir)
        check_plan_memory(plan, size, getattr(executor, "local_slots", 1))
        with DirLock(out_dir):
            return _run_locked(plan, Path(out_dir), executor, size, progress, max_chunks,
                               on_chunk, note)
    finally:
        with _signals_deferred():
            executor.close()


def _run_locked(plan: Plan, out: Path, executor: Executor, size: int, progress: bool | None,
                max_chunks: int | None,
                on_chunk: Callable[[WorkUnit, UnitResult, Path], None] | None,
                note: Callable[[str], None]) -> SweepReport:
    spec = plan.spec
    store = SweepStore(out)
    found = store.open(plan, {"executor": executor.description, "chunk_size": size})
    for text in store.warnings:
        note(text)
    covered = [(c.start, c.stop) for c in found]
    resumed = sum(b - a for a, b in covered)
    n_pending, _ = plan.pending_counts(covered, size)
    todo = plan.pending(covered, size)
    if max_chunks is not None:
        todo = islice(todo, max(0, max_chunks))
    steps_per_setting = spec.runs * spec.steps

    from tqdm import tqdm

    bar = tqdm(total=plan.n_settings, initial=resumed, unit="setting", file=sys.stderr,
               disable=(None if progress is None else not progress), dynamic_ncols=True,
               desc=spec.name, smoothing=0.05)
    t0 = time.perf_counter()
    counts = {"settings": 0, "chunks": 0, "steps": 0}
    engine_seconds = 0.0

    def report() -> SweepReport:
        return SweepReport(name=spec.name, directory=out, n_settings=plan.n_settings,
                           resumed_settings=resumed, new_settings=counts["settings"],
                           new_chunks=counts["chunks"],
                           pending_chunks=n_pending - counts["chunks"],
                           agent_steps=counts["steps"], wall_seconds=time.perf_counter() - t0,
                           engine_seconds=engine_seconds, chunk_size=size,
                           executor=executor.description, rejected=len(store.rejected))

    def write(unit: WorkUnit, res: UnitResult) -> Path:
        try:
            path = store.write_chunk(plan, unit, res.engagement, res.reward)
        except OSError as exc:
            done = resumed + counts["settings"]
            raise UsageError(f"cannot write settings {unit.start}..{unit.stop - 1}: "
                             f"{os_error_line(exc)} ({done}/{plan.n_settings} settings are "
                             "saved; the same command resumes)") from None
        counts["chunks"] += 1
        counts["settings"] += unit.n_settings
        counts["steps"] += unit.n_settings * steps_per_setting
        return path

    # Hold the executor's generator: were it dropped by the unwinding of an interrupt, its
    # clean-up would run (and forget the finished results) before they are drained below.
    results = executor.run(plan.unit(a, b) for a, b in todo)
    try:
        for unit, res in results:
            path = write(unit, res)
            engine_seconds += res.seconds
            elapsed = time.perf_counter() - t0
            bar.set_postfix_str(f"{counts['steps'] / max(elapsed, 1e-9):.3g} agent-steps/s",
                                refresh=False)
            bar.update(unit.n_settings)
            if on_chunk is not None:
                on_chunk(unit, res, path)
    except KeyboardInterrupt as exc:
        # Stop at once, but keep what has already arrived.
        with _signals_deferred():
            for unit, res in executor.drain():
                with contextlib.suppress(UsageError):
                    write(unit, res)
            executor.close()
        exc.sweep_report = report()  # type: ignore[attr-defined]
        raise
    finally:
        bar.close()
        close = getattr(results, "close", None)  # a generator: run its clean-up now
        if close is not None:
            close()
    return report()
