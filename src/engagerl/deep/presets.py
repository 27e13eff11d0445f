"""Named hyperparameter settings of the deep agents (no heavy imports here).

``default`` is each configuration dataclass's own defaults; ``tuned`` the best setting of
each agent's grid (:data:`engagerl.deep.tune.GRIDS`) under the tuning budget of
``docs/baselines.md`` ("Deep baselines"): 2 online runs of the whole 5000-decision TCDS task
per setting, on the tuning seed :data:`TUNING_SEED`, which the comparison does not use. Found
with::

    python -m engagerl.deep.tune --runs 2 --steps 5000 --out deep-tuning

whose table and choice are kept in ``src/engagerl/deep/tuning/`` (``tuning.csv``,
``best.json``; the test suite checks that ``tuned`` is ``best.json``'s choice).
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
    "tuned": {
        # mean engagement on the tuning runs: 1.42 (PPO), 4.53 (SAC), 4.35 (MP-DQN)
        "ppo": {"learning_rate": 0.01, "n_steps": 32, "batch_size": 32},
        "sac": {"learning_rate": 0.03},
        "pdqn": {"learning_rate_q": 0.003, "learning_rate_actor": 0.0003, "epsilon_end": 0.05},
    },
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
