"""The interaction scene as a Gymnasium environment: ``engagerl/Scene-v0``."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from engagerl.errors import UsageError
from engagerl.scene.sim import CAMERAS, Interaction, SceneSettings
from engagerl.task import TaskConfig

TCDS_FEATURES = np.array([0.0, 1.0, 1.0, 0.0, 0.0], dtype=np.float32)
"""The single state of the task (the features of ``engagerl/TCDS-v0``)."""
_TASK_NAMES = frozenset(f.name for f in fields(TaskConfig))
_SCENE_NAMES = frozenset(f.name for f in fields(SceneSettings)) - {"cube_yaws"}


class SceneEnv(gym.Env[np.ndarray, tuple[int, np.ndarray]]):
    """The head-pose task played out in a 3D scene simulated in MuJoCo.

    ## Description
    A small humanoid robot on a table points at one of six cubes; a seated person's head turns
    toward gaze targets drawn from the head-pose model (docs/model.md, "Head-pose channel"),
    driven by neck servos with a human-like peak angular speed, so the yaw the tracker reads
    lags and is smoothed by physics. The reward comes from the engagement estimated from those
    yaw samples, as in ``engagerl/HeadPose-v0``; the person's true engagement follows the
    task's dynamics (docs/model.md, "Task"). See ``docs/scene.md`` and
    :mod:`engagerl.scene.sim` for the gesture, the head and the sensor.

    ## Action Space
    ``Tuple(Discrete(n_actions), Box(param_min, param_max, (1,)))``, as the head-pose task:
    the cube to point at (0-based; at most 6) and the gesture's intensity theta, which sets the
    pointing movement's duration (``gesture_slow`` at param_min to ``gesture_fast`` at
    param_max) and so the arm's peak speed.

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
    tracker samples, degrees), ``optimal_action`` (0-based) and ``mu_star``.

    ## Version History
    * v0: the scene of engagerl 0.1 (position-servo head and arm; yaw from the head's joint
      sensor, or from the robot camera's image with ``tracker="camera"``).
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 1}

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
        if render_mode not in (None, "rgb_array"):
            raise UsageError(f"render_mode={render_mode!r}; valid: None, 'rgb_array'")
        if camera not in CAMERAS:
            raise UsageError(f"camera={camera!r}; valid: {', '.join(CAMERAS)}")
        self.render_mode = render_mode
        self.width, self.height, self.camera = int(width), int(height), camera
        self.metadata = {**self.metadata, "render_fps": 1.0 / sc.trial_duration}
        self.interaction = Interaction(base, sc, seed=0)
        self.task = self.interaction.task
        self.scene = sc
        self.action_space: spaces.Tuple = spaces.Tuple((
            spaces.Discrete(self.task.n_actions),
            spaces.Box(self.task.param_min, self.task.param_max, shape=(1,), dtype=np.float32),
        ))
        self.observation_space = spaces.Box(0.0, 1.0, shape=(5,), dtype=np.float32)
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
        a, param = action
        theta = float(np.asarray(param, dtype=np.float64).reshape(-1)[0])
        rec = self.interaction.trial(int(a) + 1, theta)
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
