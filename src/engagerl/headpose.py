"""Engagement estimated from head pose (seed paper, Section III.B; SPEC.md B).

Observation model: on each trial the person's head yaw is sampled ``n_obs`` times around the
yaw of the cube the robot points at, with a spread ``k * |theta - mu*|`` (degrees), and the
tracker adds Gaussian measurement noise ``sigma_n``. When the robot points at a cube that is
not the expected one, the spread is ``k * wrong_spread``.

Estimator: the mean standard deviation (MSD) of the yaw relative to the pointed cube is read
as the root-mean-square deviation; ``MSD / k`` is the parameter error it implies, which gives
an implied re-engagement ``H_hat`` and the estimate ``e_hat`` follows the same engagement
dynamics driven by ``H_hat``. Optionally the known measurement variance is subtracted first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from engagerl.errors import UsageError
from engagerl.rng import HUMAN_STREAM, normal
from engagerl.task import (
    T_EMAX,
    T_EMIN,
    T_ETA1,
    T_ETA2,
    T_HP_CORR,
    T_HP_K,
    T_HP_NOBS,
    T_HP_WIDTH,
    T_HP_WRONG,
    T_LAM,
    T_SIGMA_N,
    engagement_step,
    reward,
)


@numba.njit(cache=True, inline="always")
def sample_msd2(rng: np.ndarray, spread: float, sigma_n: float, n_obs: int) -> float:
    """Mean squared yaw deviation from the pointed cube over n_obs noisy samples."""
    s = 0.0
    for _ in range(n_obs):
        y = spread * normal(rng, HUMAN_STREAM) + sigma_n * normal(rng, HUMAN_STREAM)
        s += y * y
    return s / n_obs


@numba.njit(cache=True, inline="always")
def implied_h(msd2: float, k: float, width: float, sigma_n: float, correct: bool) -> float:
    """H_hat = 2 (exp(-(MSD/k)^2 / (2 w^2)) - 0.5), MSD^2 optionally less sigma_n^2."""
    if correct:
        msd2 = max(0.0, msd2 - sigma_n * sigma_n)
    d2 = msd2 / (k * k)
    return 2.0 * (math.exp(-d2 / (2.0 * width * width)) - 0.5)


@numba.njit(cache=True, inline="always")
def headpose_respond(rng, tv, a, theta, a_star, mu_star, e_hat):
    """One trial of the head-pose channel: new estimate e_hat and the reward computed from it.

    ``tv`` is the task vector (:meth:`engagerl.task.TaskConfig.vector`).
    """
    k = tv[T_HP_K]
    spread = k * abs(theta - mu_star) if a == a_star else k * tv[T_HP_WRONG]
    msd2 = sample_msd2(rng, spread, tv[T_SIGMA_N], int(tv[T_HP_NOBS]))
    hh = implied_h(msd2, k, tv[T_HP_WIDTH], tv[T_SIGMA_N], tv[T_HP_CORR] != 0.0)
    eh_new = engagement_step(e_hat, True, hh, tv[T_ETA1], tv[T_ETA2], tv[T_EMIN], tv[T_EMAX])
    return eh_new, reward(eh_new, e_hat, tv[T_LAM], tv[T_EMIN], tv[T_EMAX])


@dataclass
class EngagementEstimator:
    """Online engagement estimate from real head-yaw samples (for a robot's tracker).

    >>> est = EngagementEstimator()
    >>> e_hat = est.update([1.0, -0.5, 0.2, 0.1, -1.2], target_yaw=0.0)

    Each :meth:`update` takes one trial's yaw samples (degrees) and the yaw of the object the
    robot points at, and returns the new estimate; :attr:`msd` holds the last MSD.
    """

    k: float = 1.0
    width: float = 10.0
    sigma_n: float = 1.0
    noise_correction: bool = False
    eta1: float = 0.1
    eta2: float = 0.05
    e0: float = 5.0
    e_min: float = 0.0
    e_max: float = 10.0
    e_hat: float = field(init=False)
    msd: float = field(init=False, default=float("nan"))

    def __post_init__(self) -> None:
        if not (self.k > 0 and self.width > 0 and self.sigma_n >= 0):
            raise UsageError("EngagementEstimator needs k > 0, width > 0 and sigma_n >= 0")
        self.e_hat = self.e0

    def implied_h(self, yaws: np.ndarray | list[float], target_yaw: float) -> float:
        y = np.asarray(yaws, dtype=np.float64)
        if y.ndim != 1 or y.size == 0 or not np.all(np.isfinite(y)):
            raise UsageError("yaw samples must be a non-empty 1-D sequence of finite degrees")
        msd2 = float(np.mean((y - float(target_yaw)) ** 2))
        self.msd = math.sqrt(msd2)
        return float(implied_h(msd2, self.k, self.width, self.sigma_n, self.noise_correction))

    def update(self, yaws: np.ndarray | list[float], target_yaw: float) -> float:
        h = self.implied_h(yaws, target_yaw)
        self.e_hat = float(engagement_step(self.e_hat, True, h, self.eta1, self.eta2,
                                           self.e_min, self.e_max))
        return self.e_hat

    def reset(self) -> None:
        self.e_hat = self.e0
        self.msd = float("nan")
