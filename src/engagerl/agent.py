"""The agent in a robot's loop: one decision at a time, rewards from outside.

>>> agent = OnlineAgent("meta", preset="tcds-best", seed=1)
>>> d = agent.act()                      # first decision: d.action (1..n), d.param
>>> d = agent.learn(reward=0.3)          # learn from it, get the next decision

The agent runs the same compiled step as the batched engine (:mod:`engagerl.kernel`), so a
recorded interaction replayed through :func:`engagerl.engine.replay_log` gives the same
internal values. Learners are linear in the state features: pass ``features`` to
:meth:`act` / ``next_features`` to :meth:`learn` for multi-state tasks (default: the
single state of the TCDS task).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from engagerl import kernel
from engagerl.engine import (
    SIGMA2Q_INIT,
    TCDS_FEATURES,
    AgentOptions,
    option_vector,
    sparse_features,
)
from engagerl.errors import UsageError
from engagerl.models import check_params, get_model, param_matrix, preset_params, to_float
from engagerl.rng import new_state
from engagerl.task import TaskConfig


@dataclass(frozen=True)
class Decision:
    action: int
    """discrete action, 1-based"""
    param: float
    """its continuous parameter"""


class OnlineAgent:
    """One agent of a given model, stepped by the caller (a robot, a simulator, a Gym loop)."""

    def __init__(self, model: str = "meta", params: Mapping[str, float] | None = None, *,
                 preset: str = "default", seed: int = 0, n_actions: int = 6,
                 n_features: int | None = None, sampling: str = "grid",
                 param_min: float = -100.0, param_max: float = 100.0, grid_step: float = 5.0,
                 cacla: bool = False, sigma2q_init: float = SIGMA2Q_INIT,
                 sigma_trend: bool = False) -> None:
        self.model = get_model(model)
        full = preset_params(self.model.name, preset)
        for k, v in (params or {}).items():
            if k not in full:
                raise UsageError(f"unknown parameter {k!r}; valid: {', '.join(full)}")
            full[k] = to_float(k, v)
        check_params(full)
        self.params = full
        self.task = TaskConfig(n_actions=n_actions, schedule=((1, 0.0),), sampling=sampling,
                               param_min=param_min, param_max=param_max, grid_step=grid_step,
                               cube_yaws=(0.0,) * max(n_actions, 6))
        self.n_features = len(TCDS_FEATURES) if n_features is None else int(n_features)
        if self.n_features < 1:
            raise UsageError("n_features must be >= 1")
        self._default_features = (TCDS_FEATURES if n_features is None
                                  else (1.0,) * self.n_features)
        self.seed = seed
        self.sigma2q_init = float(sigma2q_init)
        self._opts = option_vector(self.model, self.task,
                                   AgentOptions(cacla=cacla, sigma_trend=sigma_trend))
        self._p = param_matrix(full, 1)[0]
        self._tv = self.task.vector()
        self._sched = self.task.schedule_arrays()
        self._no_trace = np.empty((kernel.N_TRACE, 0, 0))
        self._no_rp = np.empty((0, kernel.N_REPLAY))
        self._rec_a = np.zeros(1, dtype=np.int64)
        self._rec_th = np.zeros(1)
        self._rec_r = np.zeros(2)
        self.reset()

    def reset(self) -> None:
        """Forget everything learned; the next call must be :meth:`act`."""
        self._W, self._vec, self._sc = kernel.new_state(self.n_features, self.task.n_actions,
                                                        self.task.grid().size,
                                                        self.sigma2q_init)
        streams = new_state(self.seed, 0)
        self._hrng = streams
        self._key = streams[0]
        self._state: tuple[np.ndarray, np.ndarray] | None = None
        self.steps = 0

    def _features(self, features: Sequence[float] | None) -> tuple[np.ndarray, np.ndarray]:
        f = self._default_features if features is None else features
        if len(f) != self.n_features:
            raise UsageError(f"expected {self.n_features} features, got {len(f)}")
        return sparse_features(f)

    def _run(self, n_steps: int, init: bool, s, sn) -> Decision:
        _, _, key = kernel.agent_run(
            self._p, self._opts, self._tv, s[0], s[1], sn[0], sn[1], self._sched[0],
            self._sched[1], self._W, self._vec, self._sc, self._hrng, self._tv,
            self._key, n_steps, init, True, False, self._rec_a, self._rec_th, self._rec_r,
            self._no_trace, 0, self._no_rp)
        self._key = np.uint64(key)  # a Python int would type as int64 on the next call
        self._state = sn
        return Decision(int(self._sc[kernel.C_A]) + 1, float(self._sc[kernel.C_THETA]))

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
        return tuple(kernel.vec_layout(self.task.n_actions, self.task.grid().size))

    @property
    def beta(self) -> float:
        return float(self._sc[kernel.C_BETA])

    @property
    def sigma(self) -> float:
        return float(self._sc[kernel.C_SIGMA])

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
        return float(self._sc[kernel.C_M1])
