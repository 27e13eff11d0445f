"""Durable agent sessions: what ``engagerl serve`` holds, without any web code.

A session is an :class:`~engagerl.agent.OnlineAgent` (and, for head-pose input, an
:class:`~engagerl.headpose.estimator.EngagementEstimator`) with a directory of its own under
the state directory::

    STATE_DIR/sessions/ID/session.json   its configuration (written once, durably)
    STATE_DIR/sessions/ID/log.csv        one line per learned trial (engagerl.sessionlog)
    STATE_DIR/sessions/ID/agent.json     a snapshot of the agent (OnlineAgent.save)
    STATE_DIR/sessions/ID/snapshot.json  what binds agent.json to this session and its log

The log is the write-ahead record, as in a database: :meth:`Session.learn` appends the trial
and fsyncs it before it returns, so an acknowledged step is on disk whatever happens next.
The snapshot is written every ``snapshot_every`` steps (and on :meth:`Session.checkpoint` and
at shutdown) only to shorten the restart: :meth:`SessionStore.open` loads the snapshot and
learns the logged rewards that follow it, checking that each gives the logged decision, which
is the decision sequence of the uninterrupted session bit for bit (the agent is deterministic
given its seed and rewards).

State that cannot be swapped: each log line carries a chain digest of the line before and its
own cells (:mod:`engagerl.sessionlog`), seeded with the session id; ``snapshot.json`` holds,
for the snapshot on disk (and the one being written), its session id, its step, the log's
chain digest at that step and a digest of the agent's state. At start an edited, deleted,
reordered or cut log line, a log of another session, or an ``agent.json`` that this session
did not write (another session's copied in, an edited one, an older one) is refused in one
line naming the file (and the line). The snapshot is written after ``snapshot.json`` names
it, so a crash between the two leaves the old snapshot, which ``snapshot.json`` still names.
The restart reads the log once in blocks (to check the chain) and parses only its tail: the
rows after the snapshot and the last :data:`HISTORY`.

The sessions' logs share one :class:`~engagerl.sessionlog.LogPool`: at most ``open_logs``
(:data:`~engagerl.serve.guard.OPEN_LOGS`) hold a file descriptor at once, whatever the
number of sessions; a learn on a session whose log was closed opens it again, in append mode,
before its line is written and fsynced.

A failed write (a full disk) leaves the session as it was: the log is cut back to its length
before the trial, the in-memory agent is rebuilt from disk, and :class:`StorageFull` is raised
(the server answers 507).
"""

from __future__ import annotations

import contextlib
import copy
import errno
import hashlib
import json
import math
import os
import re
import secrets
import shutil
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from engagerl.agent import Decision, OnlineAgent
from engagerl.errors import UsageError
from engagerl.headpose.estimator import EngagementEstimator, HeadposeConfig
from engagerl.io import DirLock, atomic_open, fsync_dir, stale_temp_files
from engagerl.serve.guard import OPEN_LOGS
from engagerl.sessionlog import RECOVER, LogPool, LogView, SessionLog, agent_record
from engagerl.spec import AgentSpec, spec_fields
from engagerl.task import TaskConfig
from engagerl.task import reward as task_reward

SESSION_FORMAT = "engagerl-serve-session"
SESSION_VERSION = 2
"""``session.json``'s layout this code writes (its config: the agent spec's fields, flat)"""
READ_SESSION_VERSIONS = (1, 2)
ID_RE = re.compile(r"^[A-Za-z0-9_-]{22}$")
"""A session id: 16 random bytes from :mod:`secrets`, URL-safe base64 (22 characters)."""
HISTORY = 2000
"""trials kept in memory per session for the dashboard (older ones are read from the log)"""
STABLE_FROM = {"tau1": 0.5, "tau2": 0.5}
"""Lowest values where a rule stays finite, stricter than models.PARAM_DOCS (whose ranges the
original's random searches draw from): the averages move by (x - r) / tau, so below 0.5 each
step multiplies their error by |1 - 1/tau| > 1. Against rewards in [-1, 1] chosen to grow
them, tau1 = 0.4 gives NaN sigma after 1746 steps, 0.49 after 17 628; 0.5 stays finite over
20 000 (tests/test_serve_finite.py)."""
STOPPED_FILE = "stopped.json"
"""a stopped session's mark: ``{"format", "step", "reason"}``"""
STOPPED_FORMAT = "engagerl-serve-stopped"
SNAPSHOT_FILE = "snapshot.json"
"""``{"format", "version", "session", "snapshots": [{"step", "chain", "agent", "e_hat"}, ...]}``:
the snapshot on disk and, while one is being written, the new one first"""
SNAPSHOT_FORMAT = "engagerl-serve-snapshot"


class SessionNotFound(LookupError):
    """No session with this id (HTTP 404)."""


class StorageFull(OSError):
    """A write failed for lack of space (or a failing disk); nothing was changed (HTTP 507)."""


class StepConflict(ValueError):
    """The client's ``step`` is not the session's: a retry of an applied step (HTTP 409)."""


class Diverged(UsageError):
    """This learn would make the agent's numbers non-finite: refused, nothing logged, and the
    session is stopped (HTTP 422)."""


class SessionStopped(RuntimeError):
    """The session was stopped (its numbers would have become non-finite): it learns no more
    (HTTP 409); every other route still answers."""


@dataclass(frozen=True)
class SessionConfig:
    """Everything a session was created with: its agent (:class:`~engagerl.spec.AgentSpec`,
    every option of :class:`~engagerl.agent.OnlineAgent`), the head-pose experiment it came
    from, its estimator's settings (:class:`~engagerl.headpose.estimator.HeadposeConfig`) and
    its label.

    ``session.json`` holds it flat: the spec's fields, then ``experiment``, ``headpose`` and
    ``label`` (version 2; a version-1 file, written before the spec carried ``n_features``
    and ``sigma2q_init``, reads with their defaults, which its agent used)."""

    agent: AgentSpec
    experiment: str | None = None
    headpose: HeadposeConfig | None = None
    label: str = ""

    def new_agent(self) -> OnlineAgent:
        return OnlineAgent(self.agent)

    def to_json(self) -> dict[str, Any]:
        return {**self.agent.to_dict(), "experiment": self.experiment,
                "headpose": None if self.headpose is None else asdict(self.headpose),
                "label": self.label}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> SessionConfig:
        """The configuration of a ``session.json``'s ``config`` (either version); an unknown
        key, or a missing ``model``, ``params`` or ``seed``, raises ValueError."""
        own = ("experiment", "headpose", "label")
        unknown = sorted(set(d) - set(spec_fields()) - set(own))
        if unknown:
            raise ValueError(f"unknown field(s) {', '.join(unknown)}")
        for name in ("model", "params", "seed"):  # written by every version
            if name not in d:
                raise ValueError(f"missing field {name!r}")
        if not isinstance(d["model"], str):
            raise ValueError(f"'model' must be a model name, not {d['model']!r}")
        hp = d.get("headpose")
        if hp is not None and not isinstance(hp, dict):
            raise ValueError(f"'headpose' must be an object or null, not {hp!r}")
        names = {f.name for f in fields(HeadposeConfig)}
        if hp is not None and set(hp) != names:
            raise ValueError("'headpose' must hold exactly "
                             + ", ".join(f.name for f in fields(HeadposeConfig)))
        label = d.get("label", "")
        if not isinstance(label, str):
            raise ValueError(f"'label' must be text, not {label!r}")
        return cls(agent=AgentSpec.from_dict({k: v for k, v in d.items() if k not in own}),
                   experiment=d.get("experiment"),
                   headpose=None if hp is None else HeadposeConfig(**hp), label=label)


SERVED_LIMITS = {"n_features": 1024, "grid_points": 100_001}
"""The most features, and the most points of the parameter's grid, a served session may have
(its learners' arrays grow with both; POST /sessions refuses more in one line)."""


def resolve_config(agent: Mapping[str, Any] | None = None, *, experiment: str | None = None,
                   headpose: Mapping[str, Any] | None = None, label: str = ""
                   ) -> SessionConfig:
    """A session's configuration from a create request (one line on any mistake).

    ``agent``: the :class:`~engagerl.spec.AgentSpec` fields the request gives (``model`` is
    required without ``experiment``); a field it leaves out takes the spec's default.
    ``experiment`` names a head-pose experiment configuration (``engagerl reproduce``'s, e.g.
    ``calibrated``): its model, agent parameters, sigma rule, action space and head-pose
    estimator; ``agent``'s fields (``params`` value by value) and ``headpose`` then override
    single values."""
    given = dict(agent or {})
    task = TaskConfig()
    if experiment is not None:
        from engagerl.experiments.configs import get_config

        if "model" in given or "preset" in given:
            raise UsageError("give either 'experiment' or 'model'/'preset', not both")
        exp = get_config(experiment)
        task = exp.task([exp.mu_base])
        base = exp.agent_spec(task)
        given["params"] = {**base.params, **given.get("params", {})}
        spec = AgentSpec.from_dict({**base.to_dict(), **given})
    else:
        if "model" not in given:
            raise UsageError("'model' is required (or 'experiment'); valid models: "
                             + ", ".join(_model_names()))
        spec = AgentSpec.from_dict(given)
    if spec.n_features is not None and spec.n_features > SERVED_LIMITS["n_features"]:
        raise UsageError(f"n_features={spec.n_features}: a served session takes at most "
                         f"{SERVED_LIMITS['n_features']}")
    points = spec.task().grid().size
    if points > SERVED_LIMITS["grid_points"]:
        raise UsageError(f"the parameter's grid has {points} points (param_min to param_max "
                         f"by grid_step); a served session takes at most "
                         f"{SERVED_LIMITS['grid_points']}: raise grid_step")
    hp = HeadposeConfig.from_task(task)
    if headpose:
        unknown = sorted(set(headpose) - {f.name for f in fields(HeadposeConfig)})
        if unknown:
            raise UsageError(f"unknown head-pose setting(s) {', '.join(unknown)}")
        hp = replace(hp, **headpose)  # checks the settings
    cfg = SessionConfig(agent=spec, experiment=experiment, headpose=hp, label=label)
    new = cfg.new_agent()
    for name, floor in STABLE_FROM.items():  # the stricter floors of a served session
        value = new.params[name]
        if name in new.model.uses and value < floor:
            raise UsageError(f"{name}={value:g}: a served session needs {name} >= {floor:g} "
                             "(below it the reward average's update overshoots more each step "
                             "and the agent's numbers become NaN)")
    return cfg


def warm_up() -> None:
    """Load (or compile, on a first run) the agent's kernel and the reward function, so the
    first request of a client does not wait for them."""
    agent = OnlineAgent("meta")
    agent.act()
    agent.learn(0.0)
    task_reward(5.0, 5.0, 0.7, 0.0, 10.0)


def _model_names() -> list[str]:
    from engagerl.models import MODELS

    return list(MODELS)


@dataclass(frozen=True, slots=True)
class Trial:
    """One row of a session's log (row 0: the first decision), as the dashboard plots it."""

    step: int
    time: float
    prev_action: int
    prev_param: float
    reward: float
    action: int
    param: float
    beta: float
    sigma: float
    meta: float
    e_hat: float
    e_hat_low: float
    e_hat_high: float
    target_yaw: float

    @classmethod
    def of(cls, row: Mapping[str, Any]) -> Trial:
        """From a log record (numbers) or a row read back (text; empty = not estimated)."""
        kw: dict[str, Any] = {}
        name = ""
        try:
            for name in _TRIAL_FIELDS:
                v = row.get(name)
                if name in _TRIAL_INTS:
                    kw[name] = int(v)  # type: ignore[arg-type]
                else:
                    kw[name] = math.nan if v is None or v == "" else float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{name} {row.get(name)!r} is not a "
                             f"{'whole number' if name in _TRIAL_INTS else 'number'}") from None
        return cls(**kw)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k in _TRIAL_FIELDS:  # not dataclasses.asdict, which deep-copies each value
            v = getattr(self, k)
            out[k] = None if type(v) is float and not math.isfinite(v) else v
        return out



_TRIAL_FIELDS = tuple(f.name for f in fields(Trial))
_TRIAL_INTS = frozenset(("step", "prev_action", "action"))


@dataclass
class Session:
    """One agent, its estimator, its files; every method is called with :attr:`lock` held."""

    id: str
    directory: Path
    config: SessionConfig
    created: float
    agent: OnlineAgent
    estimator: EngagementEstimator | None
    log: SessionLog
    snapshot_every: int
    snapshot_step: int = 0
    history: deque[Trial] = field(default_factory=lambda: deque(maxlen=HISTORY))
    lock: threading.Lock = field(default_factory=threading.Lock)
    on_trial: Callable[[Session, Trial], None] | None = None
    stopped: dict[str, Any] | None = None
    """``{"step", "reason"}`` once the session is stopped (``stopped.json``), else None"""
    bound: dict[str, Any] | None = None
    """the ``snapshot.json`` entry of the ``agent.json`` on disk (None: there is none)"""
    deleted: bool = False

    # -- the files ---------------------------------------------------------------------
    @property
    def log_path(self) -> Path:
        return self.directory / "log.csv"

    @property
    def snapshot_path(self) -> Path:
        return self.directory / "agent.json"

    @property
    def stopped_path(self) -> Path:
        return self.directory / STOPPED_FILE

    @property
    def binding_path(self) -> Path:
        return self.directory / SNAPSHOT_FILE

    def check_alive(self) -> None:
        """:class:`SessionNotFound` once the session has been deleted (a request that found
        it just before)."""
        if self.deleted:
            raise SessionNotFound(f"no session {self.id!r} (it was deleted)")

    @property
    def decision(self) -> Decision:
        d = self.agent.decision
        assert d is not None  # a session takes its first decision when it is created
        return d

    @property
    def step(self) -> int:
        return self.agent.step

    @property
    def e_hat(self) -> float:
        """the engagement estimate (e0 until a trial brings yaw samples)"""
        return math.nan if self.estimator is None else self.estimator.e_hat

    # -- learning ----------------------------------------------------------------------
    def learn(self, reward: float | None = None, yaws: Sequence[float] | None = None,
              target_yaw: float | None = None, expect_step: int | None = None) -> Trial:
        """Learn one trial (a reward, or yaw samples and the pointed target's yaw), log it
        durably, take the next decision. Raises :class:`StepConflict` (nothing done) when
        ``expect_step`` is given and is not :attr:`step`; :class:`StorageFull` (nothing
        done) when the log cannot be written."""
        self.check_alive()
        if self.stopped is not None:
            raise SessionStopped(f"this session was stopped at step {self.stopped['step']}: "
                                 f"{self.stopped['reason']}; it learns no more (GET, trials "
                                 "and DELETE still answer); create another session")
        if expect_step is not None and expect_step != self.step:
            raise StepConflict(f"this session has learned {self.step} steps, the request "
                               f"says {expect_step}: it was already applied, or a step is "
                               "missing; GET the session for its current decision")
        executed = self.decision
        est = self.estimator
        e_hat: float | None = None
        interval: tuple[float, float] | None = None
        if yaws is not None:
            hp = self.config.headpose
            if target_yaw is None or est is None or hp is None:
                raise UsageError("'yaws' needs 'target_yaw'")
            est = copy.copy(est)  # the session's estimator moves only once the trial is logged
            e_prev = est.e_hat
            e_hat = est.update(yaws, target_yaw)
            interval = est.interval
            # the task's reward (docs/model.md, "Task") with the estimate in place of e
            reward = float(task_reward(e_hat, e_prev, hp.lam, hp.e_min, hp.e_max))
        if reward is None:
            raise UsageError("give 'reward', or 'yaws' and 'target_yaw'")
        self.agent.learn(reward)
        bad = self.agent.nonfinite()
        if bad is not None:  # refused before anything is logged; the session stops here
            step = self.step
            self._restore_agent()
            why = (f"the reward {reward!r} of step {step} makes the agent's {bad}, so its "
                   f"parameters ({_param_text(self)}) lie where its rules diverge")
            self._stop(step, why)
            raise Diverged(f"{why}: the step was not learned and the session is stopped; "
                           "create a new session with other parameters")
        record = agent_record(self.agent, executed, reward, e_hat=e_hat, interval=interval,
                              target_yaw=target_yaw, yaws=yaws)
        try:
            self.log.append(record)  # on disk when it returns; on failure the log is as before
        except OSError as exc:
            self._restore_agent()
            raise _storage_error(exc, "the trial was not learned") from exc
        except BaseException:
            self._restore_agent()
            raise
        self.estimator = est
        trial = Trial.of(record)
        self.history.append(trial)
        if self.snapshot_every and self.step - self.snapshot_step >= self.snapshot_every:
            # Only a shortcut for the restart: the log already holds the step.
            with contextlib.suppress(OSError):
                self.checkpoint()
        if self.on_trial is not None:
            self.on_trial(self, trial)
        return trial

    def _stop(self, step: int, reason: str) -> None:
        """Mark the session stopped, durably (``stopped.json``), best effort on a full disk."""
        self.stopped = {"step": step, "reason": reason}
        with contextlib.suppress(OSError):
            _write_json_durable(self.stopped_path, {"format": STOPPED_FORMAT, **self.stopped})

    def _restore_agent(self) -> None:
        """Back to the last logged step: the snapshot, then the logged rewards after it."""
        self.agent = _restore(self.directory, self.config, self.log)[0]

    def checkpoint(self) -> int:
        """Write the agent snapshot now (atomic, fsynced) and what binds it to this session
        and its log (``snapshot.json``, written first: it names the new snapshot and the one
        on disk, so a crash between the two files leaves a pair that loads); returns its
        step."""
        self.check_alive()
        assert self.log.rows == self.step + 1, "the log's last row is the agent's step"
        e_hat = self.e_hat
        entry = {"step": self.step, "chain": self.log.digest.decode("ascii"),
                 "agent": state_digest(self.agent),
                 "e_hat": e_hat if math.isfinite(e_hat) else None}
        kept = [entry] + [e for e in (self.bound,) if e is not None and e != entry]
        try:
            _write_json_durable(self.binding_path, {
                "format": SNAPSHOT_FORMAT, "version": 1, "session": self.id,
                "snapshots": kept})
            self.agent.save(self.snapshot_path)
        except OSError as exc:
            raise _storage_error(exc, "the snapshot was not written (the old one is intact)"
                                 ) from exc
        self.bound = entry
        self.snapshot_step = self.step
        return self.step

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.log.close()

    # -- what clients see --------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        d = self.decision
        return {"id": self.id, "label": self.config.label, "model": self.config.agent.model,
                "preset": None if self.config.experiment else self.config.agent.preset,
                "experiment": self.config.experiment,
                "params": {k: v for k, v in self.agent.params.items()
                           if k in self.agent.model.uses},
                "seed": self.config.agent.seed, "created": self.created, "step": self.step,
                "decision": {"action": d.action, "param": _none_if_nan(d.param)},
                "beta": _none_if_nan(self.agent.beta), "sigma": _none_if_nan(self.agent.sigma),
                "e_hat": _none_if_nan(self.e_hat), "snapshot_step": self.snapshot_step,
                "stopped": self.stopped}

    def details(self) -> dict[str, Any]:
        # a non-finite number (a session stopped by an older engagerl) is null: strict JSON
        out = self.summary()
        out["config"] = self.config.to_json()
        out["q_values"] = [_none_if_nan(x) for x in self.agent.q_values.tolist()]
        out["probabilities"] = [_none_if_nan(x) for x in self.agent.probabilities.tolist()]
        out["actor_outputs"] = [_none_if_nan(x) for x in self.agent.actor_outputs.tolist()]
        out["meta"] = _none_if_nan(self.agent.meta)
        return out

    def trials_source(self) -> tuple[list[Trial], LogView]:
        """What :func:`read_trials` needs, taken in a moment under :attr:`lock`: the trials
        in memory and a view of the log as it is now."""
        self.check_alive()
        return list(self.history), self.log.view()


def read_trials(history: Sequence[Trial], view: LogView, *, since: int | None = None,
                before: int | None = None, limit: int = 5000) -> list[Trial]:
    """Up to ``limit`` logged rows: the first ones after step ``since``, or else the last
    ones before step ``before`` (default: the end of the log), from memory when it holds
    them, else reading only those rows of the log (row t of a session's log is its step t).
    Called without the session's lock (``history`` and ``view``: from
    :meth:`Session.trials_source`)."""
    end = view.rows
    if since is not None:
        start = max(0, since + 1)
        stop = min(end, start + limit)
    else:
        stop = end if before is None else max(0, min(end, before))
        start = max(0, stop - limit)
    if start >= stop:
        return []
    if history and history[0].step <= start:
        first = history[0].step
        return [t for t in history[start - first: stop - first] if start <= t.step < stop]
    out = []
    for i, row in enumerate(view.read(start, stop)):
        try:
            out.append(Trial.of(row))
        except ValueError as exc:
            raise UsageError(f"the session log's line {start + i + 2} is damaged: {exc}"
                             ) from None
    return out


def _none_if_nan(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _param_text(s: Session) -> str:
    uses = s.agent.model.uses
    return ", ".join(f"{k}={v:g}" for k, v in s.agent.params.items() if k in uses)


def _storage_error(exc: OSError, what: str) -> StorageFull:
    """The one-line refusal for a write that failed (a short write: the disk filled up)."""
    reason = {errno.ENOSPC: "no space left on the device",
              errno.EDQUOT: "disk quota exceeded", errno.EROFS: "read-only file system",
              errno.EIO: "input/output error"}.get(exc.errno or 0)
    if reason is None:
        reason = (f"no space left on the device ({exc})" if "short write" in str(exc)
                  else f"{exc.strerror or exc}")
    return StorageFull(exc.errno or errno.ENOSPC,
                       f"state directory: {reason}; {what}; free space and send the same "
                       "request again")


def _write_json_durable(path: Path, obj: Mapping[str, Any]) -> None:
    with atomic_open(path, durable=True) as fh:
        json.dump(obj, fh, allow_nan=False, indent=1)
        fh.write("\n")


def state_digest(agent: OnlineAgent) -> str:
    """A digest of everything the agent's state holds (its JSON, keys sorted): equal for an
    agent and the one :meth:`OnlineAgent.load` reads back from its snapshot."""
    text = json.dumps(agent.state(), allow_nan=False, sort_keys=True, separators=(",", ":"))
    return hashlib.blake2b(text.encode("utf-8"), digest_size=16).hexdigest()


def _check_binding(directory: Path, agent: OnlineAgent, log: SessionLog) -> dict[str, Any]:
    """The ``snapshot.json`` entry of this session's ``agent.json`` (loaded as ``agent``),
    checked against the session id, the agent's state and the log's chain; one line naming
    the file (and the log's line) otherwise. A snapshot written before the binding existed
    (its log row has no chain digest) is accepted as it is."""
    sid = directory.name
    snap = directory / "agent.json"
    p = directory / SNAPSHOT_FILE
    step = agent.step
    digest = state_digest(agent)
    if step >= log.rows:
        raise UsageError(f"{snap}: its step {step} is ahead of its log {log.path} (step "
                         f"{log.rows - 1}); {RECOVER}")
    chain = log.digest_at(step).decode("ascii")
    legacy = {"step": step, "chain": chain, "agent": digest, "e_hat": None}
    written_chained = log.first_chained is not None and log.first_chained <= step
    if not p.exists():
        if written_chained:
            raise UsageError(f"{snap}: no {SNAPSHOT_FILE} binds it to this session and its log"
                             f" (it was copied in, or {SNAPSHOT_FILE} was removed); {RECOVER}")
        return legacy
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
        ok = (isinstance(d, dict) and d.get("format") == SNAPSHOT_FORMAT
              and d.get("version") == 1 and isinstance(d.get("snapshots"), list)
              and all(isinstance(e, dict) and isinstance(e.get("step"), int)
                      and isinstance(e.get("chain"), str) and isinstance(e.get("agent"), str)
                      for e in d["snapshots"]))
    except (OSError, ValueError):
        ok = False
    if not ok:
        raise UsageError(f"{p}: not a snapshot binding ({SNAPSHOT_FORMAT!r}, version 1); "
                         f"{RECOVER}")
    if d.get("session") != sid:
        raise UsageError(f"{p}: it binds the snapshot of session {str(d.get('session'))[:40]!r}"
                         f", not of this one ({sid}): copied from another session; {RECOVER}")
    entry = next((e for e in d["snapshots"] if e["agent"] == digest), None)
    if entry is None:
        if not written_chained and not d["snapshots"]:
            return legacy
        raise UsageError(f"{snap}: not a snapshot this session wrote ({p} names others): "
                         f"another session's copied in, an older one or an edited one; "
                         f"{RECOVER}")
    if entry["step"] != step:
        raise UsageError(f"{snap}: its step {step} is not the step {entry['step']} that {p} "
                         f"names for it; {RECOVER}")
    if entry["chain"] != chain:
        raise UsageError(f"{log.path} line {step + 2}: the log up to this line is not the one "
                         f"the snapshot {snap} was taken with (a line was edited, deleted or "
                         f"replaced, or the log is another session's); {RECOVER}")
    if log.rows > step + 1 and (log.first_chained is None or log.first_chained > step + 1):
        raise UsageError(f"{log.path} line {step + 3}: the lines after the snapshot have no "
                         f"chain digest (they were rewritten); {RECOVER}")
    e = entry.get("e_hat")
    return {**entry, "e_hat": e if isinstance(e, (int, float)) and math.isfinite(e) else None}


def _restore(directory: Path, cfg: SessionConfig, log: SessionLog
             ) -> tuple[OnlineAgent, dict[str, Any] | None, list[Trial]]:
    """(agent at the log's last step, the snapshot's binding entry, the trials after the
    snapshot): the snapshot, checked (:func:`_check_binding`), then each logged reward after
    it, checked against the logged decision. Reads only the log's rows from the snapshot's
    step on."""
    snap = directory / "agent.json"
    bound = None
    if snap.exists():
        agent = OnlineAgent.load(snap)
        bound = _check_binding(directory, agent, log)
    else:
        agent = cfg.new_agent()
    if agent.decision is None:
        agent.act()
    snapshot_step = agent.step
    log_path = log.path
    if log.rows <= snapshot_step:
        raise UsageError(f"{snap}: its step {snapshot_step} is ahead of its log "
                         f"{log_path} (step {log.rows - 1})")
    trials = []
    for i, row in enumerate(log.view().read(snapshot_step, log.rows)):
        try:
            trials.append(Trial.of(row))
        except ValueError as exc:
            raise UsageError(f"{log_path} line {snapshot_step + i + 2}: {exc}: the line is "
                             f"damaged; {RECOVER}") from None
    d0 = agent.decision
    assert d0 is not None
    if (trials[0].step, trials[0].action, trials[0].param) != (snapshot_step, d0.action,
                                                               d0.param):
        raise UsageError(f"{snap}: its step {snapshot_step} and decision ({d0.action}, "
                         f"{d0.param!r}) are not those of {log_path} line {snapshot_step + 2} "
                         f"(step {trials[0].step}, decision ({trials[0].action}, "
                         f"{trials[0].param!r})): the snapshot is not of this log; {RECOVER}")
    for i, t in enumerate(trials[1:]):
        where = f"{log_path} line {snapshot_step + i + 3}"
        if t.step != agent.step + 1:
            raise UsageError(f"{where}: step {t.step} follows step {agent.step}")
        d = agent.learn(t.reward)
        if (d.action, d.param) != (t.action, t.param):
            raise UsageError(f"{where}: replaying step {t.step} gives decision "
                             f"({d.action}, {d.param!r}), the log says ({t.action}, "
                             f"{t.param!r})")
    return agent, bound, trials[1:]


def _load_session(directory: Path, snapshot_every: int, pool: LogPool | None = None
                  ) -> Session:
    """A session from its directory (see the module docstring); one line if it is damaged."""
    sid = directory.name
    cfg, created = _read_session_file(directory / "session.json")
    # A snapshot that a crash interrupted: its temporary file was never renamed, never relied on.
    for tmp in stale_temp_files(directory):
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
    # Open (and so recover: a partial last line is cut; and check the chain) the log first.
    log = SessionLog(directory / "log.csv", chain_seed=sid, pool=pool)
    try:
        if log.rows == 0:  # row 0: the first decision (a crash may have come before it)
            first = cfg.new_agent()
            first.act()
            log.append(agent_record(first, None, None))
        agent, bound, after = _restore(directory, cfg, log)
        view = log.view()
        start = max(0, view.rows - HISTORY)
        history: deque[Trial] = deque(maxlen=HISTORY)
        for i, row in enumerate(view.read(start, view.rows)):
            try:
                history.append(Trial.of(row))
            except ValueError as exc:
                raise UsageError(f"{log.path} line {start + i + 2}: {exc}: the line is "
                                 f"damaged; {RECOVER}") from None
        est = EngagementEstimator(cfg.headpose) if cfg.headpose is not None else None
        if est is not None:  # the last logged estimate (e0 if none)
            e = next((t.e_hat for t in reversed(history) if math.isfinite(t.e_hat)), None)
            if e is None:
                e = next((t.e_hat for t in reversed(after) if math.isfinite(t.e_hat)), None)
            if e is None and bound is not None and bound.get("e_hat") is not None:
                e = float(bound["e_hat"])  # the estimate at the snapshot
            if e is None:  # no snapshot, or one written before the binding: further back
                for row in view.rows_back(start):
                    if row.get("e_hat"):
                        e = float(row["e_hat"])
                        break
            if e is not None:
                est.e_hat = e
    except BaseException:
        log.close()
        raise
    s = Session(id=sid, directory=directory, config=cfg, created=created,
                agent=agent, estimator=est, log=log, snapshot_every=snapshot_every,
                snapshot_step=agent.step - len(after), history=history, bound=bound)
    s.stopped = _read_stopped(s)
    bad = agent.nonfinite()
    if bad is not None and s.stopped is None:  # logged by an engagerl without the check
        s._stop(agent.step, f"the logged steps make the agent's {bad} (parameters "
                            f"{_param_text(s)})")
    return s


def _read_session_file(path: Path) -> tuple[SessionConfig, float]:
    """A session's configuration and creation time from its ``session.json``; one line
    naming the file when it is unreadable or any field is missing or of the wrong type."""
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise UsageError(f"{path}: cannot read it ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != SESSION_FORMAT or (
            meta.get("version") not in READ_SESSION_VERSIONS):
        raise UsageError(f"{path} is not a session file ({SESSION_FORMAT!r}, version "
                         f"{' or '.join(map(str, READ_SESSION_VERSIONS))})")
    created = meta.get("created")
    if isinstance(created, bool) or not isinstance(created, (int, float)) or not (
            math.isfinite(created)):
        raise UsageError(f"{path}: 'created' must be a time (a number), not {created!r}")
    conf = meta.get("config")
    if not isinstance(conf, dict):
        raise UsageError(f"{path}: 'config' must be an object, not {conf!r}"[:300])
    try:
        cfg = SessionConfig.from_json(conf)
        cfg.new_agent()  # checks the model, the parameters and the options
    except (UsageError, TypeError, ValueError, KeyError, AttributeError) as exc:
        raise UsageError(f"{path}: its 'config' is not valid ({exc})"[:400]) from None
    return cfg, float(created)


def _read_stopped(s: Session) -> dict[str, Any] | None:
    p = s.stopped_path
    if not p.exists():
        return None
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
        ok = (isinstance(d, dict) and d.get("format") == STOPPED_FORMAT
              and isinstance(d.get("step"), int) and isinstance(d.get("reason"), str))
    except (OSError, ValueError):
        ok = False
    if not ok:
        raise UsageError(f"{p}: not a stopped-session mark ({STOPPED_FORMAT!r} with 'step' "
                         "and 'reason'); remove the file to let the session learn again")
    return {"step": d["step"], "reason": d["reason"]}


class SessionStore:
    """The sessions of one state directory (held with a lock: one server per directory)."""

    def __init__(self, state_dir: str | os.PathLike[str], *, snapshot_every: int = 1000,
                 max_sessions: int = 1000, open_logs: int = OPEN_LOGS) -> None:
        self.root = Path(state_dir)
        self.snapshot_every = snapshot_every
        self.max_sessions = max_sessions
        self.logs = LogPool(open_logs)
        """the sessions' logs share it: at most ``open_logs`` hold a descriptor at once"""
        self._lock = DirLock(self.root, what="--state-dir")
        self._sessions: dict[str, Session] = {}
        self._guard = threading.Lock()
        self.on_trial: Callable[[Session, Trial], None] | None = None
        self.on_change: Callable[[str, Session], None] | None = None

    @property
    def sessions_dir(self) -> Path:
        return self.root / "sessions"

    def open(self) -> SessionStore:
        """Take the directory's lock and load every session in it."""
        self._lock.acquire()
        try:
            self.sessions_dir.mkdir(parents=True, exist_ok=True)
            for entry in sorted(self.sessions_dir.iterdir()):
                if entry.name.startswith(".") and entry.is_dir():
                    # a create or a delete that a crash interrupted: never acknowledged
                    shutil.rmtree(entry, ignore_errors=True)
                    continue
                if ID_RE.match(entry.name) and (entry / "session.json").exists():
                    s = _load_session(entry, self.snapshot_every, self.logs)
                    s.on_trial = self._trial
                    self._sessions[s.id] = s
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        """Snapshot every session (best effort: the logs hold every step) and unlock."""
        for s in list(self._sessions.values()):
            with s.lock:
                if s.step != s.snapshot_step:
                    with contextlib.suppress(OSError):
                        s.checkpoint()
                s.close()
        self._sessions.clear()
        self._lock.release()

    def __enter__(self) -> SessionStore:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _trial(self, session: Session, trial: Trial) -> None:
        if self.on_trial is not None:
            self.on_trial(session, trial)

    # -- sessions ----------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._sessions)

    def __iter__(self) -> Iterator[Session]:
        return iter(list(self._sessions.values()))

    def get(self, sid: str) -> Session:
        s = self._sessions.get(sid) if ID_RE.match(sid) else None
        if s is None:
            raise SessionNotFound(f"no session {sid!r} (it was deleted, or never created on "
                                  "this state directory)")
        return s

    def create(self, config: SessionConfig) -> Session:
        """A new session, durable on return: its directory, configuration and first decision."""
        with self._guard:
            if len(self._sessions) >= self.max_sessions:
                raise UsageError(f"this server holds its maximum of {self.max_sessions} "
                                 "sessions (--max-sessions); delete one first")
            sid = secrets.token_urlsafe(16)
            final = self.sessions_dir / sid
            tmp = self.sessions_dir / f".new-{sid}"
            try:
                tmp.mkdir()
                _write_json_durable(tmp / "session.json", {
                    "format": SESSION_FORMAT, "version": SESSION_VERSION,
                    "created": time.time(), "config": config.to_json()})
                fsync_dir(tmp)
                os.rename(tmp, final)
                fsync_dir(self.sessions_dir)
                s = _load_session(final, self.snapshot_every, self.logs)
            except OSError as exc:
                shutil.rmtree(tmp, ignore_errors=True)
                shutil.rmtree(final, ignore_errors=True)
                raise _storage_error(exc, "the session was not created") from exc
            s.on_trial = self._trial
            self._sessions[sid] = s
        if self.on_change is not None:
            self.on_change("created", s)
        return s

    def delete(self, sid: str) -> None:
        """Remove a session and its files (a crash midway leaves it whole or gone)."""
        s = self.get(sid)
        with self._guard, s.lock:
            s.check_alive()  # a second DELETE that found it before the first ended
            trash = self.sessions_dir / f".deleted-{sid}"
            try:
                os.rename(s.directory, trash)
                fsync_dir(self.sessions_dir)
            except OSError as exc:
                raise _storage_error(exc, "the session was not deleted") from exc
            s.deleted = True  # a learn waiting for the lock now answers 404
            s.close()
            del self._sessions[sid]
            shutil.rmtree(trash, ignore_errors=True)
        if self.on_change is not None:
            self.on_change("deleted", s)
