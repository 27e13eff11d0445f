"""The TCDS 2018 interaction task as a Gymnasium environment."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from engagerl.envs.checks import RENDER_MODES, check_action, check_render_mode
from engagerl.errors import UsageError
from engagerl.task import TaskConfig, engagement_step, reengagement, reward

TCDS_FEATURES = np.array([0.0, 1.0, 1.0, 0.0, 0.0], dtype=np.float32)


def hybrid_action_space(task: TaskConfig) -> spaces.Tuple:
    """Tuple(Discrete(n_actions), Box(param_min, param_max, (1,))): which object, and the
    movement's parameter (shared by the task's environments)."""
    return spaces.Tuple((
        spaces.Discrete(task.n_actions),
        spaces.Box(task.param_min, task.param_max, shape=(1,), dtype=np.float32),
    ))


def feature_space() -> spaces.Box:
    """The single state's feature vector [0, 1, 1, 0, 0] of the original."""
    return spaces.Box(0.0, 1.0, shape=(len(TCDS_FEATURES),), dtype=np.float32)


class TCDSEnv(gym.Env[np.ndarray, tuple[int, np.ndarray]]):
    """A simulated person whose engagement rewards the robot (Khamassi et al., TCDS 2018).

    ## Description
    The robot picks one of ``n_actions`` discrete actions (e.g. pointing at one of six
    objects) and a continuous parameter (e.g. the movement's intensity). Only the currently
    optimal action with a parameter near the optimal value mu* re-engages the person;
    anything else lets engagement decay. The optimal (action, mu*) changes every
    ``block_length`` steps, so the task is non-stationary.

    ## Action Space
    ``Tuple(Discrete(n_actions), Box(param_min, param_max, (1,)))``: the action index
    (0-based here, as Gymnasium counts; 1-based in the paper's figures, session logs, the
    server and ``OnlineAgent``: index k is their action k + 1) and its parameter, clipped to
    the box. With ``snap_to_grid=True`` the parameter is rounded to the original grid
    (-100:5:100). A non-finite parameter, or an index outside ``0..n_actions - 1``, is refused
    (``ValueError``; the same check in every environment: :mod:`engagerl.envs.checks`).

    ## Observation Space
    ``Box(0, 1, (5,))``: the state feature vector of the original, ``[0, 1, 1, 0, 0]``
    (a single state: the task is a bandit in a parameterized action space).

    ## Rewards
    ``r = (1 - lam) (e - 5) / 5 + lam * 2 (e - e_prev)`` with engagement e in [0, 10]:
    the level and the change of engagement, lam = 0.7.

    ## Starting State
    Engagement ``e0 = 5``; the first block's optimal (action, mu*) is (6, -50) in the
    paper's numbering, i.e. action index 5 here.

    ## Episode End
    Never terminates; truncated after the task's length, ``blocks * block_length`` steps
    (5000 by default), so ``gym.make("engagerl/TCDS-v0", blocks=10)`` runs 10 000 steps.

    ## Arguments
    ``gymnasium.make("engagerl/TCDS-v0", task=TaskConfig(...), snap_to_grid=False)``; any
    :class:`engagerl.task.TaskConfig` setting may also be passed by name as a keyword
    (``blocks=3``, ``width=5.0``...). ``info`` carries ``engagement``, ``optimal_action``
    (0-based like the action's index, so ``action[0] == info["optimal_action"]`` tests it;
    add 1 for the numbering of logs, the server and ``OnlineAgent``) and ``mu_star``.

    ## Rendering
    ``render_mode=None`` (default) or ``"rgb_array"``: ``render()`` returns a plot of the
    episode so far (needs matplotlib, extra ``gym``).

    ## Version History
    * v0: the task of TCDS 2018 (true engagement as the reward).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 4}

    def __init__(self, task: TaskConfig | None = None, snap_to_grid: bool = False,
                 render_mode: str | None = None, **settings: Any) -> None:
        self.render_mode = check_render_mode(render_mode, "TCDS-v0")
        base = task or TaskConfig()
        if settings:
            try:
                base = TaskConfig(**{**base.__dict__, **settings})
            except TypeError as exc:
                raise UsageError(f"unknown task setting for TCDS-v0: {exc}") from None
        if base.reward_source != "engagement":
            raise UsageError("TCDS-v0 rewards the true engagement; use reward_source="
                             "'engagement'")
        self.task = base
        self.snap_to_grid = snap_to_grid
        self.action_space = hybrid_action_space(base)
        self.observation_space = feature_space()
        self._a_star, self._mu_star = base.schedule_arrays()
        self._t = 0
        self._e = base.e0
        self._history: list[tuple[float, int, float]] = []  # (engagement, action, theta)

    def _info(self) -> dict[str, Any]:
        k = min(self._t, self._a_star.size - 1)
        return {"engagement": float(self._e), "optimal_action": int(self._a_star[k]),
                "mu_star": float(self._mu_star[k]), "step": self._t}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._t = 0
        self._e = self.task.e0
        self._history = [(self._e, -1, float("nan"))]
        return TCDS_FEATURES.copy(), self._info()

    def step(self, action: tuple[int, np.ndarray]
             ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a, theta = check_action(action, self.task)
        task = self.task
        if self.snap_to_grid:
            theta = task.param_min + task.grid_step * round(
                (theta - task.param_min) / task.grid_step)
        k = min(self._t, self._a_star.size - 1)
        h = reengagement(theta, float(self._mu_star[k]), task.width)
        e_new = engagement_step(self._e, a == int(self._a_star[k]), h, task.eta1,
                                task.eta2, task.e_min, task.e_max)
        r = reward(e_new, self._e, task.lam, task.e_min, task.e_max)
        self._e = e_new
        self._t += 1
        self._history.append((e_new, a, theta))
        truncated = self._t >= self._a_star.size
        return TCDS_FEATURES.copy(), float(r), False, truncated, self._info()

    def render(self) -> np.ndarray | None:
        """With ``render_mode="rgb_array"``: a plot of the episode so far (engagement, and
        the chosen action and parameter against the optimal ones) as an RGB array."""
        if self.render_mode is None:
            return None
        from engagerl.envs.render import episode_plot

        a_star = self._a_star[: max(self._t, 1)]
        mu_star = self._mu_star[: max(self._t, 1)]
        return episode_plot(self._history, a_star, mu_star, self.task)
