"""The agent in a robot's loop: one decision at a time, rewards from outside.

>>> agent = OnlineAgent("meta", preset="tcds-best", seed=1)
>>> d = agent.act()                      # first decision: d.action (1..n), d.param
>>> d = agent.learn(reward=0.3)          # learn from it, get the next decision

The agent runs the same compiled step as the batched engine (:mod:`engagerl.kernels.scalar`), so a
recorded interaction replayed through :func:`engagerl.engine.replay_log` gives the same
internal values. Learners are linear in the state features: pass ``features`` to
:meth:`act` / ``next_features`` to :meth:`learn` for multi-state tasks (default: the
single state of the TCDS task).

Everything the agent has learned, and where its random stream stands, is in
:meth:`OnlineAgent.state` (a JSON-ready dict); :meth:`OnlineAgent.save` writes it durably and
:meth:`OnlineAgent.load` continues exactly where the saved agent stopped (same decisions, bit
for bit). The file format is described in ``docs/robot.md`` ("State files").
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from engagerl.engine import TCDS_FEATURES, option_vector, sparse_features
from engagerl.errors import UsageError
from engagerl.io import atomic_open, fsync_dir  # noqa: F401  (fsync_dir: for callers)
from engagerl.kernels import layout, scalar
from engagerl.kernels.rng import GOLDEN, new_state
from engagerl.models import check_params, get_model, param_matrix, to_float
from engagerl.spec import AgentSpec

__all__ = ["AgentSpec", "Decision", "OnlineAgent"]

STATE_FORMAT = "engagerl-agent-state"
"""The ``format`` name of a state file (and of :meth:`OnlineAgent.state`)."""
STATE_VERSION = 2
"""The state layout this code writes: version 2 carries the agent's :class:`AgentSpec`
(``spec``); version 1 (``model`` and ``config``) is still read; any other is refused."""
READ_VERSIONS = (1, 2)
_SPEC = AgentSpec()  # the defaults of OnlineAgent's keywords: the spec's, defined once
# Names of the learned scalars, in the order of the kernel's array (its C_* constants), so a
# scalar added to the kernel is saved without listing it here (an index without a constant,
# should there be one, is named sc<i>; of two constants for one index, the first by name).


def _scalar_names() -> tuple[str, ...]:
    by_index: dict[int, list[str]] = {}
    for name, value in vars(layout).items():
        if name.startswith("C_") and isinstance(value, int) and 0 <= value < layout.N_SCALARS:
            by_index.setdefault(value, []).append(name[2:].lower())
    return tuple(sorted(by_index[i])[0] if i in by_index else f"sc{i}"
                 for i in range(layout.N_SCALARS))


SCALAR_NAMES: tuple[str, ...] = _scalar_names()
_GOLDEN_INV = pow(int(GOLDEN), -1, 2**64)  # the stream counter from a stream word


@dataclass(frozen=True)
class Decision:
    action: int
    """discrete action, 1-based"""
    param: float
    """its continuous parameter"""


class OnlineAgent:
    """One agent of a given model, stepped by the caller (a robot, a simulator, a Gym loop).

    Built from an :class:`~engagerl.spec.AgentSpec` (``OnlineAgent(spec)``), or from the
    spec's fields as keywords (``OnlineAgent("meta", {"gamma": 0.9}, seed=1)``: the same
    names, the same defaults, which are the spec's). :attr:`spec` is the configuration;
    what the agent learns is apart from it (:meth:`state`)."""

    def __init__(self, model: str | AgentSpec = _SPEC.model,
                 params: Mapping[str, float] | None = None, *,
                 preset: str = _SPEC.preset, seed: int = _SPEC.seed,
                 n_actions: int = _SPEC.n_actions, n_features: int | None = _SPEC.n_features,
                 sampling: str = _SPEC.sampling, param_min: float = _SPEC.param_min,
                 param_max: float = _SPEC.param_max, grid_step: float = _SPEC.grid_step,
                 cacla: bool = _SPEC.cacla, sigma2q_init: float = _SPEC.sigma2q_init,
                 sigma_trend: bool = _SPEC.sigma_trend) -> None:
        if isinstance(model, AgentSpec):
            given = AgentSpec(params=params or {}, preset=preset, seed=seed,
                              n_actions=n_actions, n_features=n_features, sampling=sampling,
                              param_min=param_min, param_max=param_max, grid_step=grid_step,
                              cacla=cacla, sigma2q_init=sigma2q_init,
                              sigma_trend=sigma_trend)
            if given != _SPEC:
                raise UsageError("give an AgentSpec alone, or the model and its options as "
                                 "keywords, not both")
            spec = model
        else:
            spec = AgentSpec(model, params or {}, preset=preset, seed=seed,
                             n_actions=n_actions, n_features=n_features, sampling=sampling,
                             param_min=param_min, param_max=param_max, grid_step=grid_step,
                             cacla=cacla, sigma2q_init=sigma2q_init, sigma_trend=sigma_trend)
        self.spec = spec
        """the configuration the agent was built from"""
        self.model = get_model(spec.model)
        self.params = spec.full_params()
        self.task = spec.task()
        self.n_features = len(TCDS_FEATURES) if spec.n_features is None else spec.n_features
        self._default_features = (TCDS_FEATURES if spec.n_features is None
                                  else (1.0,) * self.n_features)
        # The kernel only reads a state's features: one sparse form serves every default step.
        self._default_sparse = sparse_features(self._default_features)
        self.seed = spec.seed
        self.sigma2q_init = spec.sigma2q_init
        self.cacla = spec.cacla
        self.sigma_trend = spec.sigma_trend
        self._opts = option_vector(self.model, self.task, spec.options())
        self._p = param_matrix(self.params, 1)[0]
        self._tv = self.task.vector()
        self._sched = self.task.schedule_arrays()
        self._no_trace = np.empty((layout.N_TRACE, 0, 0))
        self._no_rp = np.empty((0, layout.N_REPLAY))
        self._rec_a = np.zeros(1, dtype=np.int64)
        self._rec_th = np.zeros(1)
        self._rec_r = np.zeros(2)
        self.reset()

    def reset(self) -> None:
        """Forget everything learned; the next call must be :meth:`act`."""
        self._W, self._vec, self._sc = scalar.new_state(self.n_features, self.task.n_actions,
                                                        self.task.grid().size,
                                                        self.sigma2q_init,
                                                        scalar.window_slots(self._p, self._opts))
        streams = new_state(self.seed, 0)
        self._hrng = streams
        self._key = streams[0]
        self._state: tuple[np.ndarray, np.ndarray] | None = None
        self.decision: Decision | None = None
        """the decision the last :meth:`act` / :meth:`learn` returned (being executed)"""
        self.steps = 0

    def _features(self, features: Sequence[float] | None) -> tuple[np.ndarray, np.ndarray]:
        if features is None:
            return self._default_sparse
        f = features
        if len(f) != self.n_features:
            raise UsageError(f"expected {self.n_features} features, got {len(f)}")
        return sparse_features(f)

    def _run(self, n_steps: int, init: bool, s, sn) -> Decision:
        _, _, key = scalar.run_agent(
            self._p, self._opts, self._tv, s[0], s[1], sn[0], sn[1], self._sched[0],
            self._sched[1], self._W, self._vec, self._sc, self._hrng, self._tv,
            self._key, n_steps, scalar.online_mode(init), self._rec_a, self._rec_th, self._rec_r,
            self._no_trace, 0, self._no_rp)
        self._key = np.uint64(key)  # a Python int would type as int64 on the next call
        self._state = sn
        self.decision = self._pending()
        return self.decision

    def _pending(self) -> Decision:
        return Decision(int(self._sc[layout.C_A]) + 1, float(self._sc[layout.C_THETA]))

    def act(self, features: Sequence[float] | None = None) -> Decision:
        """The first decision, in the state with these features."""
        s = self._features(features)
        return self._run(0, True, s, s)

    def learn(self, reward: float, next_features: Sequence[float] | None = None) -> Decision:
        """Learn from the reward of the last decision; return the next decision."""
        if self._state is None:
            raise UsageError("call act() for the first decision before learn()")
        r = to_float("reward", reward)
        self._rec_r[1] = r
        sn = self._features(next_features)
        self.steps += 1
        return self._run(1, False, self._state, sn)

    # -- introspection ------------------------------------------------------------------
    def _off(self) -> tuple[int, ...]:
        return tuple(layout.vec_layout(self.task.n_actions, self.task.grid().size))

    @property
    def beta(self) -> float:
        return float(self._sc[layout.C_BETA])

    @property
    def sigma(self) -> float:
        return float(self._sc[layout.C_SIGMA])

    @property
    def q_values(self) -> np.ndarray:
        o = self._off()[0]
        return self._vec[o:o + self.task.n_actions].copy()

    @property
    def actor_outputs(self) -> np.ndarray:
        o = self._off()[1]
        return self._vec[o:o + self.task.n_actions].copy()

    @property
    def probabilities(self) -> np.ndarray:
        o = self._off()[2]
        w = self._vec[o:o + self.task.n_actions]
        return w / w.sum()

    @property
    def meta(self) -> float:
        return float(self._sc[layout.C_M1])

    @property
    def meta2(self) -> float:
        """the meta-parameter m2 of model meta-2"""
        return float(self._sc[layout.C_M2])

    @property
    def features(self) -> tuple[float, ...] | None:
        """The state features of the pending decision (dense), or None before :meth:`act`."""
        if self._state is None:
            return None
        dense = np.zeros(self.n_features)
        dense[self._state[0]] = self._state[1]
        return tuple(dense.tolist())

    @property
    def default_features(self) -> tuple[float, ...]:
        """The features :meth:`act` / :meth:`learn` use when given none."""
        return tuple(float(x) for x in self._default_features)

    @property
    def step(self) -> int:
        """Steps learned so far (calls of :meth:`learn` since the start or :meth:`reset`)."""
        return self.steps

    def nonfinite(self) -> str | None:
        """The first of the agent's reported numbers that is NaN or infinite (``"sigma =
        nan"``), or None when all are finite: the pending decision's parameter, beta, sigma,
        the meta-parameters its model computes, the Q-values, actor outputs, probabilities
        and learner weights. (Scratch cells of the work vector, which may hold non-finite
        values by design, are not read.) A rule outside the range where it stays finite
        gives these, e.g. a reward average with a time constant under 0.5."""
        scalars = [("param", self.decision.param if self.decision is not None else 0.0),
                   ("beta", self.beta), ("sigma", self.sigma)]
        if self.model.needs_m1:
            scalars.append(("meta", self.meta))
        if self.model.needs_m2:
            scalars.append(("meta2", self.meta2))
        for name, x in scalars:
            if not math.isfinite(x):
                return f"{name} = {x}"
        for name, arr in (("q_values", self.q_values), ("actor_outputs", self.actor_outputs),
                          ("probabilities", self.probabilities), ("weights", self._W)):
            if not np.isfinite(arr).all():
                return f"{name} hold {arr[~np.isfinite(arr)].flat[0]}"
        return None

    # -- durable state ------------------------------------------------------------------
    def _arrays(self) -> dict[str, np.ndarray]:
        """The kernel's learned arrays, by name (weights, work vector, scalars)."""
        return {"W": self._W, "vec": self._vec, "sc": self._sc}

    def state(self) -> dict[str, Any]:
        """Everything needed to continue this agent exactly, as a JSON-ready dict.

        Floats are Python floats (JSON writes them with ``repr``, which reads back to the same
        bits); the non-finite values some scratch cells hold are the strings ``"nan"``,
        ``"inf"``, ``"-inf"``. The random streams are counter-based
        (:mod:`engagerl.kernels.rng`): their position is the number of draws since the
        stream's start.
        """
        key0 = new_state(self.seed, 0)
        arrays = self._arrays()
        learners: dict[str, Any] = {
            "W": [[_enc(x) for x in row] for row in arrays["W"].tolist()],
            "vec": [_enc(x) for x in arrays["vec"].tolist()],
            "scalars": {n: _enc(x) for n, x in zip(SCALAR_NAMES, arrays["sc"].tolist(),
                                                   strict=True)},
        }
        return {
            "format": STATE_FORMAT,
            "version": STATE_VERSION,
            "spec": self.spec.to_dict(),
            "params": {k: _enc(v) for k, v in self.params.items()},
            "step": int(self.steps),
            "decision": (None if self.decision is None else
                         {"action": self.decision.action, "param": _enc(self.decision.param)}),
            "features": (None if self._state is None else
                         {"index": [int(i) for i in self._state[0]],
                          "value": [_enc(x) for x in self._state[1].tolist()]}),
            "streams": {
                "agent": _draws(self._key, key0[0]),
                "person": [_draws(w, k) for w, k in zip(self._hrng, key0, strict=True)],
            },
            "learners": learners,
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> OnlineAgent:
        """The agent :meth:`state` described, ready to continue (its next call: :meth:`learn`
        if it had taken a decision, else :meth:`act`). A dict of another format or version,
        or whose arrays do not fit its model and configuration, raises :class:`UsageError`."""
        if not isinstance(state, Mapping) or state.get("format") != STATE_FORMAT:
            raise UsageError(f"not an engagerl agent state (its 'format' must be "
                             f"{STATE_FORMAT!r})")
        if state.get("version") not in READ_VERSIONS:
            raise UsageError(f"agent state version {state.get('version')!r} is not readable by "
                             f"this engagerl, which reads versions "
                             f"{', '.join(map(str, READ_VERSIONS))}")
        try:
            return cls._from_state(state)
        except UsageError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            what = f"missing field {exc}" if isinstance(exc, KeyError) else str(exc)
            raise UsageError(f"agent state is malformed ({what}); write it with "
                             "OnlineAgent.state() or save()") from None

    @classmethod
    def _from_state(cls, state: Mapping[str, Any]) -> OnlineAgent:
        params = {k: _dec(v) for k, v in state["params"].items()}
        check_params(params)
        if state["version"] == 1:
            spec = _spec_v1(state, params)
        else:
            d = state["spec"]
            if not isinstance(d, Mapping):
                raise TypeError(f"'spec' must be an object, not {d!r}")
            spec = AgentSpec.from_dict(d)
            # The saved values are the ones the agent learned with; should the preset read
            # otherwise in this engagerl, they are the spec's values (bit-exact continuation).
            uses = get_model(spec.model).uses
            used = {k: v for k, v in params.items() if k in uses}
            if {k: spec.full_params()[k] for k in used} != used:
                spec = dataclasses.replace(spec, params=used)
        agent = cls(spec)
        if set(params) != set(agent.params):
            raise UsageError(f"agent state's parameters must be {', '.join(agent.params)}")
        agent.params = params
        agent._p = param_matrix(params, 1)[0]
        lr = state["learners"]
        scalars = lr["scalars"]
        if set(scalars) != set(SCALAR_NAMES):
            raise UsageError("agent state's learned scalars do not match this engagerl's "
                             f"({', '.join(SCALAR_NAMES)})")
        given = {"W": np.array([[_dec(x) for x in row] for row in lr["W"]], dtype=np.float64),
                 "vec": np.array([_dec(x) for x in lr["vec"]], dtype=np.float64),
                 "sc": np.array([_dec(scalars[n]) for n in SCALAR_NAMES], dtype=np.float64)}
        for name, fresh in agent._arrays().items():
            if given[name].shape != fresh.shape:
                raise UsageError(
                    f"agent state's {name} has shape {given[name].shape}, but model "
                    f"{agent.model.name} with {agent.task.n_actions} actions and "
                    f"{agent.n_features} features needs {fresh.shape}")
            fresh[...] = given[name]  # in place: the arrays keep their layout and dtype
        steps = state["step"]
        if not isinstance(steps, int) or isinstance(steps, bool) or steps < 0:
            raise UsageError("agent state's 'step' must be a whole number >= 0")
        agent.steps = steps
        key0 = new_state(agent.seed, 0)
        streams = state["streams"]
        person = streams["person"]
        if len(person) != key0.size:
            raise UsageError(f"agent state has {len(person)} person streams, not {key0.size}")
        agent._key = _word(streams["agent"], key0[0])
        for s, n in enumerate(person):
            agent._hrng[s] = _word(n, key0[s])
        feats = state["features"]
        if feats is not None:
            idx = np.array([int(i) for i in feats["index"]], dtype=np.int64)
            val = np.array([_dec(x) for x in feats["value"]], dtype=np.float64)
            if (idx.ndim != 1 or idx.size == 0 or idx.shape != val.shape or idx.min() < 0
                    or idx.max() >= agent.n_features):
                raise UsageError(f"agent state's features do not fit {agent.n_features} "
                                 "features")
            agent._state = (idx, val)
            agent.decision = agent._pending()
        dec = state["decision"]
        want = None if agent.decision is None else {"action": agent.decision.action,
                                                    "param": agent.decision.param}
        got = None if dec is None else {"action": int(dec["action"]),
                                        "param": _dec(dec["param"])}
        if got != want:
            raise UsageError("agent state's decision does not match its learned scalars "
                             "(the file was edited or mixes two states)")
        return agent

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`state` to ``path`` (JSON), atomically and durably: when this returns
        the whole file is on disk (file and directory fsynced); a crash leaves the old file
        or the new one, never a mixture. Returns the path."""
        text = json.dumps(self.state(), allow_nan=False, separators=(",", ":"))
        target = Path(path)
        with atomic_open(target, durable=True) as fh:
            fh.write(text + "\n")
        return target

    @classmethod
    def load(cls, path: str | os.PathLike[str], *, model: str | None = None) -> OnlineAgent:
        """The agent saved in ``path`` by :meth:`save`; a missing, truncated or foreign file,
        one of another version, or (with ``model``) one of another model, raises
        :class:`UsageError` with one line."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise UsageError(f"agent state file {str(p)!r} does not exist") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise UsageError(f"cannot read agent state file {str(p)!r}: {exc}") from None
        try:
            state = json.loads(text)
        except json.JSONDecodeError as exc:
            raise UsageError(f"agent state file {str(p)!r} is truncated or not JSON "
                             f"({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
        try:
            agent = cls.from_state(state)
        except UsageError as exc:
            raise UsageError(f"agent state file {str(p)!r}: {exc}") from None
        if model is not None and agent.model.name != get_model(model).name:
            raise UsageError(f"agent state file {str(p)!r} holds model {agent.model.name!r}, "
                             f"not {get_model(model).name!r}")
        return agent


_NONFINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


def _spec_v1(state: Mapping[str, Any], params: Mapping[str, float]) -> AgentSpec:
    """The spec of a version-1 state (``model``, the full ``params``, ``config``): the
    parameters the model reads over the default preset (the saved dict is put back whole)."""
    cfg = state["config"]
    model = get_model(state["model"])
    return AgentSpec(model.name, {k: v for k, v in params.items() if k in model.uses},
                     seed=int(cfg["seed"]), n_actions=int(cfg["n_actions"]),
                     n_features=None if cfg["n_features"] is None else int(cfg["n_features"]),
                     sampling=str(cfg["sampling"]), param_min=_dec(cfg["param_min"]),
                     param_max=_dec(cfg["param_max"]), grid_step=_dec(cfg["grid_step"]),
                     cacla=_flag(cfg["cacla"]), sigma2q_init=_dec(cfg["sigma2q_init"]),
                     sigma_trend=_flag(cfg["sigma_trend"]))


def _enc(x: float) -> float | str:
    """A float for strict JSON: itself when finite (exact through repr), else a name."""
    x = float(x)
    if math.isfinite(x):
        return x
    return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def _dec(x: object) -> float:
    if isinstance(x, str):
        if x in _NONFINITE:
            return _NONFINITE[x]
        raise ValueError(f"{x!r} is not a number")
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise TypeError(f"{x!r} is not a number")
    return float(x)


def _flag(x: object) -> bool:
    if not isinstance(x, bool):
        raise TypeError(f"{x!r} is not true or false")
    return x


def _draws(word: np.uint64 | int, start: np.uint64 | int) -> int:
    """How many draws a counter-based stream made: word = start + n * GOLDEN (mod 2^64)."""
    return ((int(word) - int(start)) * _GOLDEN_INV) % 2**64


def _word(draws: object, start: np.uint64 | int) -> np.uint64:
    if not isinstance(draws, int) or isinstance(draws, bool) or not 0 <= draws < 2**64:
        raise TypeError(f"stream position {draws!r} is not a whole number of draws")
    return np.uint64((int(start) + draws * int(GOLDEN)) % 2**64)
