"""Replay a recorded interaction through a model (for fitting models to recorded data).

A served session's directory (``engagerl serve``: ``STATE_DIR/sessions/ID``) carries its own
settings: :func:`session_settings` reads them from its ``session.json`` (the agent's
:class:`~engagerl.spec.AgentSpec`), :func:`spec_settings` turns them into a replay's model,
parameters, task and options, which then equal the served agent's bit for bit (the replay
runs the agent's own compiled step; ``tests/test_replay_session.py``). Settings given beside
a session are checked against it by :func:`check_settings`: one that contradicts it is
refused, naming it.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from engagerl.engine import REPLAY_COLUMNS, TCDS_FEATURES, AgentOptions, replay_log
from engagerl.errors import UsageError
from engagerl.io import iter_text_lines, write_csv_atomic
from engagerl.limits import REWARD_LIMIT
from engagerl.task import TaskConfig

if TYPE_CHECKING:
    from engagerl.spec import AgentSpec

SESSION_FILE = "session.json"
SESSION_LOG = "log.csv"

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


# -- a served session's own settings ------------------------------------------------------
def session_settings(directory: str | Path) -> AgentSpec:
    """The agent spec of the served session in ``directory`` (its ``session.json``); one
    line when the directory is not a session's or its file is damaged."""
    from engagerl.serve.sessions import _read_session_file  # no web code: the core's

    d = Path(directory)
    if not d.is_dir():
        raise UsageError(f"--session {str(d)!r} is not a directory; give a served session's "
                         "directory, STATE_DIR/sessions/ID")
    if not (d / SESSION_FILE).is_file():
        raise UsageError(f"--session {str(d)!r} holds no {SESSION_FILE}: give a served "
                         "session's directory, STATE_DIR/sessions/ID")
    cfg, _ = _read_session_file(d / SESSION_FILE)
    return cfg.agent


def session_of_log(log: str | Path) -> Path | None:
    """The directory of the served session whose log ``log`` is (its ``log.csv``, beside a
    ``session.json`` of ``engagerl serve``'s format), or None for any other log (a robot's
    own, ``engagerl scene``'s ``trials.csv`` beside its own ``session.json``)."""
    from engagerl.serve.sessions import SESSION_FORMAT

    p = Path(log)
    meta = p.parent / SESSION_FILE
    if p.name != SESSION_LOG or not meta.is_file():
        return None
    try:
        head = json.loads(meta.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if isinstance(head, dict) and head.get("format") == SESSION_FORMAT:
        return p.parent
    return None


def default_features(spec: AgentSpec) -> tuple[float, ...]:
    """The state features every step of a served session has (``OnlineAgent``'s default:
    the TCDS state, or ones for a spec with ``n_features``)."""
    return TCDS_FEATURES if spec.n_features is None else (1.0,) * spec.n_features


def spec_settings(spec: AgentSpec) -> tuple[str, dict[str, float], TaskConfig, AgentOptions]:
    """(model, every parameter, task, options) of a replay that recomputes the agent of
    ``spec``: its action space (``AgentSpec.task``: n_actions, sampling, param range, grid
    step; the schedule does not enter a replay, whose rewards are the log's), its learners'
    options (cacla, sigma2q_init, sigma_trend) and its state features."""
    agent = dataclasses.replace(spec.options(), features=default_features(spec))
    return spec.model, spec.full_params(), spec.task(), agent


def session_values(spec: AgentSpec) -> dict[str, object]:
    """Every setting of a replay of ``spec`` by name, as :func:`check_settings` compares
    them: model, preset, each parameter, the action space, the options, n_features."""
    from engagerl.spec import ACTION_SPACE

    out: dict[str, object] = {"model": spec.model, "preset": spec.preset}
    out.update(spec.full_params())
    out.update({n: getattr(spec, n) for n in ACTION_SPACE})
    out.update(cacla=spec.cacla, sigma_trend=spec.sigma_trend, sigma2q_init=spec.sigma2q_init,
               n_features=spec.n_features)
    return out


def check_settings(spec: AgentSpec, given: Mapping[str, object], where: str | Path, *,
                   hint: str) -> None:
    """Refuse, in one line naming it, the first setting of ``given`` (name -> value, the
    names of :func:`session_values`) that differs from the session's in ``where``."""
    own = session_values(spec)
    for name, value in given.items():
        if name in own and own[name] != value:
            raise UsageError(f"{name}={_shown(value)} contradicts the session in {str(where)!r}, "
                             f"whose {name} is {_shown(own[name])} (its {SESSION_FILE}); "
                             f"{hint}")


def _shown(x: object) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if x is None:
        return "null"
    if isinstance(x, float):
        return repr(x)
    return str(x)
