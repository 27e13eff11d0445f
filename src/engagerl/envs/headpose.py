"""The head-pose task as a Gymnasium environment: the reward comes from estimated engagement."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from engagerl.envs.tcds import TCDS_FEATURES, feature_space, hybrid_action_space
from engagerl.errors import UsageError
from engagerl.kernels.headpose import headpose_respond
from engagerl.kernels.rng import new_state
from engagerl.task import TaskConfig, engagement_step, reengagement


class HeadposeEnv(gym.Env[np.ndarray, tuple[int, np.ndarray]]):
    """The TCDS task seen through a head-pose tracker (the seed paper's Section III.B).

    ## Description
    The person's true engagement follows the dynamics of the TCDS task (``docs/model.md``,
    "Task"), but the robot never sees it: after each decision the simulated tracker draws
    ``hp_n_obs`` noisy head-yaw samples around the pointed object, and the reward is computed
    from the engagement *estimated* from their spread (``docs/model.md``, "Head-pose channel";
    :mod:`engagerl.headpose`). This is the task the seed paper's head-pose experiments run,
    the kernel's ``reward_source='headpose'``.

    ## Action Space
    ``Tuple(Discrete(n_actions), Box(param_min, param_max, (1,)))``, as ``engagerl/TCDS-v0``;
    :class:`engagerl.envs.wrappers.FlatHybridAction` flattens it to ``Box(-1, 1, (2,))``.

    ## Observation Space
    ``Box(0, 1, (5,))``: the constant state features ``[0, 1, 1, 0, 0]`` of the TCDS task.

    ## Rewards
    ``r = (1 - lam) (e_hat - 5) / 5 + lam * 2 (e_hat - e_hat_prev)``: the TCDS reward of the
    estimate ``e_hat``, not of the true engagement.

    ## Starting State
    True engagement and estimate both ``e0 = 5``. The person's random stream (head-yaw
    samples) is keyed from ``self.np_random`` at each ``reset`` (``self.person_key``).

    ## Episode End
    Never terminates; truncated after ``task.steps`` decisions (the length of the ``mu_star``
    schedule when one is given, else ``blocks * block_length``).

    ## Arguments
    ``HeadposeEnv(task=TaskConfig(reward_source="headpose", ...), snap_to_grid=False)``, or
    any :class:`engagerl.task.TaskConfig` setting by name (``reward_source`` is set to
    ``'headpose'``). ``info`` carries ``engagement`` (the true one), ``e_hat``,
    ``optimal_action`` (0-based) and ``mu_star``.

    ## Version History
    * v0: the head-pose channel of the seed paper.
    """

    metadata = {"render_modes": []}

    def __init__(self, task: TaskConfig | None = None, snap_to_grid: bool = False,
                 **settings: Any) -> None:
        base = task or TaskConfig(reward_source="headpose")
        try:
            base = TaskConfig(**{**base.__dict__, **settings, "reward_source": "headpose"})
        except TypeError as exc:
            raise UsageError(f"unknown task setting for the head-pose task: {exc}") from None
        self.task = base
        self.snap_to_grid = snap_to_grid
        self.action_space = hybrid_action_space(base)
        self.observation_space = feature_space()
        self._a_star, self._mu_star = base.schedule_arrays()
        self._tv = base.vector()
        self.person_key = 0
        self._person = new_state(0, 0)
        self._t = 0
        self._e = base.e0
        self._e_hat = base.e0

    def _info(self) -> dict[str, Any]:
        k = min(self._t, self._a_star.size - 1)
        return {"engagement": float(self._e), "e_hat": float(self._e_hat),
                "optimal_action": int(self._a_star[k]), "mu_star": float(self._mu_star[k]),
                "step": self._t}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        # The person's stream is the kernel's (seed = person_key, run 0), so that
        # engagerl.engine.drive(..., seed=person_key) replays an episode exactly.
        self.person_key = int(self.np_random.integers(2**62))
        self._person = new_state(self.person_key, 0)
        self._t = 0
        self._e = self.task.e0
        self._e_hat = self.task.e0
        return TCDS_FEATURES.copy(), self._info()

    def step(self, action: tuple[int, np.ndarray]
             ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a, param = action
        theta = float(np.asarray(param, dtype=np.float64).reshape(-1)[0])
        task = self.task
        theta = min(max(theta, task.param_min), task.param_max)
        if self.snap_to_grid:
            theta = task.param_min + task.grid_step * round(
                (theta - task.param_min) / task.grid_step)
        k = min(self._t, self._a_star.size - 1)
        a_opt, mu_opt = int(self._a_star[k]), float(self._mu_star[k])
        h = reengagement(theta, mu_opt, task.width)
        e_new = engagement_step(self._e, int(a) == a_opt, h, task.eta1, task.eta2,
                                task.e_min, task.e_max)
        self._e_hat, r = headpose_respond(self._person, self._tv, int(a), theta, a_opt, mu_opt,
                                          self._e_hat, self._e, e_new)
        self._e = e_new
        self._t += 1
        truncated = self._t >= self._a_star.size
        return TCDS_FEATURES.copy(), float(r), False, truncated, self._info()


__all__ = ["HeadposeEnv"]
