"""The interaction scene as a Gymnasium environment: ``engagerl/Scene-v0``."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from engagerl.envs.checks import RENDER_MODES, check_action, check_render_mode
from engagerl.envs.tcds import TCDS_FEATURES, feature_space, hybrid_action_space
from engagerl.errors import UsageError
from engagerl.scene.sim import CAMERAS, Interaction, SceneSettings
from engagerl.task import TaskConfig

_TASK_NAMES = frozenset(f.name for f in fields(TaskConfig))
_SCENE_NAMES = frozenset(f.name for f in fields(SceneSettings)) - {"cube_yaws"}


class SceneEnv(gym.Env[np.ndarray, tuple[int, np.ndarray]]):
    """The head-pose task played out in a 3D scene simulated in MuJoCo.

    ## Description
    A small humanoid robot on a table points at one of six cubes; a seated person's head turns
    toward gaze targets drawn from the head-pose model (docs/model.md, "Head-pose channel"),
    driven by neck servos with a human-like peak angular speed, so the yaw the tracker reads
    lags and is smoothed by physics. The reward comes from the engagement estimated from those
    yaw samples, as in ``engagerl/Headpose-v0``; the person's true engagement follows the
    task's dynamics (docs/model.md, "Task"). See ``docs/scene.md`` and
    :mod:`engagerl.scene.sim` for the gesture, the head and the sensor.

    ## Action Space
    ``Tuple(Discrete(n_actions), Box(param_min, param_max, (1,)))``, as the head-pose task:
    the cube to point at (0-based, as Gymnasium counts, at most 6; session logs, ``engagerl
    scene``'s trials.csv, the server and ``OnlineAgent`` number the cubes 1..n, index k being
    their action k + 1) and the gesture's intensity theta, clipped to the box, which sets the
    pointing movement's duration (``gesture_slow`` at param_min to ``gesture_fast`` at
    param_max) and so the arm's peak speed. A non-finite theta or an index outside
    ``0..n_actions - 1`` is refused (``ValueError``; :mod:`engagerl.envs.checks`, shared by
    every environment).

    ## Observation Space
    ``Box(0, 1, (5,))``: the constant state features ``[0, 1, 1, 0, 0]`` of the task.

    ## Rewards
    ``r = (1 - lam) (e_hat - 5) / 5 + lam * 2 (e_hat - e_hat_prev)``: the task's reward of the
    engagement estimated from the trial's head-yaw samples.

    ## Starting State
    Engagement and estimate ``e0 = 5``; the robot's arm at rest; the person looking at the
    robot. The person's random stream (gaze targets, tracker noise) is keyed from
    ``self.np_random`` at each ``reset``.

    ## Episode End
    Never terminates; truncated after ``task.steps`` trials (the schedule's length: the
    ``mu_star`` schedule when one is given, else ``blocks * block_length``).

    ## Arguments
    ``gymnasium.make("engagerl/Scene-v0", task=TaskConfig(...), scene=SceneSettings(...),
    render_mode=None | "rgb_array", width=320, height=240, camera="overview")``; any
    :class:`engagerl.task.TaskConfig` or :class:`engagerl.scene.sim.SceneSettings` setting may
    also be passed by name (``n_actions=1``, ``sigma_n=2.0``, ``ideal_head=True``,
    ``head_peak_speed=200.0``...). ``render()`` returns the chosen camera's frame after the last
    trial. ``info`` carries ``engagement`` (the true one), ``e_hat``, ``yaw`` (the trial's
    tracker samples, degrees), ``optimal_action`` (0-based like the action's index; add 1
    for the numbering of logs, the server and ``OnlineAgent``) and ``mu_star``.

    ## Version History
    * v0: the scene of engagerl 0.1 (position-servo head and arm; yaw from the head's joint
      sensor, or from the robot camera's image with ``tracker="camera"``).
    """

    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": 1}

    def __init__(self, task: TaskConfig | None = None, scene: SceneSettings | None = None,
                 render_mode: str | None = None, width: int = 320, height: int = 240,
                 camera: str = "overview", **settings: Any) -> None:
        unknown = [k for k in settings if k not in _TASK_NAMES and k not in _SCENE_NAMES]
        if unknown:
            raise UsageError(f"unknown setting(s) for Scene-v0: {', '.join(unknown)}; valid: "
                             "any TaskConfig or SceneSettings field")
        base = task or TaskConfig(reward_source="headpose")
        task_kw = {k: v for k, v in settings.items() if k in _TASK_NAMES}
        scene_kw = {k: v for k, v in settings.items() if k in _SCENE_NAMES}
        try:
            base = TaskConfig(**{**base.__dict__, **task_kw, "reward_source": "headpose"})
            sc = SceneSettings(**{**(scene or SceneSettings()).__dict__, **scene_kw})
        except TypeError as exc:
            raise UsageError(f"bad setting for Scene-v0: {exc}") from None
        check_render_mode(render_mode, "Scene-v0")
        if camera not in CAMERAS:
            raise UsageError(f"camera={camera!r}; valid: {', '.join(CAMERAS)}")
        self.render_mode = render_mode
        self.width, self.height, self.camera = int(width), int(height), camera
        self.metadata = {**self.metadata, "render_fps": 1.0 / sc.trial_duration}
        self.interaction = Interaction(base, sc, seed=0)
        self.task = self.interaction.task
        self.scene = sc
        self.action_space: spaces.Tuple = hybrid_action_space(self.task)
        self.observation_space = feature_space()
        self._yaw = np.zeros(0)

    def _info(self) -> dict[str, Any]:
        inter = self.interaction
        a, mu = inter.optimum()
        return {"engagement": float(inter.engagement), "e_hat": float(inter.estimator.e_hat),
                "yaw": self._yaw.copy(), "optimal_action": a - 1, "mu_star": mu,
                "step": inter.t}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.interaction.reset(int(self.np_random.integers(2**62)))
        self._yaw = np.zeros(0)
        return TCDS_FEATURES.copy(), self._info()

    def step(self, action: tuple[int, np.ndarray]
             ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a, theta = check_action(action, self.task)
        rec = self.interaction.trial(a + 1, theta)  # the interaction counts actions 1..n
        self._yaw = rec.yaw
        truncated = self.interaction.t >= self.interaction.steps
        return TCDS_FEATURES.copy(), float(rec.reward), False, truncated, self._info()

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return self.interaction.physics.render(self.camera, self.width, self.height)

    def close(self) -> None:
        self.interaction.physics.close()


__all__ = ["SceneEnv"]
