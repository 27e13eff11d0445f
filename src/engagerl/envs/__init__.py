"""Gymnasium environments. ``import engagerl.envs`` registers ``engagerl/TCDS-v0`` (the
reward is the true engagement), ``engagerl/Headpose-v0`` (the reward comes from engagement
estimated from simulated head-yaw samples) and ``engagerl/Scene-v0`` (the 3D scene, extra
``scene``)."""

from __future__ import annotations

from gymnasium.envs.registration import register as _register
from gymnasium.envs.registration import registry

from engagerl.envs.tcds import TCDSEnv

ENV_IDS = ("engagerl/TCDS-v0", "engagerl/Headpose-v0")  # Scene-v0 needs the extra


def register() -> None:
    """Register the environments (idempotent)."""
    if "engagerl/TCDS-v0" not in registry:
        # No fixed max_episode_steps: the env truncates itself at its task's length, which
        # follows the settings (blocks=10 gives 10 000 steps).
        _register(id="engagerl/TCDS-v0", entry_point="engagerl.envs.tcds:TCDSEnv")
    if "engagerl/Headpose-v0" not in registry:
        _register(id="engagerl/Headpose-v0", entry_point="engagerl.envs.headpose:HeadposeEnv")
    if "engagerl/Scene-v0" not in registry:
        # The 3D scene (extra `scene`: MuJoCo; imported only by gym.make). No fixed
        # max_episode_steps: the env truncates itself at its task's length (task.steps).
        _register(id="engagerl/Scene-v0", entry_point="engagerl.scene.env:SceneEnv")


register()

__all__ = ["ENV_IDS", "TCDSEnv", "register"]
