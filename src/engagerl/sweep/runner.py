"""Run a sweep: plan, resume from the results directory, execute, store, show progress."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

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

    @property
    def complete(self) -> bool:
        return self.pending_chunks == 0

    @property
    def steps_per_second(self) -> float:
        return self.agent_steps / self.wall_seconds if self.wall_seconds > 0 else 0.0

    def summary(self) -> str:
        state = "complete" if self.complete else f"{self.pending_chunks} chunk(s) left"
        return (f"sweep {self.name}: {self.resumed_settings + self.new_settings}/"
                f"{self.n_settings} settings done ({self.new_settings} now, "
                f"{self.resumed_settings} before; {state}); {self.agent_steps:.4g} agent-steps "
                f"in {self.wall_seconds:.1f} s = {self.steps_per_second:.3g} steps/s "
                f"[{self.executor}] -> {self.directory}")


def run_sweep(
    spec: SweepSpec,
    out_dir: str | Path,
    *,
    executor: Executor | None = None,
    chunk_size: int | None = None,
    progress: bool | None = None,
    max_chunks: int | None = None,
    on_chunk: Callable[[WorkUnit, UnitResult, Path], None] | None = None,
) -> SweepReport:
    """Run the settings of `spec` that `out_dir` does not hold yet.

    ``chunk_size`` (settings per work unit) defaults to the sweep file's, else to about
    10^7 agent-steps per chunk. ``max_chunks`` stops after that many new chunks (the rest
    can be resumed later). ``progress``: None shows the bar only on a terminal.
    ``on_chunk`` is called after each chunk file is written (tests use it to interrupt).
    """
    plan = Plan(spec)
    size = chunk_size or spec.chunk_size or plan.default_chunk_size()
    if size < 1:
        from engagerl.errors import UsageError

        raise UsageError(f"chunk size {size} must be >= 1")
    executor = executor or InProcessExecutor()
    store = SweepStore(out_dir)
    found = store.open(plan, {"executor": executor.description, "chunk_size": size})
    for note in store.warnings:
        print(f"engagerl sweep: warning: {note}", file=sys.stderr)
    covered = [(c.start, c.stop) for c in found]
    resumed = sum(b - a for a, b in covered)
    pending = plan.pending(covered, size)
    todo = pending if max_chunks is None else pending[:max(0, max_chunks)]
    steps_per_setting = spec.runs * spec.steps

    from tqdm import tqdm

    bar = tqdm(total=plan.n_settings, initial=resumed, unit="setting", file=sys.stderr,
               disable=(None if progress is None else not progress), dynamic_ncols=True,
               desc=spec.name, smoothing=0.05)
    t0 = time.perf_counter()
    new_settings = new_chunks = steps = 0
    engine_seconds = 0.0
    try:
        units = (plan.unit(a, b) for a, b in todo)
        for unit, res in executor.run(units):
            path = store.write_chunk(plan, unit, res.engagement, res.reward)
            new_chunks += 1
            new_settings += unit.n_settings
            steps += unit.n_settings * steps_per_setting
            engine_seconds += res.seconds
            elapsed = time.perf_counter() - t0
            bar.set_postfix_str(f"{steps / max(elapsed, 1e-9):.3g} agent-steps/s", refresh=False)
            bar.update(unit.n_settings)
            if on_chunk is not None:
                on_chunk(unit, res, path)
    finally:
        bar.close()
        executor.close()
    wall = time.perf_counter() - t0
    return SweepReport(name=spec.name, directory=Path(out_dir), n_settings=plan.n_settings,
                       resumed_settings=resumed, new_settings=new_settings,
                       new_chunks=new_chunks, pending_chunks=len(pending) - new_chunks,
                       agent_steps=steps, wall_seconds=wall, engine_seconds=engine_seconds,
                       chunk_size=size, executor=executor.description)
