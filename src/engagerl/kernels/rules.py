"""The agent's rules, one small pure function each, inlined into every step loop.

Each cites its equation (the seed paper's numbering; docs/model.md): the reward averages
and meta-parameters (Eq. 7), the softmax's beta and the exploration width (Eq. 3, 8), the TD
errors (Eq. 1, 5), the actor (Eq. 6), the sigma2_Q update, and the bandit baselines' UCB
index and arm variance (docs/baselines.md). The scalar loop
(:mod:`engagerl.kernels.scalar`) and the lockstep blocks (:mod:`engagerl.kernels.lockstep`)
call the same functions, so both compute the same numbers.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from engagerl.kernels.vmath import vexp
from engagerl.models import (
    B_META1,
    B_META2,
    S_ARM_VAR,
    S_EPSILON,
    S_FIXED,
    S_KALMAN,
    S_META1,
    S_SIGMA2Q,
    S_SIGMA2Q_META1,
    V_KALMAN_BONUS,
    V_KALMAN_UNCERTAINTY,
    V_Q_SIGMA2,
)

SIGMA_FLOOR = 0.1
SIGMOID_RATIO = 19.0  # sigma(0) = sigma_max / 20: sigma_0 = 1 for a range of 200
SIGMA_MAX_FRACTION = 0.1  # 0.1 M, M the parameter range (Eq. 8 of the seed paper)
LOGIT_CAP = 700.0
PROB_FLOOR = 1e-100


@numba.njit(cache=True, inline="always")
def ucb_index(s_j: float, n_j: float, log_n: float, c: float) -> float:
    """D-UCB / SW-UCB index S_j / N_j + c sqrt(log n / N_j) (Garivier & Moulines 2011, Eq. 1-2
    and 3-4, with c = 2 B sqrt(xi)); an arm with N_j = 0 comes first."""
    if n_j > 0.0:
        return s_j / n_j + c * math.sqrt(log_n / n_j)
    return np.inf


@numba.njit(cache=True, inline="always")
def arm_variance(n_j: float, s_j: float, q_j: float) -> float:
    """Reward variance of an arm from its (discounted or windowed) N_j, S_j, Q_j; 0 if unseen."""
    if n_j > 0.0:
        m = s_j / n_j
        return max(q_j / n_j - m * m, 0.0)
    return 0.0


# ---------------------------------------------------------------------------------------
# Scalar pieces of the equations.
@numba.njit(cache=True, inline="always", error_model="numpy")
def sigmoid_width(sigma_max: float, x: float) -> float:
    """sigma_max / (1 + 19 exp(x)) (x = -g P_aa, g m, ...); docs/model.md#the-seven-models."""
    return sigma_max / (1.0 + SIGMOID_RATIO * vexp(x))


@numba.njit(cache=True, inline="always")
def saturation_point(sigma_max: float) -> float:
    """x above which sigmoid_width(sigma_max, x) is below the floor (exp not needed there)."""
    return math.log((sigma_max / SIGMA_FLOOR - 1.0) / SIGMOID_RATIO) + 1e-6


@numba.njit(cache=True, inline="always")
def softmax_value(rule: int, q: float, v: float, p_aa: float, s2q: float, bonus: float
                  ) -> float:
    """What the softmax is taken over, per model (docs/model.md#the-seven-models)."""
    if rule == V_KALMAN_BONUS:
        return v + bonus * p_aa
    if rule == V_Q_SIGMA2:
        return q + bonus * s2q
    if rule == V_KALMAN_UNCERTAINTY:
        return p_aa
    return q


@numba.njit(cache=True, inline="always")
def beta_from_meta(m: float) -> float:
    """beta = max(0, m + 2): rectified affine map of the meta-parameter (Eq. 8)."""
    return max(0.0, m + 2.0)


# ---------------------------------------------------------------------------------------
# The step's phases, as pure functions of the step's numbers (docs/model.md#one-step):
# act on the task (engagerl.task.engagement_step and reward), meta-learn, learn, decide.
# The loop below calls them in that order; each is inlined, and takes and returns scalars
# only (no arrays: see the module docstring).
@numba.njit(cache=True, inline="always")
def meta_learn(r, r_short, r_long, r_hat, m1, m2, tau1, tau2, mu, need_m1, need_m2):
    """Meta-learn (Eq. 7): the short-term reward average r_short (time constant tau1), the
    long-term averages r_long (of r_short) and r_hat (of r), both over tau2, and the
    meta-parameters m1 += mu (r_short - r_long), m2 += mu (r_short - r_hat). Only what the
    model reads is updated (``need_m1``, ``need_m2``)."""
    if need_m1 or need_m2:
        r_short += (r - r_short) / tau1
    if need_m1:
        r_long += (r_short - r_long) / tau2
        m1 += mu * (r_short - r_long)
    if need_m2:
        r_hat += (r - r_hat) / tau2
        m2 += mu * (r_short - r_hat)
    return r_short, r_long, r_hat, m1, m2


@numba.njit(cache=True, inline="always")
def td_errors(r, gamma, qmax, q_sa, v_s, v_n):
    """Learn: Q-learning's error r + gamma max_b Q(s', b) - Q(s, a) (Eq. 1) and the critic's
    r + gamma V(s') - V(s) (Eq. 5)."""
    return r + gamma * qmax - q_sa, r + gamma * v_n - v_s


@numba.njit(cache=True, inline="always")
def actor_step(alpha_a, delta, theta, act_a, cacla):
    """Learn: the actor's step toward the executed parameter, alpha_a delta (theta - act(a))
    (Eq. 6); with CACLA alpha_a (theta - act(a)) when delta > 0, else none."""
    err = theta - act_a
    if cacla:
        return alpha_a * err if delta > 0.0 else 0.0
    return alpha_a * delta * err


@numba.njit(cache=True, inline="always")
def s2q_update(s2q_a, alpha_q, dq):
    """Learn: the executed action's running variance of Q's error, sigma^2_Q(a)."""
    return (1.0 - alpha_q) * s2q_a + alpha_q * dq * dq


@numba.njit(cache=True, inline="always")
def softmax_beta(rule, m1, m2, beta_fixed):
    """Decide: the softmax's inverse temperature, fixed or from a meta-parameter (Eq. 8)."""
    if rule == B_META1:
        return beta_from_meta(m1)
    if rule == B_META2:
        return beta_from_meta(m2)
    return beta_fixed


@numba.njit(cache=True, inline="always")
def exploration_width(rule, sigma_fixed, gain, p_aa, s2q_a, arm_n, arm_s, arm_q, m1, m2,
                      r_short, r_long, r_hat, mu, trend, sigma_max, x_sat):
    """Decide: the chosen action's exploration width sigma (docs/model.md#the-seven-models),
    floored at SIGMA_FLOOR; 0 for epsilon-greedy (no Gaussian). ``p_aa`` is its KTD-Q
    variance, ``s2q_a`` its sigma^2_Q, ``arm_*`` its reward statistics N, S, Q; with
    ``trend`` the meta rules read mu (r_short - r_long) instead of the accumulated m."""
    if rule == S_EPSILON:
        return 0.0  # a uniform draw when exploring, the actor's mean otherwise
    if rule == S_FIXED:
        sigma = sigma_fixed
    elif rule == S_KALMAN:
        sigma = sigmoid_width(sigma_max, -gain * p_aa)
    elif rule == S_SIGMA2Q:
        sigma = sigmoid_width(sigma_max, -gain * s2q_a)
    elif rule == S_SIGMA2Q_META1:
        sigma = sigmoid_width(sigma_max, -gain * s2q_a) + sigmoid_width(sigma_max, gain * m1)
    elif rule == S_ARM_VAR:  # G(-g var_a), the chosen arm's reward variance
        sigma = sigmoid_width(sigma_max, -gain * arm_variance(arm_n, arm_s, arm_q))
    else:
        if trend:  # G(mu tau2 Delta r_long): the trend, not the accumulated level
            x = gain * mu * (r_short - (r_long if rule == S_META1 else r_hat))
        else:
            x = gain * (m1 if rule == S_META1 else m2)
        sigma = SIGMA_FLOOR if x > x_sat else sigmoid_width(sigma_max, x)
    return max(sigma, SIGMA_FLOOR)
