"""The head-pose task as a Gymnasium environment: the reward comes from estimated engagement."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from engagerl.envs.checks import RENDER_MODES, check_action, check_render_mode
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
    ``Tuple(Discrete(n_actions), Box(param_min, param_max, (1,)))``, as ``engagerl/TCDS-v0``:
    the action index (0-based, as Gymnasium counts; session logs, the server and
    ``OnlineAgent`` number actions 1..n, index k being their action k + 1) and its parameter,
    clipped to the box; a non-finite parameter or an index outside ``0..n_actions - 1`` is
    refused (``ValueError``; :mod:`engagerl.envs.checks`, shared by every environment).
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
    ``gymnasium.make("engagerl/Headpose-v0", task=TaskConfig(reward_source="headpose", ...),
    snap_to_grid=False, render_mode=None)``, or any :class:`engagerl.task.TaskConfig` setting
    by name (``reward_source`` is set to ``'headpose'``). ``info`` carries ``engagement`` (the
    true one), ``e_hat``, ``optimal_action`` (0-based like the action's index; add 1 for the
    numbering of logs, the server and ``OnlineAgent``) and ``mu_star``.

    ## Rendering
    ``render_mode=None`` (default) or ``"rgb_array"``: ``render()`` returns a plot of the
    episode so far, the true engagement and its estimate above, the chosen parameter below
    (needs matplotlib, extra ``gym``).

    ## Version History
    * v0: the head-pose channel of the seed paper.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 4}

    def __init__(self, task: TaskConfig | None = None, snap_to_grid: bool = False,
                 render_mode: str | None = None, **settings: Any) -> None:
        self.render_mode = check_render_mode(render_mode, "Headpose-v0")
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
        self._history: list[tuple[float, int, float]] = []  # (engagement, action, theta)
        self._estimates: list[float] = []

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
        self._history = [(self._e, -1, float("nan"))]
        self._estimates = [self._e_hat]
        return TCDS_FEATURES.copy(), self._info()

    def step(self, action: tuple[int, np.ndarray]
             ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a, theta = check_action(action, self.task)
        task = self.task
        if self.snap_to_grid:
            theta = task.param_min + task.grid_step * round(
                (theta - task.param_min) / task.grid_step)
        k = min(self._t, self._a_star.size - 1)
        a_opt, mu_opt = int(self._a_star[k]), float(self._mu_star[k])
        h = reengagement(theta, mu_opt, task.width)
        e_new = engagement_step(self._e, a == a_opt, h, task.eta1, task.eta2,
                                task.e_min, task.e_max)
        self._e_hat, r = headpose_respond(self._person, self._tv, a, theta, a_opt, mu_opt,
                                          self._e_hat, self._e, e_new)
        self._e = e_new
        self._t += 1
        self._history.append((e_new, a, theta))
        self._estimates.append(float(self._e_hat))
        truncated = self._t >= self._a_star.size
        return TCDS_FEATURES.copy(), float(r), False, truncated, self._info()

    def render(self) -> np.ndarray | None:
        """With ``render_mode="rgb_array"``: a plot of the episode so far (engagement and its
        estimate, the chosen action and parameter against the optimal ones) as RGB."""
        if self.render_mode is None:
            return None
        from engagerl.envs.render import episode_plot

        n = max(self._t, 1)
        return episode_plot(self._history, self._a_star[:n], self._mu_star[:n], self.task,
                            estimate=self._estimates)


__all__ = ["HeadposeEnv"]
