"""The flat arrays' layout: every index block the kernels and their Python faces share.

The step loop (:mod:`engagerl.kernels.scalar`) takes its inputs and state as flat arrays so
that a run's arrays are handed over once (see that module's docstring); these constants
name their entries: the parameter columns (``P_*``, the order of
``models.PARAM_NAMES``), the option flags (``O_*``), the learned scalars (``C_*``), the
fields of a batched trace (``TR_*``) and of a replay trace (``RP_*``), and the per-run work
vector (:func:`vec_layout`).
"""

from __future__ import annotations

import numba

from engagerl.models import PARAM_INDEX

# Parameter columns (same order as models.PARAM_NAMES).
P_BETA, P_GAMMA, P_ALPHA_Q, P_ALPHA_C, P_ALPHA_A, P_SIGMA, P_GAIN, P_BONUS = range(8)
P_ETA, P_KAPPA, P_VAR_OBS, P_TAU1, P_TAU2, P_MU = range(8, 14)
# The baselines' parameters (docs/baselines.md).
P_EPS0, P_EPS_DECAY, P_EPS_MIN, P_BANDIT_DISCOUNT, P_UCB_C, P_WINDOW, P_TS_SCALE = range(14, 21)
assert PARAM_INDEX["mu"] == P_MU and PARAM_INDEX["ts_scale"] == P_TS_SCALE

# Option flags (int vector `opts`).
O_VALUES, O_BETA, O_SIGMA, O_KALMAN, O_CACLA, O_CONTINUOUS, O_HEADPOSE = range(7)
# Which optional learners to run: a model that does not read a quantity skips it (a replay
# computes them all). Besides saving work, this keeps the hot loop away from quantities
# that decay geometrically into subnormal numbers, on which arithmetic is ~100x slower.
O_NEED_S2Q, O_NEED_M1, O_NEED_M2 = 7, 8, 9
# Meta sigma from the trend (seed paper's Eq. 8 as printed: sigma = G(mu tau2 Delta r_long) =
# G(mu (r_short - r_long))) instead of the accumulated m1 of the TCDS code (0, the default).
O_SIGMA_TREND = 10
# The selection rule (models.SEL_*: softmax, epsilon-greedy, D-UCB, SW-UCB, D-TS) and whether
# the per-arm reward statistics are kept.
O_SELECT, O_NEED_ARMS = 11, 12
N_OPTS = 13

# Scalars of the learned state (array `sc`), kept between calls of the online agent.
(C_R_SHORT, C_R_LONG, C_R_HAT, C_M1, C_M2, C_BETA, C_SIGMA, C_V, C_DELTA, C_DELTA_Q, C_E,
 C_E_HAT, C_A, C_THETA, C_J, C_MU_TAB) = range(16)
# epsilon-greedy's eps_0 d^t for the next decision; rewards entered in the arm statistics.
C_EPS_SCALE, C_ARM_T = 16, 17
N_SCALARS = 18

# Trace fields of batched runs.
TR_E, TR_EHAT, TR_R, TR_A, TR_THETA, TR_BETA, TR_SIGMA = range(7)
N_TRACE = 7

# Columns of a replay trace.
RP_Q, RP_ACT = 0, 6
RP_V, RP_DELTA = 12, 13
RP_PA = 14
RP_SIGMA, RP_R_SHORT, RP_R_MID, RP_META = 20, 21, 22, 23
RP_KV, RP_KCOV = 24, 30
RP_BETA, RP_R_HAT, RP_META2, RP_DELTA_Q = 36, 37, 38, 39
RP_S2Q = 40
RP_LL_A, RP_LL_P = 46, 47
N_REPLAY = 48


# ---------------------------------------------------------------------------------------
# Layout of the per-run work vector `vec` for A actions and G grid points.
@numba.njit(cache=True)
def vec_layout(A: int, G: int):
    """Offsets (Q, ACT, softmax weights, sigma^2_Q, v, P, L, Y, grid buffer, H table, arm
    statistics, size).

    The arm statistics are N_j, S_j (sum of rewards), Q_j (sum of squared rewards) per arm,
    discounted or over SW-UCB's window; that window's (action, reward) ring buffer follows
    ``size`` (2 tau numbers, allocated only for SW-UCB).
    """
    q = 0
    act = q + A
    w = act + A
    s2q = w + A
    kv = s2q + A
    P = kv + A
    L = P + A * A
    Y = L + A * A
    g = Y + 3 * A + 1  # Y: the 2A + 1 sigma-point outputs, then the A Kalman gains
    h = g + G
    arms = h + G
    return q, act, w, s2q, kv, P, L, Y, g, h, arms, arms + 3 * A
