"""Stable-Baselines3's PPO and SAC on the hybrid-action tasks, through ``FlatHybridAction``.

Both learn online: one call of ``model.learn`` runs the agent in the task for exactly
``steps`` decisions and updates it as it goes (PPO after each rollout of ``n_steps``
decisions, SAC after every decision once ``learning_starts`` are stored), so every decision
counts towards the score, as the kernel agents' do. A callback stops learning at ``steps``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback

from engagerl.envs.wrappers import FlatHybridAction
from engagerl.errors import UsageError


@dataclass(frozen=True)
class PPOConfig:
    """PPO's hyperparameters that this project sets (SB3's defaults for the others)."""

    learning_rate: float = 3e-4
    """Adam step size"""
    n_steps: int = 64
    """decisions per rollout (one policy update after each)"""
    batch_size: int = 64
    """minibatch size of an update"""
    n_epochs: int = 4
    """passes over each rollout"""
    gamma: float = 0.9
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    clip_range: float = 0.2
    """PPO clip range"""
    ent_coef: float = 0.01
    """entropy bonus (keeps the policy exploring)"""
    hidden: int = 64
    """units of each of the two hidden layers (policy and value)"""

    def validate(self) -> None:
        _positive(self, ("learning_rate", "n_steps", "batch_size", "n_epochs", "clip_range",
                         "hidden"), "PPO")
        _unit(self, ("gamma", "gae_lambda"), "PPO")
        if self.ent_coef < 0:
            raise UsageError(f"PPO setting ent_coef={self.ent_coef} must be >= 0")

    def model(self, env: gym.Env[Any, Any], seed: int) -> PPO:
        self.validate()
        return PPO("MlpPolicy", env, learning_rate=self.learning_rate, n_steps=self.n_steps,
                   batch_size=self.batch_size, n_epochs=self.n_epochs, gamma=self.gamma,
                   gae_lambda=self.gae_lambda, clip_range=self.clip_range,
                   ent_coef=self.ent_coef, seed=seed, device="cpu",
                   policy_kwargs={"net_arch": [self.hidden, self.hidden]})


@dataclass(frozen=True)
class SACConfig:
    """SAC's hyperparameters that this project sets (SB3's defaults for the others)."""

    learning_rate: float = 3e-4
    """Adam step size (actor, critics, entropy coefficient)"""
    buffer_size: int = 10_000
    """replay buffer capacity"""
    batch_size: int = 64
    """transitions per gradient step"""
    learning_starts: int = 100
    """decisions (uniformly random) before the first gradient step"""
    gamma: float = 0.9
    """discount factor"""
    tau: float = 0.005
    """Polyak step of the target critics"""
    train_freq: int = 1
    """decisions between gradient steps"""
    hidden: int = 64
    """units of each of the two hidden layers (actor and critics)"""

    def validate(self) -> None:
        _positive(self, ("learning_rate", "buffer_size", "batch_size", "train_freq", "hidden"),
                  "SAC")
        _unit(self, ("gamma", "tau"), "SAC")
        if self.learning_starts < 0:
            raise UsageError("SAC setting learning_starts must be >= 0")

    def model(self, env: gym.Env[Any, Any], seed: int) -> SAC:
        self.validate()
        return SAC("MlpPolicy", env, learning_rate=self.learning_rate,
                   buffer_size=self.buffer_size, batch_size=self.batch_size,
                   learning_starts=self.learning_starts, gamma=self.gamma, tau=self.tau,
                   train_freq=self.train_freq, gradient_steps=1, seed=seed, device="cpu",
                   policy_kwargs={"net_arch": [self.hidden, self.hidden]})


def _positive(cfg: object, names: tuple[str, ...], algo: str) -> None:
    for name in names:
        if not getattr(cfg, name) > 0:
            raise UsageError(f"{algo} setting {name}={getattr(cfg, name)} must be > 0")


def _unit(cfg: object, names: tuple[str, ...], algo: str) -> None:
    for name in names:
        if not 0.0 <= getattr(cfg, name) <= 1.0:
            raise UsageError(f"{algo} setting {name}={getattr(cfg, name)} must lie in [0, 1]")


class _StopAfter(BaseCallback):
    """Calls ``on_step(info)`` after each decision; stops learning after ``steps``."""

    def __init__(self, steps: int, on_step: Callable[[dict[str, Any]], None] | None) -> None:
        super().__init__()
        self.steps = steps
        self.report = on_step
        self.count = 0

    def _on_step(self) -> bool:
        if self.report is not None:
            self.report(self.locals["infos"][0])
        self.count += 1
        return self.count < self.steps


def train_online(env: gym.Env[Any, Any], config: PPOConfig | SACConfig, *, steps: int,
                 seed: int, on_step: Callable[[dict[str, Any]], None] | None = None
                 ) -> BaseAlgorithm:
    """Learn online on a hybrid-action environment for exactly ``steps`` decisions.

    ``env`` has the project's ``Tuple(Discrete(n), Box(lo, hi, (1,)))`` action space; it is
    flattened with :class:`~engagerl.envs.wrappers.FlatHybridAction`. ``on_step`` sees each
    decision's ``info`` (e.g. the true engagement) in order.
    """
    flat = FlatHybridAction(env)
    model = config.model(flat, seed)  # SB3 seeds torch, NumPy and the env's first reset
    callback = _StopAfter(steps, on_step)
    # total_timesteps only bounds the loop; the callback stops at exactly `steps` decisions.
    model.learn(total_timesteps=steps + _rollout(config), callback=callback)
    if callback.count != steps:
        raise RuntimeError(f"SB3 stopped after {callback.count} of {steps} decisions")
    return model


def _rollout(config: PPOConfig | SACConfig) -> int:
    return config.n_steps if isinstance(config, PPOConfig) else 1


__all__ = ["PPOConfig", "SACConfig", "train_online"]
