"""Score a deep agent as the kernel agents are scored: online learning, one episode per run.

:func:`run_online` gives, for each run, the true engagement after each of ``steps``
decisions while the agent learns from scratch in the task (no pre-training: every decision
it takes, from its first, counts). Run ``i`` is seeded from ``(seed, i)`` alone, so its
result does not depend on how many runs are asked for.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields, replace
from typing import Any

import gymnasium as gym
import numpy as np

from engagerl.deep.presets import DEEP_AGENTS, PRESETS, config_class, preset_config
from engagerl.envs.headpose import HeadposeEnv
from engagerl.envs.tcds import TCDSEnv
from engagerl.errors import UsageError
from engagerl.task import TaskConfig

BUDGET_KEYS = ("preset", "params")


def make_task_env(task_kwargs: Mapping[str, Any] | None = None) -> gym.Env[Any, Any]:
    """The environment of a task given as :class:`~engagerl.task.TaskConfig` settings.

    ``reward_source='headpose'`` gives :class:`~engagerl.envs.headpose.HeadposeEnv`, anything
    else ``engagerl/TCDS-v0``'s :class:`~engagerl.envs.tcds.TCDSEnv` (no time limit wrapper:
    the environment truncates itself at ``task.steps``).
    """
    try:
        task = TaskConfig(**dict(task_kwargs or {}))
    except TypeError as exc:
        raise UsageError(f"unknown task setting: {exc}") from None
    if task.reward_source == "headpose":
        return HeadposeEnv(task=task)
    return TCDSEnv(task=task)


class EngagementLog(gym.Wrapper):
    """Writes ``info['engagement']`` of each step into ``self.engagement[t]``, t = 0, 1, ..."""

    def __init__(self, env: gym.Env[Any, Any], steps: int) -> None:
        super().__init__(env)
        self.engagement = np.full(steps, np.nan)
        self.t = 0

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, r, terminated, truncated, info = self.env.step(action)
        if self.t >= self.engagement.size:
            raise RuntimeError(f"the agent took more than the {self.engagement.size} steps "
                               "asked for")
        self.engagement[self.t] = info["engagement"]
        self.t += 1
        return obs, r, terminated, truncated, info


def run_seed(seed: int, run: int) -> int:
    """The seed of run ``run`` (torch, NumPy, the environment), a function of (seed, run) only."""
    return int(np.random.SeedSequence([int(seed) % 2**63, int(run)]).generate_state(1)[0]
               % 2**31)


def agent_config(agent: str, budget: Mapping[str, Any] | None = None) -> Any:
    """The hyperparameters a run uses: the preset (default ``tuned``), then ``params``."""
    budget = dict(budget or {})
    bad = [k for k in budget if k not in BUDGET_KEYS]
    if bad:
        raise UsageError(f"unknown budget key(s) {', '.join(bad)}; valid: "
                         f"{', '.join(BUDGET_KEYS)}")
    cfg = preset_config(agent, str(budget.get("preset", "tuned")))
    overrides = dict(budget.get("params") or {})
    names = {f.name for f in fields(config_class(agent))}
    bad = [k for k in overrides if k not in names]
    if bad:
        raise UsageError(f"unknown {agent} setting(s) {', '.join(bad)}; valid: "
                         f"{', '.join(sorted(names))}")
    cfg = replace(cfg, **overrides)
    cfg.validate()
    return cfg


def run_online(agent: str, task_kwargs: Mapping[str, Any] | None = None, *, steps: int,
               runs: int, seed: int, budget: Mapping[str, Any] | None = None,
               first_run: int = 0, progress: bool = False) -> np.ndarray:
    """True engagement per step, shape (runs, steps), while ``agent`` learns online.

    ``agent`` is one of :data:`DEEP_AGENTS`; ``task_kwargs`` are
    :class:`~engagerl.task.TaskConfig` settings (``reward_source='headpose'`` for the
    head-pose task); each run is one episode of ``steps`` decisions (at most ``task.steps``)
    learnt from scratch, the engagement recorded after each decision. ``budget`` may name a
    ``preset`` (``'tuned'``, the default, or ``'default'``) and ``params``, a dict of
    hyperparameter overrides. Runs ``first_run .. first_run + runs - 1`` are computed (to
    split a batch across processes with the same results). PyTorch runs on one CPU thread.
    """
    if agent not in DEEP_AGENTS:
        raise UsageError(f"unknown deep agent {agent!r}; valid: {', '.join(DEEP_AGENTS)}")
    if runs < 1 or steps < 1 or first_run < 0:
        raise UsageError("run_online needs runs >= 1, steps >= 1 and first_run >= 0")
    cfg = agent_config(agent, budget)
    horizon = make_task_env(task_kwargs).unwrapped.task.steps  # type: ignore[attr-defined]
    if steps > horizon:
        raise UsageError(f"steps={steps} exceeds the task's length ({horizon} decisions); "
                         "lengthen the task (blocks, or the mu_star schedule)")
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    out = np.empty((runs, steps))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=runs, desc=f"{agent} runs", unit="run")
    try:
        for i in range(runs):
            env = EngagementLog(make_task_env(task_kwargs), steps)
            s = run_seed(seed, first_run + i)
            if agent == "pdqn":
                from engagerl.deep import pdqn

                pdqn.train_online(env, cfg, steps=steps, seed=s)
            else:
                from engagerl.deep import sb3

                sb3.train_online(env, cfg, steps=steps, seed=s)
            if env.t != steps:
                raise RuntimeError(f"{agent} took {env.t} of {steps} steps")
            out[i] = env.engagement
            if bar is not None:
                bar.update(1)
    finally:
        torch.set_num_threads(threads)
        if bar is not None:
            bar.close()
    return out


__all__ = ["BUDGET_KEYS", "DEEP_AGENTS", "PRESETS", "EngagementLog", "agent_config",
           "make_task_env", "run_online", "run_seed"]
