"""Gymnasium environments. ``import engagerl.envs`` registers ``engagerl/TCDS-v0``."""

from __future__ import annotations

from gymnasium.envs.registration import register as _register
from gymnasium.envs.registration import registry

from engagerl.envs.tcds import TCDSEnv

ENV_IDS = ("engagerl/TCDS-v0",)


def register() -> None:
    """Register the environments (idempotent)."""
    if "engagerl/TCDS-v0" not in registry:
        _register(id="engagerl/TCDS-v0", entry_point="engagerl.envs.tcds:TCDSEnv",
                  max_episode_steps=5000)


register()

__all__ = ["ENV_IDS", "TCDSEnv", "register"]
