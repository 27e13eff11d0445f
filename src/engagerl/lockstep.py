"""A block of runs in lockstep: the batched path vectorised across runs.

The scalar loop (:func:`engagerl.kernel.run_agent`) computes one run at a time, and its
exponentials are calls into libm. Here each thread advances ``LANES`` runs together, every
learned quantity held as a row over the runs (structure of arrays), so each phase of the
step is a short loop over the lanes that the compiler turns into vector instructions:
the softmax, the exploration widths and the grid draw of all lanes at once. The exponential
is :func:`vexp`, written in plain arithmetic so that it vectorises; it is within 2 units in
the last place of libm's, which is the only difference from the scalar path (the action and
parameter draws are the same unless a uniform lands within about 1e-16 of a boundary).

Each lane draws from its run's own stream and computes exactly the same operations whatever
its neighbours, so a run's result does not depend on the block it falls in, the batch, the
chunk or the number of threads (the last block is padded with copies of its last run).

Covered: the softmax models without KTD-Q (fixed, sigma2q, hybrid, meta, meta-2) on the
grid, with the task's engagement reward; everything else runs on the scalar path.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

from engagerl.kernel import (
    _LN_GRID_TINY,
    B_META1,
    B_META2,
    GRID_TINY,
    LOGIT_CAP,
    N_TRACE,
    O_BETA,
    O_CACLA,
    O_CONTINUOUS,
    O_HEADPOSE,
    O_KALMAN,
    O_NEED_ARMS,
    O_NEED_M1,
    O_NEED_M2,
    O_NEED_S2Q,
    O_SELECT,
    O_SIGMA,
    O_SIGMA_TREND,
    O_VALUES,
    P_ALPHA_A,
    P_ALPHA_C,
    P_ALPHA_Q,
    P_BETA,
    P_BONUS,
    P_GAIN,
    P_GAMMA,
    P_MU,
    P_SIGMA,
    P_TAU1,
    P_TAU2,
    SIGMA_FLOOR,
    SIGMA_MAX_FRACTION,
    SIGMOID_RATIO,
    TR_A,
    TR_BETA,
    TR_E,
    TR_EHAT,
    TR_R,
    TR_SIGMA,
    TR_THETA,
    saturation_point,
)
from engagerl.models import (
    S_FIXED,
    S_META1,
    S_META2,
    S_SIGMA2Q,
    S_SIGMA2Q_META1,
    SEL_SOFTMAX,
    V_Q,
    V_Q_SIGMA2,
)
from engagerl.rng import GOLDEN, mix64, stream_key, to_unit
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
    engagement_step,
    reengagement,
    reward,
)

LANES = 16
"""Runs per block (per thread at a time): four AVX2 (or two AVX-512) vectors of float64."""


def supports(opts: np.ndarray) -> bool:
    """Whether the lockstep path computes this model and task (else the scalar path does)."""
    return bool(opts[O_SELECT] == SEL_SOFTMAX and not opts[O_KALMAN] and not opts[O_HEADPOSE]
                and not opts[O_CONTINUOUS] and not opts[O_NEED_ARMS]
                and opts[O_VALUES] in (V_Q, V_Q_SIGMA2)
                and opts[O_SIGMA] in (S_FIXED, S_SIGMA2Q, S_SIGMA2Q_META1, S_META1, S_META2))


# ---------------------------------------------------------------------------------------
# The exponential, in arithmetic the compiler vectorises.
@intrinsic
def _int_bits_as_float(typingctx, x):
    """The 64 bits of an int64 read as a float64 (a bit cast, no conversion)."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())
    return types.float64(types.int64), codegen


_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # fdlibm's split of ln 2: n * hi is exact for |n| < 2^20
_LN2_LO = 1.90821492927058770002e-10
_SHIFTER = 6755399441055744.0  # 1.5 * 2^52: adding it rounds to an integer


@numba.njit(cache=True, inline="always", error_model="numpy")
def vexp(x: float) -> float:
    """exp(x), within 2 ulp of libm, from arithmetic only (so loops over it vectorise).

    x = k ln 2 + r with |r| <= ln 2 / 2 (Cody and Waite's two-part ln 2); exp(r) by its
    Taylor polynomial to degree 13 (truncation below 1e-17 relative); times 2^k built from
    the exponent bits in two halves, so that gradual underflow and overflow to inf come out
    as in libm. NaN gives NaN.
    """
    x = min(max(x, -750.0), 710.0)
    kf = (x * _LOG2E + _SHIFTER) - _SHIFTER
    r = (x - kf * _LN2_HI) - kf * _LN2_LO
    p = 1.0 / 6227020800.0
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    k = np.int64(kf)
    k1 = k >> 1
    k2 = k - k1
    # (mypy reads the intrinsic's typing signature, which takes the typing context first.)
    s1: float = _int_bits_as_float((k1 + 1023) << 52)  # type: ignore[call-arg]
    s2: float = _int_bits_as_float((k2 + 1023) << 52)
    return p * s1 * s2


@numba.njit(cache=True, inline="always", error_model="numpy")
def vsigmoid_width(sigma_max: float, x: float) -> float:
    """sigma_max / (1 + 19 exp(x)) (kernel.sigmoid_width), with :func:`vexp`."""
    return sigma_max / (1.0 + SIGMOID_RATIO * vexp(x))


# ---------------------------------------------------------------------------------------
# The grid draw of every lane (kernel.draw_grid, lane by lane the same operations).
@numba.njit(cache=True, inline="always", error_model="numpy")
def draw_grid_lanes(center, sigma, u, pmin, step, n_grid, j_out, buf, wk):
    """Grid index drawn for each lane into ``j_out`` (kernel.draw_grid's algorithm).

    The exponentials of every lane are taken together (vectorised); then each lane whose
    neighbours carry weight builds its weights from the neighbour ratios and finds the
    first cumulative weight reaching u (multiplications only). ``buf`` (n_grid) and ``wk``
    (at least 4 x LANES) are scratch space.
    """
    L = center.shape[0]
    j0 = wk[0]
    ratio = wk[1]
    lrat = wk[2]
    q2 = wk[3]
    n_slow = 0
    for ln in range(L):
        jj = math.floor((center[ln] - pmin) / step + 0.5)
        jj = min(max(jj, 0.0), n_grid - 1.0)
        d0 = pmin + jj * step - center[ln]
        inv2s2 = 1.0 / (2.0 * sigma[ln] * sigma[ln])
        peak = -d0 * d0 * inv2s2
        under = (peak < -700.0) & (vexp(peak) == 0.0)
        fast = (step * step - 2.0 * abs(d0) * step) * inv2s2 > _LN_GRID_TINY
        right = vexp(-(2.0 * d0 * step + step * step) * inv2s2)
        qq = vexp(-2.0 * step * step * inv2s2)
        alt = vexp((2.0 * d0 * step - step * step) * inv2s2)
        slow = not (under | fast)
        j0[ln] = jj
        j_out[ln] = n_grid - 1 if under else np.int64(jj)
        ratio[ln] = right if slow else 0.0  # 0: no weight passes, the lane is done
        lrat[ln] = (qq / right if right > 0.0 else alt) if slow else 0.0
        q2[ln] = qq
        n_slow += 1 if slow else 0
    if n_slow == 0:
        return
    for ln in range(L):
        if ratio[ln] == 0.0 and lrat[ln] == 0.0:
            continue
        j_out[ln] = _scan_grid(buf, int(j0[ln]), ratio[ln], lrat[ln], q2[ln], u[ln], n_grid)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _scan_grid(buf, j0, right, left, q2, u, n_grid):
    """kernel.draw_grid after its exponentials: weights outwards from j0 (ratios `right`,
    `left`, each step times q2) until below GRID_TINY, then the inverse CDF at u."""
    buf[j0] = 1.0
    total = 1.0
    hi = j0
    ratio = right
    w = 1.0
    for j in range(j0 + 1, n_grid):
        w *= ratio
        if w < GRID_TINY:
            break
        buf[j] = w
        total += w
        hi = j
        ratio *= q2
    lo = j0
    ratio = left
    w = 1.0
    for j in range(j0 - 1, -1, -1):
        w *= ratio
        if w < GRID_TINY:
            break
        buf[j] = w
        total += w
        lo = j
        ratio *= q2
    target = u * total
    c = 0.0
    for j in range(lo, hi + 1):
        c += buf[j]
        if c >= target:
            return j
    return hi


# ---------------------------------------------------------------------------------------
# The block loop.
@numba.njit(cache=True, parallel=True, error_model="numpy")
def simulate_lockstep(params, run_ids, seed, opts, tv, a_star, mu_star, s_idx, s_val,
                      n_actions, sigma2q_init, out_e, out_r, trace, lanes):
    """kernel.simulate_batch for the models :func:`supports` covers, ``lanes`` runs at a time.

    The lane count is an argument, not a constant, on purpose: a loop of a known short
    trip count is unrolled by the compiler before it can be vectorised.
    """
    R = params.shape[0]
    T = a_star.shape[0]
    L = lanes
    A = n_actions
    F = s_idx.shape[0]
    pmin = tv[T_PMIN]
    pmax = tv[T_PMAX]
    step = tv[T_STEP]
    n_grid = int(math.floor((pmax - pmin) / step + 0.5)) + 1
    sigma_max = SIGMA_MAX_FRACTION * (pmax - pmin)
    x_sat = saturation_point(sigma_max)
    eta1 = tv[T_ETA1]
    eta2 = tv[T_ETA2]
    width = tv[T_WIDTH]
    e_min = tv[T_EMIN]
    e_max = tv[T_EMAX]
    lam = tv[T_LAM]
    e0 = tv[T_E0]
    values_rule = opts[O_VALUES]
    beta_rule = opts[O_BETA]
    sigma_rule = opts[O_SIGMA]
    cacla = opts[O_CACLA] != 0
    need_s2q = opts[O_NEED_S2Q] != 0
    need_m1 = opts[O_NEED_M1] != 0
    need_m2 = opts[O_NEED_M2] != 0
    sigma_trend = opts[O_SIGMA_TREND] != 0
    record = trace.shape[2] == T + 1
    n_blocks = (R + L - 1) // L
    for b in numba.prange(n_blocks):
        i0 = b * L
        # Per-run parameters as rows over the lanes (a short last block repeats its last run).
        pl = np.empty((9, L))
        key = np.empty(L, dtype=np.uint64)
        for ln in range(L):
            i = min(i0 + ln, R - 1)
            pl[0, ln] = params[i, P_GAMMA]
            pl[1, ln] = params[i, P_ALPHA_Q]
            pl[2, ln] = params[i, P_ALPHA_C]
            pl[3, ln] = params[i, P_ALPHA_A]
            pl[4, ln] = params[i, P_BETA]
            pl[5, ln] = params[i, P_SIGMA]
            pl[6, ln] = params[i, P_GAIN]
            pl[7, ln] = params[i, P_BONUS]
            pl[8, ln] = params[i, P_MU]
            key[ln] = stream_key(seed, run_ids[i], np.uint64(0))
        tau1 = np.empty(L)
        tau2 = np.empty(L)
        for ln in range(L):
            i = min(i0 + ln, R - 1)
            tau1[ln] = params[i, P_TAU1]
            tau2[ln] = params[i, P_TAU2]
        gamma = pl[0]
        alpha_q = pl[1]
        alpha_c = pl[2]
        alpha_a = pl[3]
        beta_fixed = pl[4]
        sigma_fixed = pl[5]
        gain = pl[6]
        bonus = pl[7]
        mu = pl[8]
        # Learned state: weights on the state's non-zero features, outputs, scalars.
        wq = np.zeros((A, F, L))
        wa = np.zeros((A, F, L))
        wv = np.zeros((F, L))
        q = np.zeros((A, L))
        act = np.zeros((A, L))
        s2q = np.full((A, L), sigma2q_init)
        wgt = np.empty((A, L))
        st = np.zeros((16, L))
        r_short = st[0]
        r_long = st[1]
        r_hat = st[2]
        m1 = st[3]
        m2 = st[4]
        e = st[5]
        rr = st[6]
        v_now = st[7]
        total = st[8]
        beta = st[9]
        sigma = st[10]
        theta = st[11]
        sum_e = st[12]
        sum_r = st[13]
        center = st[14]
        u = st[15]
        tmp = np.zeros((8, L))
        a = np.zeros(L, dtype=np.int64)
        jt = np.zeros(L, dtype=np.int64)
        buf = np.zeros(n_grid)
        h_tab = np.empty(n_grid)
        mu_tab = np.nan
        for ln in range(L):
            e[ln] = e0
        for t in range(-1, T):
            if t >= 0:
                # -- phase 1: the task answers (a, theta): H from a table shared by the block
                a_opt = a_star[t]
                mu_opt = mu_star[t]
                if mu_opt != mu_tab:
                    for j in range(n_grid):
                        h_tab[j] = reengagement(pmin + j * step, mu_opt, width)
                    mu_tab = mu_opt
                for ln in range(L):
                    e_new = engagement_step(e[ln], a[ln] == a_opt, h_tab[jt[ln]], eta1, eta2,
                                            e_min, e_max)
                    rr[ln] = reward(e_new, e[ln], lam, e_min, e_max)
                    e[ln] = e_new
                    sum_e[ln] += e_new
                    sum_r[ln] += rr[ln]
                # -- phase 2: meta-learning (Eq. 7) --
                if need_m1 or need_m2:
                    for ln in range(L):
                        r_short[ln] += (rr[ln] - r_short[ln]) / tau1[ln]
                if need_m1:
                    for ln in range(L):
                        r_long[ln] += (r_short[ln] - r_long[ln]) / tau2[ln]
                        m1[ln] += mu[ln] * (r_short[ln] - r_long[ln])
                if need_m2:
                    for ln in range(L):
                        r_hat[ln] += (rr[ln] - r_hat[ln]) / tau2[ln]
                        m2[ln] += mu[ln] * (r_short[ln] - r_hat[ln])
                # -- phase 3: learn (s' = s: the decision's outputs serve) --
                qmax = tmp[0]
                q_sa = tmp[1]
                act_a = tmp[2]
                dq = tmp[3]
                delta = tmp[4]
                step_a = tmp[5]
                for ln in range(L):
                    qmax[ln] = -np.inf
                for j in range(A):
                    for ln in range(L):
                        qmax[ln] = max(qmax[ln], q[j, ln])
                        q_sa[ln] = q[j, ln] if a[ln] == j else q_sa[ln]
                        act_a[ln] = act[j, ln] if a[ln] == j else act_a[ln]
                for ln in range(L):
                    dq[ln] = rr[ln] + gamma[ln] * qmax[ln] - q_sa[ln]
                    delta[ln] = rr[ln] + gamma[ln] * v_now[ln] - v_now[ln]
                    err = theta[ln] - act_a[ln]
                    if cacla:
                        step_a[ln] = alpha_a[ln] * err if delta[ln] > 0.0 else 0.0
                    else:
                        step_a[ln] = alpha_a[ln] * delta[ln] * err
                if need_s2q:
                    for j in range(A):
                        for ln in range(L):
                            new = (1.0 - alpha_q[ln]) * s2q[j, ln] + alpha_q[ln] * dq[ln] * dq[ln]
                            s2q[j, ln] = new if a[ln] == j else s2q[j, ln]
                for k in range(F):
                    f = s_val[k]
                    for ln in range(L):
                        wv[k, ln] += alpha_c[ln] * delta[ln] * f
                    for j in range(A):
                        for ln in range(L):
                            on = a[ln] == j
                            wq[j, k, ln] = wq[j, k, ln] + alpha_q[ln] * dq[ln] * f if on else wq[
                                j, k, ln]
                            wa[j, k, ln] = wa[j, k, ln] + step_a[ln] * f if on else wa[j, k, ln]
            # -- phase 4: decide --
            # (Lanes innermost, so that these loops are the vectorised ones.)
            for j in range(A):
                for ln in range(L):
                    q[j, ln] = 0.0
                    act[j, ln] = 0.0
                for k in range(F):
                    f = s_val[k]
                    for ln in range(L):
                        q[j, ln] += f * wq[j, k, ln]
                        act[j, ln] += f * wa[j, k, ln]
            for ln in range(L):
                v_now[ln] = 0.0
            for k in range(F):
                f = s_val[k]
                for ln in range(L):
                    v_now[ln] += f * wv[k, ln]
            for ln in range(L):
                if beta_rule == B_META1:
                    beta[ln] = max(0.0, m1[ln] + 2.0)
                elif beta_rule == B_META2:
                    beta[ln] = max(0.0, m2[ln] + 2.0)
                else:
                    beta[ln] = beta_fixed[ln]
                total[ln] = 0.0
            for j in range(A):
                for ln in range(L):
                    v = q[j, ln] + bonus[ln] * s2q[j, ln] if values_rule == V_Q_SIGMA2 else q[j, ln]
                    x = vexp(min(beta[ln] * v, LOGIT_CAP))  # Eq. 3, as the original: no shift
                    wgt[j, ln] = x
                    total[ln] += x
            for ln in range(L):
                if not (total[ln] > 0.0 and total[ln] < np.inf):  # shift by the max (rare)
                    vmax = -np.inf
                    for j in range(A):
                        v = (q[j, ln] + bonus[ln] * s2q[j, ln] if values_rule == V_Q_SIGMA2
                             else q[j, ln])
                        wgt[j, ln] = beta[ln] * v
                        vmax = max(vmax, beta[ln] * v)
                    tot = 0.0
                    for j in range(A):
                        x = vexp(wgt[j, ln] - vmax)
                        wgt[j, ln] = x
                        tot += x
                    total[ln] = tot
            # The action: the first cumulative weight reaching u * total.
            c = tmp[6]
            for ln in range(L):
                key[ln] += GOLDEN
                u[ln] = to_unit(mix64(key[ln])) * total[ln]
                c[ln] = 0.0
                a[ln] = -1
            for j in range(A):
                for ln in range(L):
                    c[ln] += wgt[j, ln]
                    a[ln] = j if (a[ln] < 0 and c[ln] >= u[ln]) else a[ln]
            for ln in range(L):
                if a[ln] < 0:  # rounding left the sum short of the target: last positive weight
                    for j in range(A - 1, -1, -1):
                        if wgt[j, ln] > 0.0:
                            a[ln] = j
                            break
            # Its exploration width, floored at 0.1.
            s2a = tmp[7]
            for ln in range(L):
                s2a[ln] = 0.0
                center[ln] = 0.0
            for j in range(A):
                for ln in range(L):
                    s2a[ln] = s2q[j, ln] if a[ln] == j else s2a[ln]
                    center[ln] = act[j, ln] if a[ln] == j else center[ln]
            for ln in range(L):
                if sigma_rule == S_FIXED:
                    sg = sigma_fixed[ln]
                elif sigma_rule == S_SIGMA2Q:
                    sg = vsigmoid_width(sigma_max, -gain[ln] * s2a[ln])
                elif sigma_rule == S_SIGMA2Q_META1:
                    sg = vsigmoid_width(sigma_max, -gain[ln] * s2a[ln]) + vsigmoid_width(
                        sigma_max, gain[ln] * m1[ln])
                else:
                    if sigma_trend:
                        x = gain[ln] * mu[ln] * (r_short[ln] - (r_long[ln] if sigma_rule == S_META1
                                                             else r_hat[ln]))
                    else:
                        x = gain[ln] * (m1[ln] if sigma_rule == S_META1 else m2[ln])
                    sg = SIGMA_FLOOR if x > x_sat else vsigmoid_width(sigma_max, x)
                sigma[ln] = max(sg, SIGMA_FLOOR)
            # The parameter (Eq. 4), drawn on the grid.
            for ln in range(L):
                key[ln] += GOLDEN
                u[ln] = to_unit(mix64(key[ln]))
            draw_grid_lanes(center, sigma, u, pmin, step, n_grid, jt, buf, tmp)
            for ln in range(L):
                theta[ln] = pmin + jt[ln] * step
            if record:
                col = t + 1
                for ln in range(min(L, R - i0)):
                    trace[TR_E, i0 + ln, col] = e[ln]
                    trace[TR_EHAT, i0 + ln, col] = e[ln]
                    trace[TR_R, i0 + ln, col] = rr[ln] if t >= 0 else 0.0
                    trace[TR_A, i0 + ln, col] = a[ln] + 1
                    trace[TR_THETA, i0 + ln, col] = theta[ln]
                    trace[TR_BETA, i0 + ln, col] = beta[ln]
                    trace[TR_SIGMA, i0 + ln, col] = sigma[ln]
        for ln in range(min(L, R - i0)):
            out_e[i0 + ln] = (sum_e[ln] + e0) / (T + 1)
            out_r[i0 + ln] = sum_r[ln] / (T + 1)


__all__ = ["LANES", "N_TRACE", "simulate_lockstep", "supports", "vexp"]
