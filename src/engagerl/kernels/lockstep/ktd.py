"""The Kalman models (kalman-ql, kalman-uncertainty) in lockstep: KTD-Q vectorised across runs.

The scalar loop (:func:`engagerl.kernels.scalar.run_agent`) runs KTD-Q's sigma-point update
(:func:`engagerl.kernels.ktd.ktd_update`, docs/model.md#ktd-q) one run at a time: a 6 x 6
Cholesky factor whose square roots and divisions form one long dependency chain, then 13
sigma points and their maxima, every step. Here, as in :mod:`engagerl.kernels.lockstep`, a thread
advances a block of runs together, every number of a run one element of a row of the
block's state ``Z`` (the layout of :mod:`engagerl.kernels.lockstep`, with the Kalman rows after
its own), and the update is a few loops over the lanes without branches, which the
compiler turns into vector instructions: the square roots and divisions of 16
factorisations at once, each lane's chain independent of its neighbours'. For the TCDS
shape (6 actions) the factor is written out entry by entry and the update is 14 lane loops
(:func:`_ktd_lanes6`), and with 2 features the decision's outputs, covariance update and
softmax are one more (:func:`_decide6`); other shapes take one lane loop per operation
(:func:`_ktd_block`, about 200 of them for 6 actions; measured on kalman-ql, R = 1000, 2
threads: 8.6e6 agent-steps/s that way, 1.56e7 with :func:`_ktd_lanes6`, 1.66e7 with
:func:`_decide6` as well). The square root is llvm.sqrt (:func:`_sqrt`): numba's
math.sqrt calls libm, whose errno branch kept every loop holding one scalar.

Each lane computes exactly the scalar path's operations in the scalar path's order (the
factor's entries, the maxima scanned row by row with the same strict comparison, the sums
term by term), and both paths take the softmax's and the width sigma's exponentials from
:func:`engagerl.kernels.vmath.vexp`, so a run's numbers are the scalar path's bit for bit. Where the
factorisation fails in a lane ((n + kappa) P not positive definite), that lane's mean and
covariance are left as they are, as the scalar path's ``ok = False`` branch does; the lane's
other numbers of that step are computed and dropped.

What is not computed: Q-learning (its weights and TD error), which neither Kalman model
reads in a batched run (the softmax is over the KTD values, sigma from their variance),
and the reward averages, which they do not read either. The covariance P stays exactly
symmetric on the scalar path (its update K_i K_c P_yy is the same product either way
round), so its lower triangle is kept here (rows of packed (i, j), j <= i), and the
learning step's covariance update and the decision's inflation P <- (1 + eta) P are one
loop per entry.

Covered: kalman-ql and kalman-uncertainty on the grid with the task's engagement reward,
up to ``lockstep.rows.MAX_A`` actions and ``lockstep.rows.MAX_F`` non-zero features
(:func:`lockstep.softmax.supports`); every run draws from its own streams, so its result does not
depend on the lanes, the batch, the chunk or the threads.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

from engagerl.kernels.layout import (
    O_CACLA,
    O_VALUES,
    P_ALPHA_A,
    P_ALPHA_C,
    P_BETA,
    P_BONUS,
    P_ETA,
    P_GAIN,
    P_GAMMA,
    P_KAPPA,
    P_VAR_OBS,
)
from engagerl.kernels.lockstep.rows import (
    MAX_A,
    MAX_F,
    N_ROWS,
    R_A,
    R_ACT,
    R_ACTA,
    R_ALPHA_A,
    R_ALPHA_C,
    R_BETA,
    R_BETA_FIX,
    R_BONUS,
    R_C,
    R_CENTER,
    R_DELTA,
    R_E,
    R_GAIN,
    R_GAMMA,
    R_J,
    R_R,
    R_SIGMA,
    R_STEPA,
    R_SUME,
    R_SUMR,
    R_THETA,
    R_TOTAL,
    R_U,
    R_V,
    R_WA,
    R_WGT,
    R_WV,
    ROW,
    record_lanes,
)
from engagerl.kernels.lockstep.spread import G_ROWS, GW, _draw_grid_block
from engagerl.kernels.rng import GOLDEN, mix64, stream_key, to_unit
from engagerl.kernels.rules import (
    LOGIT_CAP,
    SIGMA_FLOOR,
    SIGMA_MAX_FRACTION,
)
from engagerl.kernels.rules import sigmoid_width as vsigmoid_width
from engagerl.kernels.vmath import vexp
from engagerl.models import V_KALMAN_BONUS
from engagerl.task import (
    T_E0,
    T_EMAX,
    T_EMIN,
    T_ETA1,
    T_ETA2,
    T_LAM,
    T_PMAX,
    T_PMIN,
    T_STEP,
    T_WIDTH,
    reengagement,
    reward,
)

N_TRI = MAX_A * (MAX_A + 1) // 2
"""Entries of a packed lower triangle of MAX_A x MAX_A (entry (i, j), j <= i, at
i (i + 1) / 2 + j)."""

# The Kalman rows of Z, after lockstep's own.
(K_ETA, K_VAR_OBS, K_SCALE, K_W0, K_WJ, K_GROW, K_OK, K_T, K_MP, K_MM, K_XA, K_LA, K_YHAT,
 K_PYY, K_INNOV, K_PAA) = range(N_ROWS, N_ROWS + 16)
K_V = N_ROWS + 16  # the action values v_j
K_P = K_V + MAX_A  # the covariance P, lower triangle
K_L = K_P + N_TRI  # the Cholesky factor of (n + kappa) P, lower triangle
K_Y = K_L + N_TRI  # the sigma points' outputs y_0..y_2n, then y_j - yhat
K_K = K_Y + 2 * MAX_A + 1  # the gain K
K_PMP = K_K + MAX_A  # per column c: max over rows i < c of v_i + 0.0 (plus points)
K_PMM = K_PMP + MAX_A  # and of v_i (minus points)
N_KROWS = K_PMM + MAX_A


@intrinsic
def _sqrt(typingctx, x):
    """The square root, correctly rounded (llvm.sqrt: one instruction, and it vectorises;
    numba's math.sqrt calls libm's, whose errno path for x < 0 keeps a loop scalar). NaN
    for x < 0."""
    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.sqrt", [d], ir.FunctionType(d, [d]))
        return builder.call(fn, args)
    return types.float64(types.float64), codegen


@numba.njit(cache=True, inline="always")
def _tri(i: int, j: int) -> int:
    return i * (i + 1) // 2 + j


@numba.njit(cache=True, inline="always", error_model="numpy")
def _ktd_block(Z, L, A):
    """ktd.ktd_update for every lane (action Z[R_A], reward Z[R_R]), lane loops only.

    The factor, the sigma-point outputs, yhat, P_yy and the gain as the scalar update computes
    them, term by term in its order; the new v is written here for the lanes whose factor
    exists, the new P (with the decision's inflation) by the caller, :func:`_grow_block`.
    """
    n = A
    for ln in range(L):
        Z[K_OK, ln] = 1.0
    # Lower Cholesky factor of (n + kappa) P, column by column (ktd.ktd_update's order).
    for j in range(n):
        jj = K_L + _tri(j, j)
        for i in range(j, n):
            pr = K_P + _tri(i, j)
            for ln in range(L):
                Z[K_T, ln] = Z[K_SCALE, ln] * Z[pr, ln]
            for k in range(j):
                ik = K_L + _tri(i, k)
                jk = K_L + _tri(j, k)
                if i == j:
                    for ln in range(L):
                        lv = Z[jk, ln]
                        Z[K_T, ln] -= lv * lv
                else:
                    for ln in range(L):
                        Z[K_T, ln] -= Z[ik, ln] * Z[jk, ln]
            if i == j:
                for ln in range(L):
                    s = Z[K_T, ln]
                    good = s > 0.0
                    Z[K_OK, ln] = Z[K_OK, ln] if good else 0.0
                    Z[jj, ln] = _sqrt(s)  # NaN where s < 0: that lane's update is dropped
            else:
                ij = K_L + _tri(i, j)
                for ln in range(L):
                    Z[ij, ln] = Z[K_T, ln] / Z[jj, ln]
    # Sigma points X_0 = v, X_{c+1} = v + L[:, c], X_{c+1+n} = v - L[:, c]; y = X[a] - gamma
    # max(X). Column c is 0 above row c: there X = v + 0.0 (plus) or v (minus), whose running
    # maxima over the rows i < c come first, in the scalar scan's order.
    for ln in range(L):
        Z[K_MP, ln] = -np.inf
        Z[K_MM, ln] = -np.inf
        Z[K_XA, ln] = 0.0
    for c in range(n):
        fc = float(c)
        vr = K_V + c
        for ln in range(L):
            Z[K_PMP + c, ln] = Z[K_MP, ln]
            Z[K_PMM + c, ln] = Z[K_MM, ln]
            v = Z[vr, ln]
            xp = v + 0.0
            mp = Z[K_MP, ln]
            mm = Z[K_MM, ln]
            Z[K_MP, ln] = xp if xp > mp else mp
            Z[K_MM, ln] = v if v > mm else mm
            Z[K_XA, ln] = v if Z[R_A, ln] == fc else Z[K_XA, ln]
    for ln in range(L):  # y_0 = v_a - gamma max(v)
        Z[K_Y, ln] = Z[K_XA, ln] - Z[R_GAMMA, ln] * Z[K_MM, ln]
    for c in range(n):
        for ln in range(L):
            Z[K_MP, ln] = Z[K_PMP + c, ln]
            Z[K_MM, ln] = Z[K_PMM + c, ln]
            Z[K_LA, ln] = 0.0
        for i in range(c, n):
            fi = float(i)
            vr = K_V + i
            lr = K_L + _tri(i, c)
            for ln in range(L):
                v = Z[vr, ln]
                lv = Z[lr, ln]
                xp = v + lv
                xm = v - lv
                mp = Z[K_MP, ln]
                mm = Z[K_MM, ln]
                Z[K_MP, ln] = xp if xp > mp else mp
                Z[K_MM, ln] = xm if xm > mm else mm
                Z[K_LA, ln] = lv if Z[R_A, ln] == fi else Z[K_LA, ln]
        yp = K_Y + 1 + c
        ym = K_Y + 1 + c + n
        for ln in range(L):
            g = Z[R_GAMMA, ln]
            xa = Z[K_XA, ln]
            la = Z[K_LA, ln]
            Z[yp, ln] = (xa + la) - g * Z[K_MP, ln]
            Z[ym, ln] = (xa - la) - g * Z[K_MM, ln]
    # yhat, P_yy (weights w_0, w_j), term by term.
    for ln in range(L):
        Z[K_YHAT, ln] = Z[K_W0, ln] * Z[K_Y, ln]
    for j in range(1, 2 * n + 1):
        yr = K_Y + j
        for ln in range(L):
            Z[K_YHAT, ln] += Z[K_WJ, ln] * Z[yr, ln]
    for ln in range(L):
        d = Z[K_Y, ln] - Z[K_YHAT, ln]
        Z[K_PYY, ln] = Z[K_VAR_OBS, ln] + Z[K_W0, ln] * (d * d)
        Z[K_INNOV, ln] = Z[R_R, ln] - Z[K_YHAT, ln]
    for j in range(1, 2 * n + 1):
        yr = K_Y + j
        for ln in range(L):
            d = Z[yr, ln] - Z[K_YHAT, ln]
            Z[K_PYY, ln] += Z[K_WJ, ln] * (d * d)
            Z[yr, ln] = d  # from here on, y_j - yhat
    # K = P_vy / P_yy (the 2n spread points; row i of L is 0 right of the diagonal, and those
    # zero terms are added too, as the scalar sum does), then v <- v + K (r - yhat).
    for i in range(n):
        kr = K_K + i
        for ln in range(L):
            Z[kr, ln] = 0.0
        for c in range(n):
            dp = K_Y + 1 + c
            dm = K_Y + 1 + c + n
            if c <= i:
                lr = K_L + _tri(i, c)
                for ln in range(L):
                    wj = Z[K_WJ, ln]
                    li = Z[lr, ln]
                    Z[kr, ln] += wj * li * Z[dp, ln] - wj * li * Z[dm, ln]
            else:
                for ln in range(L):
                    wj = Z[K_WJ, ln]
                    Z[kr, ln] += wj * 0.0 * Z[dp, ln] - wj * 0.0 * Z[dm, ln]
        vr = K_V + i
        for ln in range(L):
            kk = Z[kr, ln] / Z[K_PYY, ln]
            Z[kr, ln] = kk
            v = Z[vr, ln]
            vn = v + kk * Z[K_INNOV, ln]
            Z[vr, ln] = vn if Z[K_OK, ln] != 0.0 else v


TCDS_A = 6
"""Actions of the TCDS task: :func:`_ktd_lanes6` has them as a constant."""


@numba.njit(cache=True, inline="always", error_model="numpy")
def _ktd_lanes6(Z, L):
    """:func:`_ktd_block` for 6 actions in 14 lane loops instead of about 200: the factor
    written out entry by entry (one lane loop of straight-line code, its square roots and
    divisions vectorised across the lanes), then one loop per sigma-point column, one for
    yhat and P_yy, one per gain entry; every loop inside a lane loop has constant bounds and
    masks instead of branches, so the compiler unrolls it and vectorises the lane loop.
    The operations and their order are :func:`_ktd_block`'s (ktd.ktd_update's); a
    difference of a - b - c for (a - b) - c or of a zero left out, exact, is all."""
    n = TCDS_A
    for ln in range(L):
        scale = Z[K_SCALE, ln]
        ok = True
        s = scale * Z[K_P + 0, ln]
        ok = ok & (s > 0.0)
        l00 = _sqrt(s)  # NaN where s < 0: that lane's update is dropped
        Z[K_L + 0, ln] = l00
        l10 = (scale * Z[K_P + 1, ln]) / l00
        Z[K_L + 1, ln] = l10
        l20 = (scale * Z[K_P + 3, ln]) / l00
        Z[K_L + 3, ln] = l20
        l30 = (scale * Z[K_P + 6, ln]) / l00
        Z[K_L + 6, ln] = l30
        l40 = (scale * Z[K_P + 10, ln]) / l00
        Z[K_L + 10, ln] = l40
        l50 = (scale * Z[K_P + 15, ln]) / l00
        Z[K_L + 15, ln] = l50
        s = scale * Z[K_P + 2, ln] - l10 * l10
        ok = ok & (s > 0.0)
        l11 = _sqrt(s)
        Z[K_L + 2, ln] = l11
        l21 = (scale * Z[K_P + 4, ln] - l20 * l10) / l11
        Z[K_L + 4, ln] = l21
        l31 = (scale * Z[K_P + 7, ln] - l30 * l10) / l11
        Z[K_L + 7, ln] = l31
        l41 = (scale * Z[K_P + 11, ln] - l40 * l10) / l11
        Z[K_L + 11, ln] = l41
        l51 = (scale * Z[K_P + 16, ln] - l50 * l10) / l11
        Z[K_L + 16, ln] = l51
        s = scale * Z[K_P + 5, ln] - l20 * l20 - l21 * l21
        ok = ok & (s > 0.0)
        l22 = _sqrt(s)
        Z[K_L + 5, ln] = l22
        l32 = (scale * Z[K_P + 8, ln] - l30 * l20 - l31 * l21) / l22
        Z[K_L + 8, ln] = l32
        l42 = (scale * Z[K_P + 12, ln] - l40 * l20 - l41 * l21) / l22
        Z[K_L + 12, ln] = l42
        l52 = (scale * Z[K_P + 17, ln] - l50 * l20 - l51 * l21) / l22
        Z[K_L + 17, ln] = l52
        s = scale * Z[K_P + 9, ln] - l30 * l30 - l31 * l31 - l32 * l32
        ok = ok & (s > 0.0)
        l33 = _sqrt(s)
        Z[K_L + 9, ln] = l33
        l43 = (scale * Z[K_P + 13, ln] - l40 * l30 - l41 * l31 - l42 * l32) / l33
        Z[K_L + 13, ln] = l43
        l53 = (scale * Z[K_P + 18, ln] - l50 * l30 - l51 * l31 - l52 * l32) / l33
        Z[K_L + 18, ln] = l53
        s = scale * Z[K_P + 14, ln] - l40 * l40 - l41 * l41 - l42 * l42 - l43 * l43
        ok = ok & (s > 0.0)
        l44 = _sqrt(s)
        Z[K_L + 14, ln] = l44
        l54 = (scale * Z[K_P + 19, ln] - l50 * l40 - l51 * l41 - l52 * l42 - l53 * l43) / l44
        Z[K_L + 19, ln] = l54
        s = scale * Z[K_P + 20, ln] - l50 * l50 - l51 * l51 - l52 * l52 - l53 * l53 - l54 * l54
        ok = ok & (s > 0.0)
        l55 = _sqrt(s)
        Z[K_L + 20, ln] = l55
        Z[K_OK, ln] = 1.0 if ok else 0.0
        a = Z[R_A, ln]
        xa = 0.0
        xmax = -np.inf
        for i in range(n):
            v = Z[K_V + i, ln]
            xa = v if a == i else xa
            xmax = v if v > xmax else xmax
        Z[K_XA, ln] = xa
        Z[K_Y, ln] = xa - Z[R_GAMMA, ln] * xmax
    for c in range(n):  # the points v +- L[:, c] (L[i, c] = 0 above the diagonal)
        for ln in range(L):
            a = Z[R_A, ln]
            mp = -np.inf
            mm = -np.inf
            la = 0.0
            for i in range(n):
                v = Z[K_V + i, ln]
                lv = Z[K_L + _tri(i, c), ln] if i >= c else 0.0
                la = lv if a == i else la
                xp = v + lv
                xm = v - lv if i >= c else v
                mp = xp if xp > mp else mp
                mm = xm if xm > mm else mm
            xa = Z[K_XA, ln]
            g = Z[R_GAMMA, ln]
            Z[K_Y + 1 + c, ln] = (xa + la) - g * mp
            Z[K_Y + 1 + c + n, ln] = (xa - la) - g * mm
    for ln in range(L):
        w0 = Z[K_W0, ln]
        wj = Z[K_WJ, ln]
        y0 = Z[K_Y, ln]
        yhat = w0 * y0
        for j in range(1, 2 * n + 1):
            yhat += wj * Z[K_Y + j, ln]
        d = y0 - yhat
        pyy = Z[K_VAR_OBS, ln] + w0 * (d * d)
        for j in range(1, 2 * n + 1):
            d = Z[K_Y + j, ln] - yhat
            pyy += wj * (d * d)
            Z[K_Y + j, ln] = d
        Z[K_PYY, ln] = pyy
        Z[K_INNOV, ln] = Z[R_R, ln] - yhat
    for i in range(n):  # K = P_vy / P_yy, v <- v + K (r - yhat)
        for ln in range(L):
            wj = Z[K_WJ, ln]
            sk = 0.0
            for c in range(n):
                li = Z[K_L + _tri(i, c), ln] if c <= i else 0.0
                sk += wj * li * Z[K_Y + 1 + c, ln] - wj * li * Z[K_Y + 1 + c + n, ln]
            kk = sk / Z[K_PYY, ln]
            Z[K_K + i, ln] = kk
            v = Z[K_V + i, ln]
            vn = v + kk * Z[K_INNOV, ln]
            Z[K_V + i, ln] = vn if Z[K_OK, ln] != 0.0 else v


@numba.njit(cache=True, inline="always", error_model="numpy")
def _grow_block(Z, L, A, learned):
    """P <- P - K K^T P_yy where the lane's factor existed (if ``learned``), then the
    decision's prediction step P <- (1 + eta) P; one lane loop per entry."""
    for i in range(A):
        ki = K_K + i
        for c in range(i + 1):
            kc = K_K + c
            pr = K_P + _tri(i, c)
            if learned:
                for ln in range(L):
                    p = Z[pr, ln]
                    pn = p - Z[ki, ln] * Z[kc, ln] * Z[K_PYY, ln]
                    p = pn if Z[K_OK, ln] != 0.0 else p
                    Z[pr, ln] = p * Z[K_GROW, ln]
            else:
                for ln in range(L):
                    Z[pr, ln] = Z[pr, ln] * Z[K_GROW, ln]


@numba.njit(cache=True, inline="always", error_model="numpy")
def _decide6(Z, L, f0, f1, bonus_values):
    """The decision's outputs ACT and V (2 features f0, f1), the covariance update and the
    prediction step (:func:`_grow_block`) and the softmax's weights and total, for 6 actions
    in one lane loop (the loops inside have constant bounds), in the general path's order."""
    n = TCDS_A
    for ln in range(L):
        Z[R_V, ln] = (0.0 + f0 * Z[R_WV, ln]) + f1 * Z[R_WV + 1, ln]
        for j in range(n):
            wr = R_WA + j * MAX_F
            Z[R_ACT + j, ln] = (0.0 + f0 * Z[wr, ln]) + f1 * Z[wr + 1, ln]
        ok = Z[K_OK, ln] != 0.0  # 0 before the first step: P is only inflated
        grow = Z[K_GROW, ln]
        pyy = Z[K_PYY, ln]
        for i in range(n):
            ki = Z[K_K + i, ln]
            for c in range(i + 1):
                pr = K_P + _tri(i, c)
                p = Z[pr, ln]
                pn = p - ki * Z[K_K + c, ln] * pyy
                p = pn if ok else p
                Z[pr, ln] = p * grow
        beta = Z[R_BETA_FIX, ln]
        bonus = Z[R_BONUS, ln]
        Z[R_BETA, ln] = beta
        total = 0.0
        for j in range(n):
            p_jj = Z[K_P + _tri(j, j), ln]
            vb = Z[K_V + j, ln] + bonus * p_jj
            val = vb if bonus_values else p_jj
            x = vexp(min(beta * val, LOGIT_CAP))  # Eq. 3: no shift
            Z[R_WGT + j, ln] = x
            total += x
        Z[R_TOTAL, ln] = total


@numba.njit(cache=True, parallel=True, error_model="numpy")
def simulate_lockstep_ktd(params, run_ids, seed, opts, tv, a_star, mu_star, s_idx, s_val,
                          n_actions, sigma2q_init, out_e, out_r, trace, lanes):
    """scalar.simulate_batch for kalman-ql and kalman-uncertainty, ``lanes`` runs at a time
    (1 to ``lockstep.rows.ROW``); the signature of :func:`lockstep.softmax.simulate_lockstep`
    (``sigma2q_init`` unused: neither model reads sigma^2_Q)."""
    R = params.shape[0]
    T = a_star.shape[0]
    L = lanes
    A = n_actions
    F = s_idx.shape[0]
    if L < 1 or L > ROW or A > MAX_A or F > MAX_F:
        raise ValueError("lockstep: lanes must lie in 1..16, n_actions <= 8, features <= 4")
    pmin = tv[T_PMIN]
    pmax = tv[T_PMAX]
    step = tv[T_STEP]
    n_grid = int(math.floor((pmax - pmin) / step + 0.5)) + 1
    sigma_max = SIGMA_MAX_FRACTION * (pmax - pmin)
    eta1 = tv[T_ETA1]
    eta2 = tv[T_ETA2]
    width = tv[T_WIDTH]
    e_min = tv[T_EMIN]
    e_max = tv[T_EMAX]
    lam = tv[T_LAM]
    e0 = tv[T_E0]
    bonus_values = opts[O_VALUES] == V_KALMAN_BONUS  # else kalman-uncertainty: diag(P) alone
    cacla = opts[O_CACLA] != 0
    tcds = A == TCDS_A and F == 2  # _decide6
    f0 = s_val[0]
    f1 = s_val[1] if F > 1 else 0.0
    record = trace.shape[2] == T + 1
    n_blocks = (R + L - 1) // L
    for b in numba.prange(n_blocks):
        i0 = b * L
        Z = np.zeros((N_KROWS, ROW))
        key = np.empty(ROW, dtype=np.uint64)
        u = np.empty(ROW)
        h_tab = np.empty(n_grid)
        buf = np.empty(n_grid)
        G = np.zeros(G_ROWS * GW)
        mu_tab = np.nan
        # Per-run parameters (a short last block repeats its last run); v = 0, P = I.
        for ln in range(L):
            i = min(i0 + ln, R - 1)
            Z[R_GAMMA, ln] = params[i, P_GAMMA]
            Z[R_ALPHA_C, ln] = params[i, P_ALPHA_C]
            Z[R_ALPHA_A, ln] = params[i, P_ALPHA_A]
            Z[R_BETA_FIX, ln] = params[i, P_BETA]
            Z[R_GAIN, ln] = params[i, P_GAIN]
            Z[R_BONUS, ln] = params[i, P_BONUS]
            kappa = params[i, P_KAPPA]
            Z[K_ETA, ln] = params[i, P_ETA]
            Z[K_GROW, ln] = 1.0 + params[i, P_ETA]
            Z[K_VAR_OBS, ln] = params[i, P_VAR_OBS]
            Z[K_SCALE, ln] = A + kappa
            Z[K_W0, ln] = kappa / (A + kappa)
            Z[K_WJ, ln] = 1.0 / (2.0 * A + kappa)
            key[ln] = stream_key(seed, run_ids[i], np.uint64(0))
            Z[R_E, ln] = e0
            for j in range(A):
                Z[K_P + _tri(j, j), ln] = 1.0
        for t in range(-1, T):
            if t >= 0:
                # -- 1. the task answers (a, theta): H from a table shared by the block --
                a_opt = float(a_star[t])
                mu_opt = mu_star[t]
                if mu_opt != mu_tab:
                    for j in range(n_grid):
                        h_tab[j] = reengagement(pmin + j * step, mu_opt, width)
                    mu_tab = mu_opt
                for ln in range(L):
                    e = Z[R_E, ln]
                    h = h_tab[np.int64(Z[R_J, ln])]
                    up = e + eta1 * h * (e_max - e)  # engagement_step, each case computed
                    down = e - eta2 * h * (e_min - e)
                    miss = e + eta2 * (e_min - e)
                    hit = up if h >= 0.0 else down
                    e_new = hit if Z[R_A, ln] == a_opt else miss
                    r = reward(e_new, e, lam, e_min, e_max)
                    Z[R_R, ln] = r
                    Z[R_E, ln] = e_new
                    Z[R_SUME, ln] += e_new
                    Z[R_SUMR, ln] += r
                # -- 3. KTD-Q --
                if A == TCDS_A:
                    _ktd_lanes6(Z, L)
                else:
                    _ktd_block(Z, L, A)
                # -- 5, 6. critic and actor (s' = s: the decision's V and ACT serve) --
                for ln in range(L):
                    Z[R_ACTA, ln] = 0.0
                for j in range(A):
                    fj = float(j)
                    for ln in range(L):
                        on = Z[R_A, ln] == fj
                        Z[R_ACTA, ln] = Z[R_ACT + j, ln] if on else Z[R_ACTA, ln]
                for ln in range(L):
                    r = Z[R_R, ln]
                    v = Z[R_V, ln]
                    delta = r + Z[R_GAMMA, ln] * v - v
                    Z[R_DELTA, ln] = delta
                    err = Z[R_THETA, ln] - Z[R_ACTA, ln]
                    alpha_a = Z[R_ALPHA_A, ln]
                    s_pos = alpha_a * err
                    s_cacla = s_pos if delta > 0.0 else 0.0
                    s_all = alpha_a * delta * err
                    Z[R_STEPA, ln] = s_cacla if cacla else s_all
                for k in range(F):
                    f = s_val[k]
                    for ln in range(L):
                        Z[R_WV + k, ln] += Z[R_ALPHA_C, ln] * Z[R_DELTA, ln] * f
                    for j in range(A):
                        fj = float(j)
                        wr = R_WA + j * MAX_F + k
                        for ln in range(L):
                            wa = Z[wr, ln]
                            wa_new = wa + Z[R_STEPA, ln] * f
                            Z[wr, ln] = wa_new if Z[R_A, ln] == fj else wa
            # -- 7. decide: outputs, the KTD prediction step, softmax --
            if tcds:
                _decide6(Z, L, f0, f1, bonus_values)
            else:
                for j in range(A):
                    ar = R_ACT + j
                    for ln in range(L):
                        Z[ar, ln] = 0.0
                    for k in range(F):
                        f = s_val[k]
                        wr = R_WA + j * MAX_F + k
                        for ln in range(L):
                            Z[ar, ln] += f * Z[wr, ln]
                for ln in range(L):
                    Z[R_V, ln] = 0.0
                for k in range(F):
                    f = s_val[k]
                    for ln in range(L):
                        Z[R_V, ln] += f * Z[R_WV + k, ln]
                _grow_block(Z, L, A, t >= 0)
                for ln in range(L):
                    Z[R_BETA, ln] = Z[R_BETA_FIX, ln]
                    Z[R_TOTAL, ln] = 0.0
                for j in range(A):
                    vr = K_V + j
                    pr = K_P + _tri(j, j)
                    wr = R_WGT + j
                    for ln in range(L):
                        p_jj = Z[pr, ln]
                        vb = Z[vr, ln] + Z[R_BONUS, ln] * p_jj
                        val = vb if bonus_values else p_jj
                        x = vexp(min(Z[R_BETA, ln] * val, LOGIT_CAP))  # Eq. 3: no shift
                        Z[wr, ln] = x
                        Z[R_TOTAL, ln] += x
            n_bad = 0
            for ln in range(L):
                tot = Z[R_TOTAL, ln]
                n_bad += 0 if (tot > 0.0 and tot < np.inf) else 1
            if n_bad > 0:  # every term under- or overflowed in some lane: shift by the max
                for ln in range(L):
                    tot = Z[R_TOTAL, ln]
                    if tot > 0.0 and tot < np.inf:
                        continue
                    vmax = -np.inf
                    beta = Z[R_BETA, ln]
                    for j in range(A):
                        p_jj = Z[K_P + _tri(j, j), ln]
                        val = Z[K_V + j, ln] + Z[R_BONUS, ln] * p_jj if bonus_values else p_jj
                        Z[R_WGT + j, ln] = beta * val
                        vmax = max(vmax, beta * val)
                    tot = 0.0
                    for j in range(A):
                        x = vexp(Z[R_WGT + j, ln] - vmax)
                        Z[R_WGT + j, ln] = x
                        tot += x
                    Z[R_TOTAL, ln] = tot
            # The action: the first cumulative weight reaching u * total.
            for ln in range(L):
                k1 = key[ln] + GOLDEN
                key[ln] = k1
                Z[R_U, ln] = to_unit(mix64(k1)) * Z[R_TOTAL, ln]
                Z[R_C, ln] = 0.0
                Z[R_A, ln] = -1.0
            for j in range(A):
                fj = float(j)
                for ln in range(L):
                    c = Z[R_C, ln] + Z[R_WGT + j, ln]
                    Z[R_C, ln] = c
                    hit = (Z[R_A, ln] < 0.0) & (c >= Z[R_U, ln])
                    Z[R_A, ln] = fj if hit else Z[R_A, ln]
            n_bad = 0
            for ln in range(L):
                n_bad += 1 if Z[R_A, ln] < 0.0 else 0
            if n_bad > 0:  # rounding left the sum short of the target: last positive weight
                for ln in range(L):
                    if Z[R_A, ln] < 0.0:
                        for j in range(A - 1, -1, -1):
                            if Z[R_WGT + j, ln] > 0.0:
                                Z[R_A, ln] = j
                                break
            # Its width from the chosen action's variance, G(-g P_aa), floored at 0.1.
            for ln in range(L):
                Z[K_PAA, ln] = 0.0
                Z[R_CENTER, ln] = 0.0
            for j in range(A):
                fj = float(j)
                pr = K_P + _tri(j, j)
                for ln in range(L):
                    on = Z[R_A, ln] == fj
                    Z[K_PAA, ln] = Z[pr, ln] if on else Z[K_PAA, ln]
                    Z[R_CENTER, ln] = Z[R_ACT + j, ln] if on else Z[R_CENTER, ln]
            for ln in range(L):
                sg = vsigmoid_width(sigma_max, -Z[R_GAIN, ln] * Z[K_PAA, ln])
                Z[R_SIGMA, ln] = max(sg, SIGMA_FLOOR)
            # The parameter (Eq. 4), drawn on the grid.
            for ln in range(L):
                k1 = key[ln] + GOLDEN
                key[ln] = k1
                u[ln] = to_unit(mix64(k1))
            _draw_grid_block(Z, u, buf, G, L, pmin, step, n_grid)
            for ln in range(L):
                Z[R_THETA, ln] = pmin + Z[R_J, ln] * step
            if record:
                record_lanes(trace, Z, i0, min(L, R - i0), t)
        for ln in range(min(L, R - i0)):
            out_e[i0 + ln] = (Z[R_SUME, ln] + e0) / (T + 1)
            out_r[i0 + ln] = Z[R_SUMR, ln] / (T + 1)
