"""Deep RL baselines for the hybrid action (extra ``deep``: PyTorch and Stable-Baselines3).

* ``ppo``, ``sac``: Stable-Baselines3's PPO and SAC on the flattened action
  (:class:`engagerl.envs.wrappers.FlatHybridAction`), :mod:`engagerl.deep.sb3`;
* ``pdqn``: MP-DQN (Bester et al. 2019) on P-DQN (Xiong et al. 2018), written here,
  :mod:`engagerl.deep.pdqn`.

:func:`run_online` scores them as the kernel agents are scored (the true engagement per step
while learning online, one episode per run). This module imports without the extra;
:func:`missing` says what is absent.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Mapping
from typing import Any

import numpy as np

from engagerl.deep.presets import DEEP_AGENTS, PRESETS, TUNING_SEED
from engagerl.errors import UsageError

REQUIRES = ("torch", "stable_baselines3", "gymnasium")


def missing() -> str | None:
    """Why the deep agents cannot run here (a missing package), or None."""
    absent = [m for m in REQUIRES if importlib.util.find_spec(m) is None]
    if absent:
        return (f"the deep agents need {', '.join(absent)}: pip install torch==2.13.0 "
                "&& pip install -e '.[deep]' (a CPU build of PyTorch is enough)")
    return None


def available() -> bool:
    return missing() is None


def run_online(agent: str, task_kwargs: Mapping[str, Any] | None = None, *, steps: int,
               runs: int, seed: int, budget: Mapping[str, Any] | None = None,
               first_run: int = 0, progress: bool = False) -> np.ndarray:
    """True engagement per step, (runs, steps), while a deep agent learns online.

    See :func:`engagerl.deep.online.run_online`.
    """
    reason = missing()
    if reason is not None:
        raise UsageError(reason)
    from engagerl.deep.online import run_online as _run_online

    return _run_online(agent, task_kwargs, steps=steps, runs=runs, seed=seed, budget=budget,
                       first_run=first_run, progress=progress)


__all__ = ["DEEP_AGENTS", "PRESETS", "REQUIRES", "TUNING_SEED", "available", "missing",
           "run_online"]
