"""Wrappers that let general-purpose RL libraries drive the project's environments.

The TCDS task's decision is hybrid: a discrete action (which object to point at) and a
continuous parameter (the movement's intensity), ``Tuple(Discrete(n), Box(lo, hi, (1,)))``.
Most libraries (Stable-Baselines3's PPO and SAC among them) need one ``Box`` action;
:class:`FlatHybridAction` provides it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from engagerl.errors import UsageError


def flat_to_hybrid(u: np.ndarray, n_actions: int, low: float, high: float
                   ) -> tuple[int, np.ndarray]:
    """Box(-1, 1, (2,)) -> (action index, parameter): equal bins on u[0], a line on u[1].

    ``k = min(floor((u0 + 1) / 2 * n), n - 1)`` splits [-1, 1] into ``n`` equal bins (bin k
    covers ``[-1 + 2k/n, -1 + 2(k+1)/n)``, the last bin includes 1), and
    ``theta = low + (u1 + 1) / 2 * (high - low)`` maps [-1, 1] onto [low, high]. Both
    components are clipped to [-1, 1] first (PPO's Gaussian policy may leave the box).
    """
    u = np.clip(np.asarray(u, dtype=np.float64).reshape(-1), -1.0, 1.0)
    if u.size != 2:
        raise UsageError(f"FlatHybridAction expects 2 numbers (bin, parameter), got {u.size}")
    k = min(int(np.floor((u[0] + 1.0) * 0.5 * n_actions)), n_actions - 1)
    theta = low + (u[1] + 1.0) * 0.5 * (high - low)
    return k, np.array([theta], dtype=np.float32)


def hybrid_to_flat(k: int, theta: float, n_actions: int, low: float, high: float
                   ) -> np.ndarray:
    """The inverse of :func:`flat_to_hybrid` up to binning: the centre of bin k, theta's image."""
    u0 = -1.0 + (2.0 * k + 1.0) / n_actions
    u1 = 2.0 * (float(theta) - low) / (high - low) - 1.0
    return np.array([u0, u1], dtype=np.float32)


class FlatHybridAction(gym.ActionWrapper):
    """Presents a ``Tuple(Discrete(n), Box(lo, hi, (1,)))`` action as ``Box(-1, 1, (2,))``.

    ``u[0]`` picks the discrete action by equal bins of [-1, 1]; ``u[1]`` is the parameter,
    mapped linearly onto ``[lo, hi]`` (see :func:`flat_to_hybrid`). With the TCDS task's six
    actions, ``u[0]`` in [-1, -2/3) points at object 1, ..., [2/3, 1] at object 6, and
    ``u[1] = 0`` is the parameter 0.

    >>> import gymnasium as gym, engagerl.envs
    >>> env = FlatHybridAction(gym.make("engagerl/TCDS-v0"))
    >>> env.action(np.array([0.9, -0.5]))        # (index 5, i.e. object 6; parameter -50)
    (5, array([-50.], dtype=float32))

    Observations, rewards and ``info`` pass through unchanged. The wrapped environment's
    parameter box must be one-dimensional and bounded.
    """

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        space = env.action_space
        if not (isinstance(space, spaces.Tuple) and len(space.spaces) == 2
                and isinstance(space.spaces[0], spaces.Discrete)
                and isinstance(space.spaces[1], spaces.Box)
                and space.spaces[1].shape == (1,)):
            raise UsageError("FlatHybridAction needs an action space Tuple(Discrete(n), "
                             f"Box(lo, hi, (1,))), got {space}")
        box = space.spaces[1]
        low, high = float(box.low[0]), float(box.high[0])
        if not (np.isfinite(low) and np.isfinite(high) and low < high):
            raise UsageError(f"FlatHybridAction needs finite parameter bounds, got [{low}, {high}]")
        self.n_actions = int(space.spaces[0].n)
        self.param_low = low
        self.param_high = high
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def action(self, action: np.ndarray) -> tuple[int, np.ndarray]:
        return flat_to_hybrid(action, self.n_actions, self.param_low, self.param_high)

    def reverse_action(self, action: tuple[int, np.ndarray]) -> np.ndarray:
        k, theta = action
        return hybrid_to_flat(int(k), float(np.asarray(theta).reshape(-1)[0]), self.n_actions,
                              self.param_low, self.param_high)


__all__ = ["FlatHybridAction", "flat_to_hybrid", "hybrid_to_flat"]
