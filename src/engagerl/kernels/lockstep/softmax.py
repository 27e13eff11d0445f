"""The softmax models' lockstep block loop (fixed, sigma2q, hybrid, meta, meta-2), in
float64 and float32 (:func:`simulate_lockstep`), and :func:`supports`, which decides what
the lockstep path covers (the Kalman models too, by :mod:`engagerl.kernels.lockstep.ktd`).

How a block computes its runs together, why its numbers live in one array of rows, and what
float32 changes: :mod:`engagerl.kernels.lockstep`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from engagerl.kernels.layout import (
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
)
from engagerl.kernels.lockstep.precision import (
    _fexp,
    _reward,
    _shifts,
    _sigmoid_width,
    _sums,
    _unit,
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
    R_ALPHA_Q,
    R_BETA,
    R_BETA_FIX,
    R_BONUS,
    R_C,
    R_CENTER,
    R_DELTA,
    R_DQ,
    R_E,
    R_GAIN,
    R_GAMMA,
    R_H,
    R_J,
    R_M1,
    R_M2,
    R_MU,
    R_Q,
    R_QMAX,
    R_QSA,
    R_R,
    R_RHAT,
    R_RLONG,
    R_RSHORT,
    R_S2A,
    R_S2Q,
    R_SHIFT,
    R_SIGMA,
    R_SIGMA_FIX,
    R_STEPA,
    R_SUME,
    R_SUMR,
    R_TAU1,
    R_TAU2,
    R_THETA,
    R_TOTAL,
    R_U,
    R_V,
    R_WA,
    R_WGT,
    R_WQ,
    R_WV,
    ROW,
    record_lanes,
)
from engagerl.kernels.lockstep.spread import G_ROWS, GW, _draw_grid
from engagerl.kernels.rng import GOLDEN, mix64, stream_key
from engagerl.kernels.rules import (
    LOGIT_CAP,
    SIGMA_FLOOR,
    SIGMA_MAX_FRACTION,
    meta_learn,
    saturation_point,
    td_errors,
)
from engagerl.models import (
    B_FIXED,
    B_META1,
    B_META2,
    S_FIXED,
    S_KALMAN,
    S_META1,
    S_META2,
    S_SIGMA2Q,
    S_SIGMA2Q_META1,
    SEL_SOFTMAX,
    V_KALMAN_BONUS,
    V_KALMAN_UNCERTAINTY,
    V_Q,
    V_Q_SIGMA2,
)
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
)


def supports(opts: np.ndarray, n_actions: int, n_features: int) -> bool:
    """Whether the lockstep path computes this model and task (else the scalar path does):
    ``n_actions`` up to :data:`MAX_A`, ``n_features`` (the state's non-zero features) up to
    :data:`MAX_F`."""
    if not (opts[O_SELECT] == SEL_SOFTMAX and not opts[O_HEADPOSE] and not opts[O_CONTINUOUS]
            and not opts[O_NEED_ARMS] and n_actions <= MAX_A and n_features <= MAX_F):
        return False
    if opts[O_KALMAN]:  # kalman-ql, kalman-uncertainty: engagerl.kernels.lockstep.ktd
        return bool(opts[O_VALUES] in (V_KALMAN_BONUS, V_KALMAN_UNCERTAINTY)
                    and opts[O_SIGMA] == S_KALMAN and opts[O_BETA] == B_FIXED
                    and not (opts[O_NEED_S2Q] or opts[O_NEED_M1] or opts[O_NEED_M2]))
    return bool(opts[O_VALUES] in (V_Q, V_Q_SIGMA2)
                and opts[O_SIGMA] in (S_FIXED, S_SIGMA2Q, S_SIGMA2Q_META1, S_META1, S_META2))


PRECISIONS = {"float64": np.float64, "float32": np.float32}
"""The lockstep path's precisions (``simulate(..., precision=...)``): the type of every
number a lane keeps and computes with; a run's means are summed in float64 in both."""


def simulate_lockstep(params, run_ids, seed, opts, tv, a_star, mu_star, s_idx, s_val,
                      n_actions, sigma2q_init, out_e, out_r, trace, lanes,
                      precision="float64"):
    """scalar.simulate_batch for the models :func:`supports` covers, ``lanes`` runs at a time
    (1 to :data:`ROW`), in ``precision`` (:data:`PRECISIONS`); the result does not depend on
    ``lanes``. out_e, out_r and trace are float64 arrays in either precision."""
    if precision not in PRECISIONS:
        raise ValueError(f"lockstep: precision must be one of {', '.join(PRECISIONS)}")
    _block_loop(params, run_ids, seed, opts, tv, a_star, mu_star, s_idx, s_val, n_actions,
                sigma2q_init, out_e, out_r, trace, lanes, PRECISIONS[precision])


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _block_loop(params, run_ids, seed, opts, tv, a_star, mu_star, s_idx, s_val, n_actions,
                sigma2q_init, out_e, out_r, trace, lanes, ft):
    """:func:`simulate_lockstep` with every lane quantity of type ``ft`` (np.float64 or
    np.float32, passed as an argument so that numba compiles one body per type). Every
    literal and constant in the lane arithmetic goes through ``ft`` (or a name made from it:
    zero, one, two, ...), since a float64 literal would make float32 arithmetic float64."""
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
    x_sat = saturation_point(sigma_max)
    # The lane arithmetic's numbers, in the block's precision.
    zero = ft(0.0)
    one = ft(1.0)
    two = ft(2.0)
    inf = ft(np.inf)
    cap = ft(LOGIT_CAP)
    floor = ft(SIGMA_FLOOR)
    shift = _shifts(ft)
    pmin_l = ft(pmin)
    step_l = ft(step)
    smax = ft(sigma_max)
    xsat = ft(x_sat)
    eta1 = ft(tv[T_ETA1])
    eta2 = ft(tv[T_ETA2])
    width = tv[T_WIDTH]
    e_min = ft(tv[T_EMIN])
    e_max = ft(tv[T_EMAX])
    lam = ft(tv[T_LAM])
    e0 = ft(tv[T_E0])
    values_rule = opts[O_VALUES]
    beta_rule = opts[O_BETA]
    sigma_rule = opts[O_SIGMA]
    cacla = opts[O_CACLA] != 0
    need_s2q = opts[O_NEED_S2Q] != 0
    need_m1 = opts[O_NEED_M1] != 0
    need_m2 = opts[O_NEED_M2] != 0
    sigma_trend = opts[O_SIGMA_TREND] != 0
    bonus_values = values_rule == V_Q_SIGMA2
    beta_m1 = beta_rule == B_META1
    beta_m2 = beta_rule == B_META2
    tcds = A == 6 and F == 2
    f0 = ft(s_val[0])
    f1 = ft(s_val[1]) if F > 1 else zero
    record = trace.shape[2] == T + 1
    n_blocks = (R + L - 1) // L
    for b in numba.prange(n_blocks):
        i0 = b * L
        Z = np.zeros((N_ROWS, ROW), dtype=ft)
        acc = _sums(Z)  # the sums of e and r (float64 rows: Z itself in float64)
        key = np.empty(ROW, dtype=np.uint64)
        u = np.empty(ROW, dtype=ft)
        h_tab = np.empty(n_grid, dtype=ft)
        buf = np.empty(n_grid, dtype=ft)
        G = np.zeros(G_ROWS * GW, dtype=ft)
        mu_tab = np.nan
        # Per-run parameters (a short last block repeats its last run).
        for ln in range(L):
            i = min(i0 + ln, R - 1)
            Z[R_GAMMA, ln] = params[i, P_GAMMA]
            Z[R_ALPHA_Q, ln] = params[i, P_ALPHA_Q]
            Z[R_ALPHA_C, ln] = params[i, P_ALPHA_C]
            Z[R_ALPHA_A, ln] = params[i, P_ALPHA_A]
            Z[R_BETA_FIX, ln] = params[i, P_BETA]
            Z[R_SIGMA_FIX, ln] = params[i, P_SIGMA]
            Z[R_GAIN, ln] = params[i, P_GAIN]
            Z[R_BONUS, ln] = params[i, P_BONUS]
            Z[R_MU, ln] = params[i, P_MU]
            Z[R_TAU1, ln] = params[i, P_TAU1]
            Z[R_TAU2, ln] = params[i, P_TAU2]
            key[ln] = stream_key(seed, run_ids[i], np.uint64(0))
            Z[R_E, ln] = e0
            for j in range(A):
                Z[R_S2Q + j, ln] = sigma2q_init
        for t in range(-1, T):
            if t >= 0:
                # -- phase 1: the task answers (a, theta): H from a table shared by the block
                a_opt = ft(a_star[t])
                mu_opt = mu_star[t]
                if mu_opt != mu_tab:
                    for j in range(n_grid):
                        h_tab[j] = reengagement(pmin + j * step, mu_opt, width)
                    mu_tab = mu_opt
                for ln in range(L):  # the table lookup on its own: the next loop vectorises
                    Z[R_H, ln] = h_tab[np.int64(Z[R_J, ln])]
                for ln in range(L):
                    e = Z[R_E, ln]
                    h = Z[R_H, ln]
                    up = e + eta1 * h * (e_max - e)  # engagement_step, each case computed
                    down = e - eta2 * h * (e_min - e)
                    miss = e + eta2 * (e_min - e)
                    hit = up if h >= zero else down
                    e_new = hit if Z[R_A, ln] == a_opt else miss
                    r = _reward(e_new, e, lam, e_min, e_max)
                    Z[R_R, ln] = r
                    Z[R_E, ln] = e_new
                    if not shift:  # float64: the sums in Z's rows, in this loop
                        acc[R_SUME, ln] += e_new
                        acc[R_SUMR, ln] += r
                if shift:  # float32: the float64 sums in a loop of their own (vectorised)
                    for ln in range(L):
                        acc[R_SUME, ln] += Z[R_E, ln]
                        acc[R_SUMR, ln] += Z[R_R, ln]
                # -- phase 2: meta-learn (Eq. 7), the scalar path's phase in each lane --
                if need_m1 or need_m2:
                    for ln in range(L):
                        (Z[R_RSHORT, ln], Z[R_RLONG, ln], Z[R_RHAT, ln], Z[R_M1, ln],
                         Z[R_M2, ln]) = meta_learn(
                            Z[R_R, ln], Z[R_RSHORT, ln], Z[R_RLONG, ln], Z[R_RHAT, ln],
                            Z[R_M1, ln], Z[R_M2, ln], Z[R_TAU1, ln], Z[R_TAU2, ln], Z[R_MU, ln],
                            need_m1, need_m2)
                # -- phase 3: learn (s' = s: the decision's outputs serve) --
                if tcds:  # one loop over the lanes, the actions written out
                    for ln in range(L):
                        a = Z[R_A, ln]
                        qmax = -inf
                        q_sa = zero
                        act_a = zero
                        qj = Z[R_Q + 0, ln]
                        qmax = max(qmax, qj)
                        q_sa = qj if a == ft(0) else q_sa
                        act_a = Z[R_ACT + 0, ln] if a == ft(0) else act_a
                        qj = Z[R_Q + 1, ln]
                        qmax = max(qmax, qj)
                        q_sa = qj if a == ft(1) else q_sa
                        act_a = Z[R_ACT + 1, ln] if a == ft(1) else act_a
                        qj = Z[R_Q + 2, ln]
                        qmax = max(qmax, qj)
                        q_sa = qj if a == ft(2) else q_sa
                        act_a = Z[R_ACT + 2, ln] if a == ft(2) else act_a
                        qj = Z[R_Q + 3, ln]
                        qmax = max(qmax, qj)
                        q_sa = qj if a == ft(3) else q_sa
                        act_a = Z[R_ACT + 3, ln] if a == ft(3) else act_a
                        qj = Z[R_Q + 4, ln]
                        qmax = max(qmax, qj)
                        q_sa = qj if a == ft(4) else q_sa
                        act_a = Z[R_ACT + 4, ln] if a == ft(4) else act_a
                        qj = Z[R_Q + 5, ln]
                        qmax = max(qmax, qj)
                        q_sa = qj if a == ft(5) else q_sa
                        act_a = Z[R_ACT + 5, ln] if a == ft(5) else act_a
                        r = Z[R_R, ln]
                        v = Z[R_V, ln]
                        gamma = Z[R_GAMMA, ln]
                        dq, delta = td_errors(r, gamma, qmax, q_sa, v, v)
                        err = Z[R_THETA, ln] - act_a
                        alpha_a = Z[R_ALPHA_A, ln]
                        s_pos = alpha_a * err
                        s_cacla = s_pos if delta > zero else zero
                        s_all = alpha_a * delta * err
                        step_a = s_cacla if cacla else s_all
                        aq = Z[R_ALPHA_Q, ln]
                        dwq = aq * dq
                        dqs = aq * dq * dq
                        dwv = Z[R_ALPHA_C, ln] * delta
                        Z[R_DQ, ln] = dq
                        Z[R_DELTA, ln] = delta
                        on = a == ft(0)
                        old = Z[R_S2Q + 0, ln]
                        new = (one - aq) * old + dqs
                        Z[R_S2Q + 0, ln] = new if (on and need_s2q) else old
                        w = Z[R_WQ + 0, ln]
                        wn = w + dwq * f0
                        Z[R_WQ + 0, ln] = wn if on else w
                        w = Z[R_WQ + 1, ln]
                        wn = w + dwq * f1
                        Z[R_WQ + 1, ln] = wn if on else w
                        w = Z[R_WA + 0, ln]
                        wn = w + step_a * f0
                        Z[R_WA + 0, ln] = wn if on else w
                        w = Z[R_WA + 1, ln]
                        wn = w + step_a * f1
                        Z[R_WA + 1, ln] = wn if on else w
                        on = a == ft(1)
                        old = Z[R_S2Q + 1, ln]
                        new = (one - aq) * old + dqs
                        Z[R_S2Q + 1, ln] = new if (on and need_s2q) else old
                        w = Z[R_WQ + 4, ln]
                        wn = w + dwq * f0
                        Z[R_WQ + 4, ln] = wn if on else w
                        w = Z[R_WQ + 5, ln]
                        wn = w + dwq * f1
                        Z[R_WQ + 5, ln] = wn if on else w
                        w = Z[R_WA + 4, ln]
                        wn = w + step_a * f0
                        Z[R_WA + 4, ln] = wn if on else w
                        w = Z[R_WA + 5, ln]
                        wn = w + step_a * f1
                        Z[R_WA + 5, ln] = wn if on else w
                        on = a == ft(2)
                        old = Z[R_S2Q + 2, ln]
                        new = (one - aq) * old + dqs
                        Z[R_S2Q + 2, ln] = new if (on and need_s2q) else old
                        w = Z[R_WQ + 8, ln]
                        wn = w + dwq * f0
                        Z[R_WQ + 8, ln] = wn if on else w
                        w = Z[R_WQ + 9, ln]
                        wn = w + dwq * f1
                        Z[R_WQ + 9, ln] = wn if on else w
                        w = Z[R_WA + 8, ln]
                        wn = w + step_a * f0
                        Z[R_WA + 8, ln] = wn if on else w
                        w = Z[R_WA + 9, ln]
                        wn = w + step_a * f1
                        Z[R_WA + 9, ln] = wn if on else w
                        on = a == ft(3)
                        old = Z[R_S2Q + 3, ln]
                        new = (one - aq) * old + dqs
                        Z[R_S2Q + 3, ln] = new if (on and need_s2q) else old
                        w = Z[R_WQ + 12, ln]
                        wn = w + dwq * f0
                        Z[R_WQ + 12, ln] = wn if on else w
                        w = Z[R_WQ + 13, ln]
                        wn = w + dwq * f1
                        Z[R_WQ + 13, ln] = wn if on else w
                        w = Z[R_WA + 12, ln]
                        wn = w + step_a * f0
                        Z[R_WA + 12, ln] = wn if on else w
                        w = Z[R_WA + 13, ln]
                        wn = w + step_a * f1
                        Z[R_WA + 13, ln] = wn if on else w
                        on = a == ft(4)
                        old = Z[R_S2Q + 4, ln]
                        new = (one - aq) * old + dqs
                        Z[R_S2Q + 4, ln] = new if (on and need_s2q) else old
                        w = Z[R_WQ + 16, ln]
                        wn = w + dwq * f0
                        Z[R_WQ + 16, ln] = wn if on else w
                        w = Z[R_WQ + 17, ln]
                        wn = w + dwq * f1
                        Z[R_WQ + 17, ln] = wn if on else w
                        w = Z[R_WA + 16, ln]
                        wn = w + step_a * f0
                        Z[R_WA + 16, ln] = wn if on else w
                        w = Z[R_WA + 17, ln]
                        wn = w + step_a * f1
                        Z[R_WA + 17, ln] = wn if on else w
                        on = a == ft(5)
                        old = Z[R_S2Q + 5, ln]
                        new = (one - aq) * old + dqs
                        Z[R_S2Q + 5, ln] = new if (on and need_s2q) else old
                        w = Z[R_WQ + 20, ln]
                        wn = w + dwq * f0
                        Z[R_WQ + 20, ln] = wn if on else w
                        w = Z[R_WQ + 21, ln]
                        wn = w + dwq * f1
                        Z[R_WQ + 21, ln] = wn if on else w
                        w = Z[R_WA + 20, ln]
                        wn = w + step_a * f0
                        Z[R_WA + 20, ln] = wn if on else w
                        w = Z[R_WA + 21, ln]
                        wn = w + step_a * f1
                        Z[R_WA + 21, ln] = wn if on else w
                        Z[R_WV, ln] += dwv * f0
                        Z[R_WV + 1, ln] += dwv * f1
                else:
                    for ln in range(L):
                        Z[R_QMAX, ln] = -inf
                    for j in range(A):
                        fj = ft(j)
                        for ln in range(L):
                            qj = Z[R_Q + j, ln]
                            on = Z[R_A, ln] == fj
                            Z[R_QMAX, ln] = max(Z[R_QMAX, ln], qj)
                            Z[R_QSA, ln] = qj if on else Z[R_QSA, ln]
                            Z[R_ACTA, ln] = Z[R_ACT + j, ln] if on else Z[R_ACTA, ln]
                    for ln in range(L):
                        r = Z[R_R, ln]
                        v = Z[R_V, ln]
                        gamma = Z[R_GAMMA, ln]
                        dq, delta = td_errors(r, gamma, Z[R_QMAX, ln], Z[R_QSA, ln], v, v)
                        Z[R_DQ, ln] = dq
                        Z[R_DELTA, ln] = delta
                        err = Z[R_THETA, ln] - Z[R_ACTA, ln]
                        alpha_a = Z[R_ALPHA_A, ln]
                        if cacla:
                            s_pos = alpha_a * err
                            Z[R_STEPA, ln] = s_pos if delta > zero else zero
                        else:
                            Z[R_STEPA, ln] = alpha_a * delta * err
                    if need_s2q:
                        for j in range(A):
                            fj = ft(j)
                            for ln in range(L):
                                aq = Z[R_ALPHA_Q, ln]
                                dq = Z[R_DQ, ln]
                                old = Z[R_S2Q + j, ln]
                                new = (one - aq) * old + aq * dq * dq
                                Z[R_S2Q + j, ln] = new if Z[R_A, ln] == fj else old
                    for k in range(F):
                        f = ft(s_val[k])
                        for ln in range(L):
                            Z[R_WV + k, ln] += Z[R_ALPHA_C, ln] * Z[R_DELTA, ln] * f
                        for j in range(A):
                            fj = ft(j)
                            for ln in range(L):
                                on = Z[R_A, ln] == fj
                                wq = Z[R_WQ + j * MAX_F + k, ln]
                                wa = Z[R_WA + j * MAX_F + k, ln]
                                wq_new = wq + Z[R_ALPHA_Q, ln] * Z[R_DQ, ln] * f
                                wa_new = wa + Z[R_STEPA, ln] * f
                                Z[R_WQ + j * MAX_F + k, ln] = wq_new if on else wq
                                Z[R_WA + j * MAX_F + k, ln] = wa_new if on else wa
            # -- phase 4: decide --
            if tcds and shift:  # float32: each lane's largest capped logit, for the softmax
                for ln in range(L):
                    b_m1 = max(zero, Z[R_M1, ln] + two)
                    b_m2 = max(zero, Z[R_M2, ln] + two)
                    b_2 = b_m2 if beta_m2 else Z[R_BETA_FIX, ln]
                    beta = b_m1 if beta_m1 else b_2
                    bonus = Z[R_BONUS, ln]
                    top = -inf
                    for j in range(6):
                        qj = (zero + f0 * Z[R_WQ + 4 * j, ln]) + f1 * Z[R_WQ + 4 * j + 1, ln]
                        vj = qj + bonus * Z[R_S2Q + j, ln]
                        top = max(top, min(beta * (vj if bonus_values else qj), cap))
                    Z[R_SHIFT, ln] = top
            if tcds:  # 6 actions, 2 features: one loop over the lanes, the actions written out
                for ln in range(L):
                    b_m1 = max(zero, Z[R_M1, ln] + two)
                    b_m2 = max(zero, Z[R_M2, ln] + two)
                    b_2 = b_m2 if beta_m2 else Z[R_BETA_FIX, ln]
                    beta = b_m1 if beta_m1 else b_2
                    Z[R_BETA, ln] = beta
                    Z[R_V, ln] = (zero + f0 * Z[R_WV, ln]) + f1 * Z[R_WV + 1, ln]
                    bonus = Z[R_BONUS, ln]
                    total = zero
                    m = Z[R_SHIFT, ln] if shift else zero
                    q0 = (zero + f0 * Z[R_WQ, ln]) + f1 * Z[R_WQ + 1, ln]
                    Z[R_Q + 0, ln] = q0
                    Z[R_ACT + 0, ln] = (zero + f0 * Z[R_WA, ln]) + f1 * Z[R_WA + 1, ln]
                    vb0 = q0 + bonus * Z[R_S2Q + 0, ln]
                    l0 = min(beta * (vb0 if bonus_values else q0), cap)
                    x0 = _fexp(l0 - m if shift else l0)
                    Z[R_WGT + 0, ln] = x0
                    total += x0
                    q1 = (zero + f0 * Z[R_WQ + 4, ln]) + f1 * Z[R_WQ + 4 + 1, ln]
                    Z[R_Q + 1, ln] = q1
                    Z[R_ACT + 1, ln] = (zero + f0 * Z[R_WA + 4, ln]) + f1 * Z[R_WA + 4 + 1, ln]
                    vb1 = q1 + bonus * Z[R_S2Q + 1, ln]
                    l1 = min(beta * (vb1 if bonus_values else q1), cap)
                    x1 = _fexp(l1 - m if shift else l1)
                    Z[R_WGT + 1, ln] = x1
                    total += x1
                    q2 = (zero + f0 * Z[R_WQ + 8, ln]) + f1 * Z[R_WQ + 8 + 1, ln]
                    Z[R_Q + 2, ln] = q2
                    Z[R_ACT + 2, ln] = (zero + f0 * Z[R_WA + 8, ln]) + f1 * Z[R_WA + 8 + 1, ln]
                    vb2 = q2 + bonus * Z[R_S2Q + 2, ln]
                    l2 = min(beta * (vb2 if bonus_values else q2), cap)
                    x2 = _fexp(l2 - m if shift else l2)
                    Z[R_WGT + 2, ln] = x2
                    total += x2
                    q3 = (zero + f0 * Z[R_WQ + 12, ln]) + f1 * Z[R_WQ + 12 + 1, ln]
                    Z[R_Q + 3, ln] = q3
                    Z[R_ACT + 3, ln] = (zero + f0 * Z[R_WA + 12, ln]) + f1 * Z[R_WA + 12 + 1, ln]
                    vb3 = q3 + bonus * Z[R_S2Q + 3, ln]
                    l3 = min(beta * (vb3 if bonus_values else q3), cap)
                    x3 = _fexp(l3 - m if shift else l3)
                    Z[R_WGT + 3, ln] = x3
                    total += x3
                    q4 = (zero + f0 * Z[R_WQ + 16, ln]) + f1 * Z[R_WQ + 16 + 1, ln]
                    Z[R_Q + 4, ln] = q4
                    Z[R_ACT + 4, ln] = (zero + f0 * Z[R_WA + 16, ln]) + f1 * Z[R_WA + 16 + 1, ln]
                    vb4 = q4 + bonus * Z[R_S2Q + 4, ln]
                    l4 = min(beta * (vb4 if bonus_values else q4), cap)
                    x4 = _fexp(l4 - m if shift else l4)
                    Z[R_WGT + 4, ln] = x4
                    total += x4
                    q5 = (zero + f0 * Z[R_WQ + 20, ln]) + f1 * Z[R_WQ + 20 + 1, ln]
                    Z[R_Q + 5, ln] = q5
                    Z[R_ACT + 5, ln] = (zero + f0 * Z[R_WA + 20, ln]) + f1 * Z[R_WA + 20 + 1, ln]
                    vb5 = q5 + bonus * Z[R_S2Q + 5, ln]
                    l5 = min(beta * (vb5 if bonus_values else q5), cap)
                    x5 = _fexp(l5 - m if shift else l5)
                    Z[R_WGT + 5, ln] = x5
                    total += x5
                    Z[R_TOTAL, ln] = total
            else:
                for j in range(A):
                    for ln in range(L):
                        Z[R_Q + j, ln] = 0.0
                        Z[R_ACT + j, ln] = 0.0
                    for k in range(F):
                        f = ft(s_val[k])
                        for ln in range(L):
                            Z[R_Q + j, ln] += f * Z[R_WQ + j * MAX_F + k, ln]
                            Z[R_ACT + j, ln] += f * Z[R_WA + j * MAX_F + k, ln]
                for ln in range(L):
                    Z[R_V, ln] = 0.0
                for k in range(F):
                    f = ft(s_val[k])
                    for ln in range(L):
                        Z[R_V, ln] += f * Z[R_WV + k, ln]
                if beta_rule == B_META1:
                    for ln in range(L):
                        Z[R_BETA, ln] = max(zero, Z[R_M1, ln] + two)
                elif beta_rule == B_META2:
                    for ln in range(L):
                        Z[R_BETA, ln] = max(zero, Z[R_M2, ln] + two)
                else:
                    for ln in range(L):
                        Z[R_BETA, ln] = Z[R_BETA_FIX, ln]
                for ln in range(L):
                    Z[R_TOTAL, ln] = 0.0
                if shift:  # float32: the largest capped logit of each lane
                    for ln in range(L):
                        Z[R_SHIFT, ln] = -inf
                    for j in range(A):
                        for ln in range(L):
                            v = Z[R_Q + j, ln] + Z[R_BONUS, ln] * Z[R_S2Q + j, ln]
                            vj = v if bonus_values else Z[R_Q + j, ln]
                            lj = min(Z[R_BETA, ln] * vj, cap)
                            Z[R_SHIFT, ln] = max(Z[R_SHIFT, ln], lj)
                for j in range(A):
                    if bonus_values:
                        for ln in range(L):
                            v = Z[R_Q + j, ln] + Z[R_BONUS, ln] * Z[R_S2Q + j, ln]
                            lj = min(Z[R_BETA, ln] * v, cap)  # Eq. 3: no shift (float64)
                            x = _fexp(lj - Z[R_SHIFT, ln] if shift else lj)
                            Z[R_WGT + j, ln] = x
                            Z[R_TOTAL, ln] += x
                    else:
                        for ln in range(L):
                            lj = min(Z[R_BETA, ln] * Z[R_Q + j, ln], cap)
                            x = _fexp(lj - Z[R_SHIFT, ln] if shift else lj)
                            Z[R_WGT + j, ln] = x
                            Z[R_TOTAL, ln] += x
            n_bad = 0
            for ln in range(L):
                tot = Z[R_TOTAL, ln]
                n_bad += 0 if (tot > zero and tot < inf) else 1
            if n_bad > 0:  # every term under- or overflowed in some lane: shift by the max
                for ln in range(L):
                    tot = Z[R_TOTAL, ln]
                    if tot > zero and tot < inf:
                        continue
                    vmax = -inf
                    beta = Z[R_BETA, ln]
                    for j in range(A):
                        v = Z[R_Q + j, ln]
                        if bonus_values:
                            v = v + Z[R_BONUS, ln] * Z[R_S2Q + j, ln]
                        Z[R_WGT + j, ln] = beta * v
                        vmax = max(vmax, beta * v)
                    tot = zero
                    for j in range(A):
                        x = _fexp(Z[R_WGT + j, ln] - vmax)
                        Z[R_WGT + j, ln] = x
                        tot += x
                    Z[R_TOTAL, ln] = tot
            # The action: the first cumulative weight reaching u * total.
            for ln in range(L):
                k1 = key[ln] + GOLDEN
                key[ln] = k1
                Z[R_U, ln] = _unit(ft, mix64(k1)) * Z[R_TOTAL, ln]
                Z[R_C, ln] = 0.0
                Z[R_A, ln] = -1.0
            if tcds:  # one lane loop, the actions written out
                for ln in range(L):
                    target = Z[R_U, ln]
                    a = Z[R_A, ln]
                    c = Z[R_C, ln]
                    c = c + Z[R_WGT + 0, ln]
                    a = ft(0) if ((a < zero) & (c >= target)) else a
                    c = c + Z[R_WGT + 1, ln]
                    a = ft(1) if ((a < zero) & (c >= target)) else a
                    c = c + Z[R_WGT + 2, ln]
                    a = ft(2) if ((a < zero) & (c >= target)) else a
                    c = c + Z[R_WGT + 3, ln]
                    a = ft(3) if ((a < zero) & (c >= target)) else a
                    c = c + Z[R_WGT + 4, ln]
                    a = ft(4) if ((a < zero) & (c >= target)) else a
                    c = c + Z[R_WGT + 5, ln]
                    a = ft(5) if ((a < zero) & (c >= target)) else a
                    Z[R_C, ln] = c
                    Z[R_A, ln] = a
            else:
                for j in range(A):
                    fj = ft(j)
                    for ln in range(L):
                        c = Z[R_C, ln] + Z[R_WGT + j, ln]
                        Z[R_C, ln] = c
                        hit = (Z[R_A, ln] < zero) & (c >= Z[R_U, ln])
                        Z[R_A, ln] = fj if hit else Z[R_A, ln]
            n_bad = 0
            for ln in range(L):
                n_bad += 1 if Z[R_A, ln] < zero else 0
            if n_bad > 0:  # rounding left the sum short of the target: last positive weight
                for ln in range(L):
                    if Z[R_A, ln] < zero:
                        for j in range(A - 1, -1, -1):
                            if Z[R_WGT + j, ln] > zero:
                                Z[R_A, ln] = j
                                break
            # Its exploration width, floored at 0.1.
            if tcds:  # one lane loop, the actions written out (each select on a register)
                for ln in range(L):
                    a = Z[R_A, ln]
                    s2a = Z[R_S2Q + 0, ln] if a == ft(0) else zero
                    cen = Z[R_ACT + 0, ln] if a == ft(0) else zero
                    s2a = Z[R_S2Q + 1, ln] if a == ft(1) else s2a
                    cen = Z[R_ACT + 1, ln] if a == ft(1) else cen
                    s2a = Z[R_S2Q + 2, ln] if a == ft(2) else s2a
                    cen = Z[R_ACT + 2, ln] if a == ft(2) else cen
                    s2a = Z[R_S2Q + 3, ln] if a == ft(3) else s2a
                    cen = Z[R_ACT + 3, ln] if a == ft(3) else cen
                    s2a = Z[R_S2Q + 4, ln] if a == ft(4) else s2a
                    cen = Z[R_ACT + 4, ln] if a == ft(4) else cen
                    s2a = Z[R_S2Q + 5, ln] if a == ft(5) else s2a
                    cen = Z[R_ACT + 5, ln] if a == ft(5) else cen
                    Z[R_S2A, ln] = s2a
                    Z[R_CENTER, ln] = cen
            else:
                for ln in range(L):
                    Z[R_S2A, ln] = 0.0
                    Z[R_CENTER, ln] = 0.0
                for j in range(A):
                    fj = ft(j)
                    for ln in range(L):
                        on = Z[R_A, ln] == fj
                        Z[R_S2A, ln] = Z[R_S2Q + j, ln] if on else Z[R_S2A, ln]
                        Z[R_CENTER, ln] = Z[R_ACT + j, ln] if on else Z[R_CENTER, ln]
            if sigma_rule == S_FIXED:
                for ln in range(L):
                    Z[R_SIGMA, ln] = max(Z[R_SIGMA_FIX, ln], floor)
            elif sigma_rule == S_SIGMA2Q:
                for ln in range(L):
                    sg = _sigmoid_width(smax, -Z[R_GAIN, ln] * Z[R_S2A, ln])
                    Z[R_SIGMA, ln] = max(sg, floor)
            elif sigma_rule == S_SIGMA2Q_META1:
                for ln in range(L):
                    g = Z[R_GAIN, ln]
                    sg = _sigmoid_width(smax, -g * Z[R_S2A, ln]) + _sigmoid_width(
                        smax, g * Z[R_M1, ln])
                    Z[R_SIGMA, ln] = max(sg, floor)
            else:
                m_row = R_M1 if sigma_rule == S_META1 else R_M2
                l_row = R_RLONG if sigma_rule == S_META1 else R_RHAT
                for ln in range(L):
                    if sigma_trend:
                        x = Z[R_GAIN, ln] * Z[R_MU, ln] * (Z[R_RSHORT, ln] - Z[l_row, ln])
                    else:
                        x = Z[R_GAIN, ln] * Z[m_row, ln]
                    sw = _sigmoid_width(smax, x)
                    sg = floor if x > xsat else sw
                    Z[R_SIGMA, ln] = max(sg, floor)
            # The parameter (Eq. 4), drawn on the grid.
            for ln in range(L):
                k1 = key[ln] + GOLDEN
                key[ln] = k1
                u[ln] = _unit(ft, mix64(k1))
            _draw_grid(Z, u, buf, G, L, pmin_l, step_l, n_grid)
            for ln in range(L):
                Z[R_THETA, ln] = pmin_l + Z[R_J, ln] * step_l
            if record:
                record_lanes(trace, Z, i0, min(L, R - i0), t)
        for ln in range(min(L, R - i0)):
            out_e[i0 + ln] = (acc[R_SUME, ln] + e0) / (T + 1)
            out_r[i0 + ln] = acc[R_SUMR, ln] / (T + 1)
