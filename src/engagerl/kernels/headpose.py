"""The head-pose channel's jitted trial (seed paper, Section III.B;
docs/model.md#head-pose-channel): the simulated person's yaw spread, its measurement, and
the estimate and reward the robot computes from it, as the step loop calls it.

The estimator for real yaw samples is :class:`engagerl.headpose.estimator.EngagementEstimator`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from engagerl.kernels.rng import HUMAN_STREAM, normal
from engagerl.task import (
    T_EMAX,
    T_EMIN,
    T_ETA1,
    T_ETA2,
    T_HP_CORR,
    T_HP_K,
    T_HP_MAP,
    T_HP_MSD_REF,
    T_HP_NOBS,
    T_HP_RDELTA,
    T_HP_WIDTH,
    T_HP_WRONG,
    T_LAM,
    T_SIGMA_N,
    engagement_step,
    reward,
    reward_split,
)


# ---------------------------------------------------------------------------------------
# Jitted pieces (used inside the kernel, one trial at a time).
@numba.njit(cache=True, inline="always")
def sample_msd2(rng: np.ndarray, spread: float, sigma_n: float, n_obs: int,
                about_mean: bool = False) -> float:
    """Squared MSD of ``n_obs`` noisy yaw samples, relative to the pointed cube's yaw.

    Each sample is ``spread * z + sigma_n * z'`` degrees from the cube (the cube's yaw cancels).
    ``about_mean``: the sample variance about the samples' mean (n - 1 in the denominator)
    instead of the mean squared deviation from the cube.
    """
    s = 0.0
    s1 = 0.0
    for _ in range(n_obs):
        y = spread * normal(rng, HUMAN_STREAM) + sigma_n * normal(rng, HUMAN_STREAM)
        s += y * y
        s1 += y
    if about_mean:
        if n_obs < 2:
            return 0.0
        return (s - s1 * s1 / n_obs) / (n_obs - 1)
    return s / n_obs


@numba.njit(cache=True, inline="always")
def implied_h(msd2: float, k: float, width: float, sigma_n: float, correct: bool) -> float:
    """H_hat = 2 (exp(-(MSD/k)^2 / (2 w^2)) - 0.5), MSD^2 optionally less sigma_n^2."""
    if correct:
        msd2 = max(0.0, msd2 - sigma_n * sigma_n)
    d2 = msd2 / (k * k)
    return 2.0 * (math.exp(-d2 / (2.0 * width * width)) - 0.5)


@numba.njit(cache=True, inline="always")
def estimate_step(e_hat: float, h_hat: float, instant: bool, eta1: float, eta2: float,
                  e_min: float, e_max: float) -> float:
    """The new estimate: the engagement dynamics driven by H_hat, or its instant reading."""
    if instant:
        return e_min + (e_max - e_min) * 0.5 * (h_hat + 1.0)
    return engagement_step(e_hat, True, h_hat, eta1, eta2, e_min, e_max)


@numba.njit(cache=True, inline="always")
def headpose_respond(rng, tv, a, theta, a_star, mu_star, e_hat, e=0.0, e_new=0.0):
    """One trial of the head-pose channel: new estimate e_hat and the reward computed from it.

    ``tv`` is the task vector (:meth:`engagerl.task.TaskConfig.vector`); ``a`` and ``a_star``
    are 0-based actions. ``e`` and ``e_new`` are the person's real engagement before and after
    the trial: read only with ``hp_reward_delta='true'`` (the reward's change term
    ``e_new - e``), so callers of that setting must pass them. Draws only from the person's
    stream.
    """
    k = tv[T_HP_K]
    spread = k * abs(theta - mu_star) if a == a_star else k * tv[T_HP_WRONG]
    sigma_n = tv[T_SIGMA_N]
    msd2 = sample_msd2(rng, spread, sigma_n, int(tv[T_HP_NOBS]), tv[T_HP_MSD_REF] != 0.0)
    hh = implied_h(msd2, k, tv[T_HP_WIDTH], sigma_n, tv[T_HP_CORR] != 0.0)
    eh_new = estimate_step(e_hat, hh, tv[T_HP_MAP] != 0.0, tv[T_ETA1], tv[T_ETA2], tv[T_EMIN],
                           tv[T_EMAX])
    if tv[T_HP_RDELTA] != 0.0:
        return eh_new, reward_split(eh_new, e_new - e, tv[T_LAM], tv[T_EMIN], tv[T_EMAX])
    return eh_new, reward(eh_new, e_hat, tv[T_LAM], tv[T_EMIN], tv[T_EMAX])
