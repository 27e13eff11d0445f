"""The softmax models' lockstep block: its lane count and the rows of its state.

See :mod:`engagerl.kernels.lockstep` for why a block's numbers live in one array of rows.
"""

from __future__ import annotations

import numba

from engagerl.kernels.layout import TR_A, TR_BETA, TR_E, TR_EHAT, TR_R, TR_SIGMA, TR_THETA

LANES = 16
"""Runs per block (per thread at a time): four 256-bit vectors of float64 (measured on the
2-core machine, 2 threads, R = 10 000: meta 3.26e7 agent-steps/s with 16 lanes, 3.16e7
with 8; fixed 1.97e7 and 1.87e7)."""


# ---------------------------------------------------------------------------------------
# The block loop.
#
# Every number a lane keeps is one element of a single array ``Z`` of rows of ROW floats
# (row r, lane ln at Z[r, ln]), the rows at fixed offsets (the R_* constants). With one
# array and a constant row length, the compiler sees that two rows never overlap (their
# distance is a multiple of ROW known at compile time) and vectorises every lane loop
# without run-time overlap checks; with one array per quantity it needs a check per pair
# of arrays, gives up past eight of them, and the loop stays scalar. The lane count is a
# run-time argument (<= ROW) so that the lane loops are vectorised rather than unrolled.
# The lane loops hold no branches: each value is computed and the lane's one selected.
ROW = 16
"""Row length of the block's state (the largest lane count)."""
MAX_A = 8
"""Actions the lockstep path covers (more: the scalar path)."""
MAX_F = 4
"""Non-zero state features it covers."""

(R_RSHORT, R_RLONG, R_RHAT, R_M1, R_M2, R_E, R_R, R_V, R_TOTAL, R_BETA, R_SIGMA, R_THETA,
 R_SUME, R_SUMR, R_CENTER, R_U, R_S2A, R_QMAX, R_QSA, R_ACTA, R_DQ, R_DELTA, R_STEPA, R_C,
 R_A, R_J, R_D0, R_RAT, R_LRAT, R_Q2, R_SLOW, R_W) = range(32)
(R_GAMMA, R_ALPHA_Q, R_ALPHA_C, R_ALPHA_A, R_BETA_FIX, R_SIGMA_FIX, R_GAIN, R_BONUS, R_MU,
 R_TAU1, R_TAU2) = range(32, 43)
R_SHIFT = 43  # (float32) the softmax's largest capped logit
R_H = 44  # the task's re-engagement H of each lane's parameter
R_Q = 48
R_ACT = R_Q + MAX_A
R_S2Q = R_ACT + MAX_A
R_WGT = R_S2Q + MAX_A
R_WV = R_WGT + MAX_A
R_WQ = R_WV + MAX_F
R_WA = R_WQ + MAX_A * MAX_F
N_ROWS = R_WA + MAX_A * MAX_F


@numba.njit(cache=True, inline="always", error_model="numpy")
def record_lanes(trace, Z, i0, n, t):
    """Write step t's trace column (t + 1) of the block's first n lanes, runs i0.."""
    col = t + 1
    for ln in range(n):
        trace[TR_E, i0 + ln, col] = Z[R_E, ln]
        trace[TR_EHAT, i0 + ln, col] = Z[R_E, ln]
        trace[TR_R, i0 + ln, col] = Z[R_R, ln] if t >= 0 else 0.0
        trace[TR_A, i0 + ln, col] = Z[R_A, ln] + 1
        trace[TR_THETA, i0 + ln, col] = Z[R_THETA, ln]
        trace[TR_BETA, i0 + ln, col] = Z[R_BETA, ln]
        trace[TR_SIGMA, i0 + ln, col] = Z[R_SIGMA, ln]
