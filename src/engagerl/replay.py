"""Replay a recorded interaction through a model (for fitting models to recorded data)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from engagerl.engine import REPLAY_COLUMNS, AgentOptions, replay_log
from engagerl.errors import UsageError
from engagerl.io import iter_text_lines, write_csv_atomic
from engagerl.limits import REWARD_LIMIT
from engagerl.task import TaskConfig

REQUIRED = ("prev_action", "prev_param", "reward")


def read_log(path: str | Path) -> dict[str, np.ndarray]:
    """Columns prev_action, prev_param, reward of a recorded log (row 0: the initial state)."""
    p = Path(path)
    # Line by line: a directory, a binary or sparse file, a byte-order mark, a huge line.
    reader = csv.DictReader(iter_text_lines(p, what="log"))
    header = [h.strip() for h in reader.fieldnames or []]
    reader.fieldnames = header
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise UsageError(f"log {str(p)!r} lacks column(s) {', '.join(missing)}; "
                         f"a log needs {', '.join(REQUIRED)}")
    cols: dict[str, list[float]] = {c: [] for c in REQUIRED}
    for line, row in enumerate(reader, start=2):
        for c in REQUIRED:
            try:
                x = float(row[c])
            except (TypeError, ValueError):
                raise UsageError(f"log {str(p)!r} line {line}: {c}={row[c]!r} is not a "
                                 "number") from None
            if not math.isfinite(x):
                raise UsageError(f"log {str(p)!r} line {line}: {c} is not finite")
            if c == "reward" and abs(x) > REWARD_LIMIT:
                raise UsageError(f"log {str(p)!r} line {line}: reward={row[c]} is outside "
                                 f"[-{REWARD_LIMIT:,.0f}, {REWARD_LIMIT:,.0f}]")
            cols[c].append(x)
    if not cols["reward"]:
        raise UsageError(f"log {str(p)!r} has no rows")
    a = np.asarray(cols["prev_action"])
    if np.any(a != np.round(a)):
        raise UsageError(f"log {str(p)!r}: prev_action must hold whole action numbers 1..6")
    return {"prev_action": a.astype(np.int64), "prev_param": np.asarray(cols["prev_param"]),
            "reward": np.asarray(cols["reward"])}


def replay_file(model: str, params: dict[str, float], log: str | Path, out: str | Path, *,
                task: TaskConfig | None = None, agent: AgentOptions | None = None
                ) -> dict[str, float]:
    """Replay `log` through `model`, write the trace CSV to `out`; returns log-likelihoods."""
    rec = read_log(log)
    lo, hi = (task or TaskConfig()).param_min, (task or TaskConfig()).param_max
    outside = np.flatnonzero((rec["prev_param"] < lo) | (rec["prev_param"] > hi))
    if outside.size:
        i = int(outside[0])
        bad = float(rec["prev_param"][i])
        raise UsageError(f"log {str(log)!r} line {i + 2}: prev_param={bad!r} "
                         f"is outside the task's parameter range [{lo:g}, {hi:g}] (set it with "
                         "--task param_min=...,param_max=...)")
    tr = replay_log(model, params, rec["prev_action"], rec["prev_param"], rec["reward"],
                    task=task, agent=agent)
    n = rec["reward"].size
    _check_finite_trace(tr, rec["reward"], log)
    columns: dict[str, np.ndarray] = {"step": np.arange(n)}
    columns.update({c: tr[c] for c in REPLAY_COLUMNS})
    write_csv_atomic(out, columns)
    return {"steps": n - 1, "ll_action": float(np.nansum(tr["ll_action"])),
            "ll_param": float(np.nansum(tr["ll_param"]))}


def _check_finite_trace(trace: dict[str, np.ndarray], rewards: np.ndarray, log: str | Path
                        ) -> None:
    """Refuse a trace in which the model's numbers overflowed (NaN marks undefined cells,
    e.g. the first row's log-likelihoods; an infinity is never one): rewards far outside the
    task's scale make the rules' running sums diverge, and such a trace fits nothing."""
    first = None
    for name, col in trace.items():
        bad = np.flatnonzero(np.isinf(col))
        if bad.size and (first is None or bad[0] < first[0]):
            first = (int(bad[0]), name)
    if first is not None:
        step, name = first
        raise UsageError(f"replaying {str(log)!r}, the model's {name} overflows at step {step} "
                         f"(the log's rewards reach {float(np.max(np.abs(rewards))):g}; the task's "
                         "are of order 1): rescale the rewards")


def ll_optimal_action(model: str, params: dict[str, float], trace: dict[str, np.ndarray], *,
                      task: TaskConfig | None = None, agent: AgentOptions | None = None,
                      floor: float = 1e-100) -> np.ndarray:
    """Per run, the original's ``ll_action`` statistic of a simulation (bestModels*.csv).

    The original (``BBrobotDecides.m``, ``BBrunTask.m``) sums, over the T + 1 decisions of a
    run, log max(P(optimal action), floor): the probability the agent gives the task's optimal
    action, not the one it chose. Each run of ``trace`` (from ``simulate(..., trace=True)``)
    is replayed through its own decisions and rewards to get the softmax probabilities of every
    decision. The decision of row t (made after trial t, executed at trial t + 1) is scored
    against the optimum of trial t, the trial just completed; row 0 against that of trial 1.
    Returns one value per run.
    """
    task = task or TaskConfig()
    a_star, _ = task.schedule_arrays()
    acts, thetas, rewards = trace["action"], trace["param"], trace["reward"]
    runs, rows = acts.shape
    if rows != a_star.size + 1:
        raise UsageError(f"trace has {rows} rows; the task has {a_star.size} steps")
    opt = np.concatenate([a_star[:1], a_star])
    rows_idx = np.arange(rows)
    out = np.empty(runs)
    for i in range(runs):
        # replay_log wants element t = the decision executed at trial t (element 0 is only
        # scored); the trace's row t holds the decision made after trial t.
        a = np.concatenate([acts[i, :1], acts[i, :-1]]).astype(np.int64)
        th = np.concatenate([thetas[i, :1], thetas[i, :-1]])
        rp = replay_log(model, params, a, th, rewards[i], task=task, agent=agent)
        pa = np.stack([rp[f"pa{j}"] for j in range(1, task.n_actions + 1)], axis=1)
        out[i] = np.sum(np.log(np.maximum(pa[rows_idx, opt], floor)))
    return out
