"""Named hyperparameter settings of the deep agents (no heavy imports here).

``default`` is each configuration dataclass's own defaults; ``tuned`` the setting chosen by
the tuning budget of ``docs/baselines.md`` ("Deep baselines"), found with::

    python -m engagerl.deep.tune --out deep-tuning

on tuning seeds that the comparison does not use (:data:`TUNING_SEED`).
"""

from __future__ import annotations

from typing import Any

from engagerl.errors import UsageError

DEEP_AGENTS: tuple[str, ...] = ("ppo", "sac", "pdqn")
"""The deep baselines: SB3's PPO and SAC (flattened action), and MP-DQN (this project's)."""

TUNING_SEED = 20_261_215
"""Seed of the tuning runs (the comparison's evaluation seeds are small integers)."""

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "default": {"ppo": {}, "sac": {}, "pdqn": {}},
    "tuned": {"ppo": {}, "sac": {}, "pdqn": {}},
}


def config_class(agent: str) -> type:
    """The hyperparameter dataclass of an agent (imports PyTorch / SB3)."""
    if agent == "pdqn":
        from engagerl.deep.pdqn import PDQNConfig

        return PDQNConfig
    if agent in ("ppo", "sac"):
        from engagerl.deep.sb3 import PPOConfig, SACConfig

        return PPOConfig if agent == "ppo" else SACConfig
    raise UsageError(f"unknown deep agent {agent!r}; valid: {', '.join(DEEP_AGENTS)}")


def preset_config(agent: str, preset: str = "tuned") -> Any:
    """The configuration of ``agent`` under a named preset."""
    if preset not in PRESETS:
        raise UsageError(f"unknown deep-agent preset {preset!r}; valid: {', '.join(PRESETS)}")
    cls = config_class(agent)
    return cls(**PRESETS[preset][agent])


__all__ = ["DEEP_AGENTS", "PRESETS", "TUNING_SEED", "config_class", "preset_config"]
