"""Gymnasium environments. ``import engagerl.envs`` registers ``engagerl/TCDS-v0``."""

from __future__ import annotations

from gymnasium.envs.registration import register as _register
from gymnasium.envs.registration import registry

from engagerl.envs.tcds import TCDSEnv

ENV_IDS = ("engagerl/TCDS-v0",)


def register() -> None:
    """Register the environments (idempotent)."""
    if "engagerl/TCDS-v0" not in registry:
        # No fixed max_episode_steps: the env truncates itself at its task's length, which
        # follows the settings (blocks=10 gives 10 000 steps).
        _register(id="engagerl/TCDS-v0", entry_point="engagerl.envs.tcds:TCDSEnv")
    if "engagerl/Scene-v0" not in registry:
        # The 3D scene (extra `scene`: MuJoCo; imported only by gym.make). No fixed
        # max_episode_steps: the env truncates itself at its task's length (task.steps).
        _register(id="engagerl/Scene-v0", entry_point="engagerl.scene.env:SceneEnv")


register()

__all__ = ["ENV_IDS", "TCDSEnv", "register"]
