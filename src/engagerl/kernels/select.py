"""The bandit baselines' action selection (epsilon-greedy, D-UCB, SW-UCB, D-TS;
docs/baselines.md), one decision of one run, as the scalar loop takes it.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from engagerl.kernels.rng import GOLDEN, mix64, to_unit, zig_normal
from engagerl.kernels.rules import ucb_index
from engagerl.models import SEL_DTS, SEL_EPSILON, SEL_SWUCB


# ---------------------------------------------------------------------------------------
# The baselines' selection rules (docs/baselines.md).
@numba.njit(cache=True, inline="always")
def select_baseline(vec, o_q, o_w, o_arm, A, rule, eps_scale, eps_min, ucb_c, ts_scale, win,
                    arm_t, key, draw, rec_a, t, a_prev):
    """The action of a baseline: (a, the trace's beta, exploratory step?, stream key).

    * epsilon-greedy ([6] of the seed paper): eps_t = max(eps_min, eps_0 d^t); with
      probability eps_t a uniform action (and, in the caller, a uniform parameter), else the
      first maximum of Q. The trace's beta holds eps_t.
    * D-UCB / SW-UCB (Garivier & Moulines 2011): the first maximum of
      S_j / N_j + c sqrt(log n / N_j), n = sum_j N_j (discounted) or min(t, tau) (window).
    * D-TS (after Raj & Kalyani 2017, with Gaussian posteriors): the maximum of one draw per
      arm from N(S_j / (N_j + 1), s^2 / (N_j + 1)) (discounted statistics, a prior of one
      pseudo-observation at 0); the normals come from :func:`engagerl.kernels.rng.zig_normal`.
    ``vec[o_w:]`` gets the action's probabilities where they are known (epsilon-greedy), else
    a one-hot vector on the chosen action.
    """
    beta = 0.0
    explore = False
    a = a_prev
    if rule == SEL_EPSILON:
        eps = max(eps_min, eps_scale)
        beta = eps
        g = 0
        for j in range(1, A):
            if vec[o_q + j] > vec[o_q + g]:
                g = j
        if draw:
            key += GOLDEN
            explore = to_unit(mix64(key)) < eps
            if explore:
                key += GOLDEN
                a = min(int(to_unit(mix64(key)) * A), A - 1)
            else:
                a = g
        elif t + 2 < rec_a.shape[0]:
            a = rec_a[t + 2]
        for j in range(A):
            vec[o_w + j] = eps / A + (1.0 - eps if j == g else 0.0)
        return a, beta, explore, key
    if rule == SEL_DTS:
        g = 0
        if draw:
            best = -np.inf
            for j in range(A):
                z, key = zig_normal(key)
                n1 = vec[o_arm + j] + 1.0
                x = vec[o_arm + A + j] / n1 + ts_scale * z / math.sqrt(n1)
                if x > best:
                    best = x
                    g = j
            a = g
        elif t + 2 < rec_a.shape[0]:
            a = rec_a[t + 2]
    else:  # D-UCB, SW-UCB
        if rule == SEL_SWUCB:
            n = float(min(arm_t, win))
        else:
            n = 0.0
            for j in range(A):
                n += vec[o_arm + j]
        log_n = math.log(n) if n > 1.0 else 0.0
        best = -np.inf
        g = 0
        for j in range(A):
            x = ucb_index(vec[o_arm + A + j], vec[o_arm + j], log_n, ucb_c)
            if x > best:
                best = x
                g = j
        if draw:
            a = g
        elif t + 2 < rec_a.shape[0]:
            a = rec_a[t + 2]
    for j in range(A):
        vec[o_w + j] = 1.0 if j == a else 0.0
    return a, beta, explore, key
