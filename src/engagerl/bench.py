"""Throughput benchmark: agent-steps per second per model and batch size, and memory."""

from __future__ import annotations

import resource
import sys
import time
from collections.abc import Callable

import numba

from engagerl.agent import OnlineAgent
from engagerl.engine import simulate, warm_up
from engagerl.errors import UsageError
from engagerl.models import MODELS, best_preset, preset_params
from engagerl.task import TaskConfig


def _peak_rss_mib() -> float:
    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kib / 1024.0 if sys.platform != "darwin" else kib / 2**20


def online_step_us(model: str = "meta", steps: int = 20000) -> float:
    """Mean time of one :meth:`OnlineAgent.learn` call (learn + decide, R = 1), in us."""
    agent = OnlineAgent(model, preset=best_preset(model), seed=0)
    agent.act()
    agent.learn(0.0)  # compile / load outside the timing
    t0 = time.perf_counter()
    for k in range(steps):
        agent.learn(0.1 if k % 3 else -0.1)
    return (time.perf_counter() - t0) / steps * 1e6


# The default table finishes in well under a minute; --full adds R = 100 000 for every model.
QUICK_SIZES = (1, 1000)
FULL_SIZES = (1, 1000, 100_000)


def run_bench(models: list[str] | None = None, sizes: list[int] | None = None,
              steps: int = 5000, repeats: int = 2,
              on_row: Callable[[dict[str, object]], None] | None = None
              ) -> list[dict[str, object]]:
    """One row per (model, R): best-of-`repeats` agent-steps/s and peak RSS so far.

    ``on_row`` is called with each row as soon as it is measured.
    """
    names = models or list(MODELS)
    for m in names:
        if m not in MODELS:
            raise UsageError(f"unknown model {m!r}; valid models: {', '.join(MODELS)}")
    sizes = sizes or list(QUICK_SIZES)
    if any(r < 1 for r in sizes) or steps < 1:
        raise UsageError("batch sizes and steps must be >= 1")
    blocks = max(1, steps // 1000)
    task = TaskConfig(block_length=max(1, steps // blocks), blocks=blocks)
    rows: list[dict[str, object]] = []
    for m in names:
        params = preset_params(m, best_preset(m))  # tuned for the baselines
        warm_up(m, task)  # compile / load every kernel `simulate` may run for it
        for R in sizes:
            best = 0.0
            for _ in range(repeats):
                res = simulate(m, params, runs=R, task=task, seed=1)
                best = max(best, res.agent_steps_per_second)
            rows.append({"model": m, "runs": R, "steps": task.steps,
                         "agent_steps_per_second": best,
                         "us_per_step_R1": 1e6 / best if R == 1 else None,
                         "peak_rss_mib": round(_peak_rss_mib(), 1),
                         "threads": numba.get_num_threads()})
            if on_row is not None:
                on_row(rows[-1])
        us = online_step_us(m, 5000)
        rows.append({"model": m, "runs": 1, "steps": "online",
                     "agent_steps_per_second": 1e6 / us, "us_per_step_R1": us,
                     "peak_rss_mib": round(_peak_rss_mib(), 1),
                     "threads": 1})
        if on_row is not None:
            on_row(rows[-1])
    return rows


_HEAD = (f"{'model':<20}{'R':>9}{'steps':>8}{'agent-steps/s':>16}{'us/step':>10}"
         f"{'peak RSS MiB':>14}")


def format_row(r: dict[str, object]) -> str:
    us = r["us_per_step_R1"]
    return (f"{r['model']!s:<20}{r['runs']!s:>9}{r['steps']!s:>8}"
            f"{float(r['agent_steps_per_second']):>16.3g}"  # type: ignore[arg-type]
            f"{'' if us is None else format(float(us), '.2f'):>10}"  # type: ignore[arg-type]
            f"{r['peak_rss_mib']!s:>14}")


def format_table(rows: list[dict[str, object]]) -> str:
    """The table: a header line (with its rule), one line per row, and a footnote."""
    lines = [_HEAD + "\n" + "-" * len(_HEAD)]
    lines += [format_row(r) for r in rows]
    lines.append(f"threads: {numba.get_num_threads()} (NUMBA_NUM_THREADS); 'online' = "
                 "OnlineAgent.learn(), one robot step (learn + decide)")
    return "\n".join(lines)
