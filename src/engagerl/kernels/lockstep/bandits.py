"""The bandit baselines in lockstep: eps-greedy, D-UCB, SW-UCB and D-TS vectorised across runs.

The scalar loop (:func:`engagerl.kernels.scalar.run_agent`, with the selection rules of
:func:`engagerl.kernels.select.select_baseline`) computes one run at a time. Here, as in
:mod:`engagerl.kernels.lockstep`, a thread advances a block of runs together: every number a
run keeps is one element of a row of the block's state ``Z`` (rows of ``lockstep.rows.ROW``
floats, one per lane), and each part of the step is a loop over the lanes without branches,
which the compiler turns into vector instructions. What is computed per lane (docs/baselines.md):

* the arm statistics N_j, S_j, Q_j: discounted (every arm decays, the chosen one adds 1, r,
  r^2), or over SW-UCB's window, a ring buffer of the last ``window`` (action, reward) pairs
  per lane (``min(window, T)`` slots: a window longer than the run never drops anything);
* the UCB index S_j / N_j + c sqrt(log n / N_j) and its first maximum;
* D-TS's normal numbers: the ziggurat's one-word path (98.8 % of numbers) for every lane and
  arm at once; a lane where an arm's number leaves that path draws it and the arms after it
  with :func:`engagerl.kernels.rng.zig_normal` (the scalar path's own function), from the key
  it had;
* epsilon-greedy's explore-or-greedy choice and its uniform action and grid point, the
  greedy ones otherwise (the words a lane uses are selected, not branched on);
* the grid draw of the parameter (grid.draw_grid): the nearest point and the cases that
  need no weights for all lanes at once; the lanes whose neighbours carry weight (sigma off
  its floor) build their weights and find their points all at once where 8 or more do
  (:func:`engagerl.kernels.lockstep.spread.spread_lanes`; at the tuned presets' sigma, about
  18, every lane does), else lane by lane (``grid.scan_grid``), as the scalar draw does.

Exactness: every lane computes the scalar path's operations in the scalar path's order, and
the few transcendental numbers come from the same functions as there: libm's log and sqrt,
one call per lane where needed, outside the vector loops, and :func:`engagerl.kernels.vmath.vexp`
for the sigmoid of the ``-var`` widths and the grid draw's two neighbour ratios (q2 =
exp(-step^2 / sigma^2) is kept per lane while sigma does not change). So a run's trace
(engagement, reward, action, parameter, beta, sigma) is the scalar path's bit for bit
(tests/test_lockstep_bandits.py). Q-learning, which no UCB or TS rule reads, is computed for
eps-greedy only.

The loops over the arms and the features have constant lengths inside each compiled kernel
(one per selection rule and task shape, made by :func:`_kernel` and cached on disk), so
within a lane loop they are unrolled and the lane loop is vectorised.

Every lane draws from its run's own stream and its numbers do not depend on its neighbours,
so a run's result is the same whatever the lanes, the batch, the chunk or the threads.

Covered (:func:`supports`): the six baselines on the grid with the task's engagement reward,
up to ``lockstep.rows.MAX_A`` actions and ``lockstep.rows.MAX_F`` non-zero features.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba
import numpy as np

from engagerl.kernels.grid import (
    _LN_GRID_TINY,
    GRID_TINY,
    left_ratio,
    right_ratio,
    scan_grid,
    step_ratio,
)
from engagerl.kernels.layout import (
    O_CACLA,
    O_CONTINUOUS,
    O_HEADPOSE,
    O_KALMAN,
    O_NEED_ARMS,
    O_SELECT,
    O_SIGMA,
    O_VALUES,
    P_ALPHA_A,
    P_ALPHA_C,
    P_ALPHA_Q,
    P_BANDIT_DISCOUNT,
    P_EPS0,
    P_EPS_DECAY,
    P_EPS_MIN,
    P_GAIN,
    P_GAMMA,
    P_SIGMA,
    P_TS_SCALE,
    P_UCB_C,
    P_WINDOW,
    TR_A,
    TR_BETA,
    TR_E,
    TR_EHAT,
    TR_R,
    TR_SIGMA,
    TR_THETA,
)
from engagerl.kernels.lockstep.rows import MAX_A, MAX_F, ROW
from engagerl.kernels.lockstep.spread import G_ROWS, GW, SPREAD_GRID, SPREAD_MIN, spread_lanes
from engagerl.kernels.rng import _INV53, GOLDEN, ZIG_X, mix64, stream_key, to_unit, zig_normal
from engagerl.kernels.rules import SIGMA_FLOOR, SIGMA_MAX_FRACTION, sigmoid_width
from engagerl.kernels.vmath import vexp
from engagerl.models import (
    S_ARM_VAR,
    S_EPSILON,
    S_FIXED,
    SEL_DTS,
    SEL_DUCB,
    SEL_EPSILON,
    SEL_SWUCB,
    V_Q,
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
    reward,
)

RULES = (SEL_EPSILON, SEL_DUCB, SEL_SWUCB, SEL_DTS)
"""The selection rules covered."""


def supports(opts: np.ndarray, n_actions: int, n_features: int) -> bool:
    """Whether this path computes the model and task: a baseline (its selection rule and
    sigma rule as :mod:`engagerl.models` pairs them) on the grid with the engagement reward,
    ``n_actions`` up to ``lockstep.rows.MAX_A`` and ``n_features`` (non-zero) up to
    ``lockstep.rows.MAX_F``."""
    rule = int(opts[O_SELECT])
    sig = int(opts[O_SIGMA])
    pair = sig == S_EPSILON if rule == SEL_EPSILON else sig in (S_FIXED, S_ARM_VAR)
    return bool(rule in RULES and pair and opts[O_VALUES] == V_Q and not opts[O_KALMAN]
                and not opts[O_HEADPOSE] and not opts[O_CONTINUOUS]
                and bool(opts[O_NEED_ARMS]) == (rule != SEL_EPSILON)
                and 1 <= n_actions <= MAX_A and 1 <= n_features <= MAX_F)


# ---------------------------------------------------------------------------------------
# Rows of the block's state Z (row r, lane ln at Z[r, ln]).
(R_E, R_R, R_SUME, R_SUMR, R_A, R_J, R_THETA, R_SIGMA, R_BETA, R_CENTER, R_U, R_V,
 R_LOGN, R_EPS, R_AOLD, R_ROLD) = range(16)
# The grid draw's per-lane numbers.
# (Rows 24-31 are unused.)
(R_D0, R_INV2S2, R_PEAK, R_SLOW, R_RIGHT, R_LEFT, R_Q2, R_Q2KEY) = range(16, 24)
# Per-run parameters.
(R_GAMMA, R_ALPHA_Q, R_ALPHA_C, R_ALPHA_A, R_SIGMA_FIX, R_GAIN, R_EPS_MIN, R_EPS_DECAY,
 R_DISC, R_UCB_C, R_TS, R_WIN, R_LOGWIN) = range(32, 45)
R_J0 = 45  # the grid draw's nearest point
R_BAD = 46  # D-TS: the first arm whose normal leaves the ziggurat's one-word path
R_TMP = 47  # scratch
R_N = 48  # arm statistics N_j, S_j, Q_j
R_S = R_N + MAX_A
R_QS = R_S + MAX_A
R_X = R_QS + MAX_A  # D-TS's samples
R_Q = R_X + MAX_A
R_ACT = R_Q + MAX_A
R_WV = R_ACT + MAX_A
R_WQ = R_WV + MAX_F
R_WA = R_WQ + MAX_A * MAX_F
N_ROWS = R_WA + MAX_A * MAX_F


@numba.njit(cache=True, inline="always", error_model="numpy")
def _draw_grid_lanes(Z, buf, G, L, pmin, step, n_grid):
    """grid.draw_grid for every lane (centre Z[R_CENTER], width Z[R_SIGMA], uniform
    Z[R_U]): the grid index into Z[R_J] (as a float).

    Lane by lane the scalar draw's operations in its order: the nearest point and the two
    early exits (every weight zero; both neighbours negligible) for all lanes at once
    (vectorised); for the lanes that go on, lane by lane, the neighbour ratios from
    :func:`engagerl.kernels.vmath.vexp` and the weights and inverse CDF of
    ``grid.scan_grid``; or, where at least ``lockstep.spread.SPREAD_MIN`` lanes go on and the
    grid has at most ``lockstep.spread.SPREAD_GRID`` points (the tuned presets' sigma of about 18
    spreads every lane), the ratios for all lanes at once and the same draws for all lanes
    at once (:func:`engagerl.kernels.lockstep.spread.spread_lanes`). ``buf`` (n_grid) and ``G``
    (``lockstep.spread.G_ROWS * lockstep.spread.GW``) are scratch space.
    """
    n_slow = 0
    n_deep = 0
    for ln in range(L):
        center = Z[R_CENTER, ln]
        sg = Z[R_SIGMA, ln]
        jj = math.floor((center - pmin) / step + 0.5)
        jj = min(max(jj, 0.0), n_grid - 1.0)
        d0 = pmin + jj * step - center
        inv2s2 = 1.0 / (2.0 * sg * sg)
        peak = -d0 * d0 * inv2s2
        fast = (step * step - 2.0 * abs(d0) * step) * inv2s2 > _LN_GRID_TINY
        Z[R_J, ln] = jj
        Z[R_SLOW, ln] = 0.0 if fast else 1.0
        Z[R_INV2S2, ln] = inv2s2
        Z[R_D0, ln] = d0
        Z[R_PEAK, ln] = peak
        n_slow += 0 if fast else 1
        n_deep += 1 if peak < -700.0 else 0
    if n_deep > 0:  # rare: a lane whose every weight underflows draws the last point
        for ln in range(L):
            if Z[R_PEAK, ln] < -700.0 and vexp(Z[R_PEAK, ln]) == 0.0:
                Z[R_J, ln] = n_grid - 1.0
                n_slow -= 1 if Z[R_SLOW, ln] != 0.0 else 0
                Z[R_SLOW, ln] = 0.0
    if n_slow == 0:
        return
    if n_grid <= SPREAD_GRID and n_slow >= SPREAD_MIN:
        for ln in range(L):
            inv2s2 = Z[R_INV2S2, ln]
            Z[R_RIGHT, ln] = right_ratio(Z[R_D0, ln], step, inv2s2)
            Z[R_Q2, ln] = step_ratio(step, inv2s2)  # (the kept q2 where sigma is unchanged)
            Z[R_Q2KEY, ln] = inv2s2
        for ln in range(L):
            Z[R_LEFT, ln] = left_ratio(Z[R_RIGHT, ln], Z[R_Q2, ln], Z[R_D0, ln], step,
                                       Z[R_INV2S2, ln])
        spread_lanes(Z, Z[R_U], G, L, R_J, R_RIGHT, R_LEFT, R_Q2, R_SLOW, GRID_TINY,
                     float(n_grid - 1))
        return
    # The lanes whose neighbours carry weight: the neighbour ratios from vexp, as in
    # the scalar draw (q2 kept while sigma is), and the weights and the inverse CDF.
    for ln in range(L):
        if Z[R_SLOW, ln] != 0.0:
            d0 = Z[R_D0, ln]
            inv2s2 = Z[R_INV2S2, ln]
            right = right_ratio(d0, step, inv2s2)
            if inv2s2 != Z[R_Q2KEY, ln]:
                Z[R_Q2, ln] = step_ratio(step, inv2s2)
                Z[R_Q2KEY, ln] = inv2s2
            q2 = Z[R_Q2, ln]
            left = left_ratio(right, q2, d0, step, inv2s2)
            Z[R_J, ln] = scan_grid(buf, 0, int(Z[R_J, ln]), right, left, q2, Z[R_U, ln], n_grid,
                                   GRID_TINY)


# ---------------------------------------------------------------------------------------
# The block loop, one compiled kernel per (selection rule, actions, features).
def _make_kernel(rule: int, n_actions: int, n_features: int):
    """The lockstep loop for one selection rule and task shape: ``A`` and ``F`` are
    constants of the compiled code, so the loops over the arms and the features inside a
    lane loop are unrolled and the lane loop vectorised."""
    A = n_actions
    F = n_features
    EPS = rule == SEL_EPSILON
    SW = rule == SEL_SWUCB
    DISCOUNTED = rule in (SEL_DUCB, SEL_DTS)
    UCB = rule in (SEL_DUCB, SEL_SWUCB)
    FA = float(A)
    TOP = float(A - 1)

    @numba.njit(cache=True, parallel=True, error_model="numpy")
    def run(params, run_ids, seed, var_sigma, cacla, tv, a_star, mu_star, s_val, out_e, out_r,
            trace, lanes):
        R = params.shape[0]
        T = a_star.shape[0]
        L = lanes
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
        f = np.zeros(MAX_F)
        for k in range(F):
            f[k] = s_val[k]
        record = trace.shape[2] == T + 1
        n_blocks = (R + L - 1) // L
        for b in numba.prange(n_blocks):
            i0 = b * L
            Z = np.zeros((N_ROWS, ROW))
            buf = np.empty(n_grid)
            G = np.zeros(G_ROWS * GW)
            key = np.empty(ROW, dtype=np.uint64)
            key0 = np.empty(ROW, dtype=np.uint64)
            h_tab = np.empty(n_grid)
            mu_tab = np.nan
            win = np.ones(ROW, dtype=np.int64)
            slot = np.zeros(ROW, dtype=np.int64)
            cap = 1
            for ln in range(L):
                i = min(i0 + ln, R - 1)
                Z[R_GAMMA, ln] = params[i, P_GAMMA]
                Z[R_ALPHA_Q, ln] = params[i, P_ALPHA_Q]
                Z[R_ALPHA_C, ln] = params[i, P_ALPHA_C]
                Z[R_ALPHA_A, ln] = params[i, P_ALPHA_A]
                Z[R_SIGMA_FIX, ln] = params[i, P_SIGMA]
                Z[R_GAIN, ln] = params[i, P_GAIN]
                Z[R_EPS, ln] = params[i, P_EPS0]
                Z[R_EPS_MIN, ln] = params[i, P_EPS_MIN]
                Z[R_EPS_DECAY, ln] = params[i, P_EPS_DECAY]
                Z[R_DISC, ln] = params[i, P_BANDIT_DISCOUNT]
                Z[R_UCB_C, ln] = params[i, P_UCB_C]
                Z[R_TS, ln] = params[i, P_TS_SCALE]
                Z[R_Q2KEY, ln] = np.nan
                Z[R_E, ln] = e0
                key[ln] = stream_key(seed, run_ids[i], np.uint64(0))
                if SW:
                    w_i = int(params[i, P_WINDOW])
                    win[ln] = w_i
                    Z[R_WIN, ln] = w_i
                    Z[R_LOGWIN, ln] = math.log(float(w_i)) if w_i > 1 else 0.0
                    cap = max(cap, min(w_i, T))
            ring_a = np.zeros((cap if SW else 1, ROW))
            ring_r = np.zeros((cap if SW else 1, ROW))
            for t in range(-1, T):
                arm_t = t + 1  # rewards entered in the arm statistics at this decision
                if t >= 0:
                    # -- 1. the task answers (a, theta): H from a table shared by the block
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
                    # -- 2. the arm statistics N_j, S_j, Q_j
                    if DISCOUNTED:  # every arm decays, the chosen one adds 1, r, r^2
                        for ln in range(L):
                            a = Z[R_A, ln]
                            r = Z[R_R, ln]
                            disc = Z[R_DISC, ln]
                            for j in range(A):
                                on = a == float(j)
                                n = Z[R_N + j, ln] * disc
                                s = Z[R_S + j, ln] * disc
                                q = Z[R_QS + j, ln] * disc
                                Z[R_N + j, ln] = n + 1.0 if on else n
                                Z[R_S + j, ln] = s + r if on else s
                                Z[R_QS + j, ln] = q + r * r if on else q
                    elif SW:  # the window: the oldest pair leaves (once full), the new enters
                        for ln in range(L):
                            sl = slot[ln]
                            Z[R_AOLD, ln] = ring_a[sl, ln]
                            Z[R_ROLD, ln] = ring_r[sl, ln]
                            ring_a[sl, ln] = Z[R_A, ln]
                            ring_r[sl, ln] = Z[R_R, ln]
                            sl += 1
                            slot[ln] = 0 if sl == win[ln] else sl
                        ft = float(t)
                        for ln in range(L):
                            a = Z[R_A, ln]
                            r = Z[R_R, ln]
                            full = ft >= Z[R_WIN, ln]
                            a_old = Z[R_AOLD, ln]
                            r_old = Z[R_ROLD, ln]
                            for j in range(A):
                                off = full & (a_old == float(j))
                                on = a == float(j)
                                n = Z[R_N + j, ln]
                                s = Z[R_S + j, ln]
                                q = Z[R_QS + j, ln]
                                n = n - 1.0 if off else n
                                s = s - r_old if off else s
                                q = q - r_old * r_old if off else q
                                Z[R_N + j, ln] = n + 1.0 if on else n
                                Z[R_S + j, ln] = s + r if on else s
                                Z[R_QS + j, ln] = q + r * r if on else q
                    # -- 3. Q-learning (eps-greedy only), critic and actor (s' = s)
                    for ln in range(L):
                        a = Z[R_A, ln]
                        r = Z[R_R, ln]
                        v = Z[R_V, ln]
                        gamma = Z[R_GAMMA, ln]
                        qmax = -np.inf
                        q_sa = 0.0
                        act_a = 0.0
                        for j in range(A):
                            on = a == float(j)
                            if EPS:
                                qj = Z[R_Q + j, ln]
                                qmax = max(qmax, qj)
                                q_sa = qj if on else q_sa
                            act_a = Z[R_ACT + j, ln] if on else act_a
                        delta = r + gamma * v - v
                        err = Z[R_THETA, ln] - act_a
                        alpha_a = Z[R_ALPHA_A, ln]
                        s_pos = alpha_a * err
                        s_cacla = s_pos if delta > 0.0 else 0.0
                        s_all = alpha_a * delta * err
                        step_a = s_cacla if cacla else s_all
                        dwv = Z[R_ALPHA_C, ln] * delta
                        for k in range(F):
                            Z[R_WV + k, ln] += dwv * f[k]
                        if EPS:
                            dq = r + gamma * qmax - q_sa
                            dwq = Z[R_ALPHA_Q, ln] * dq
                        for j in range(A):
                            on = a == float(j)
                            for k in range(F):
                                w = Z[R_WA + j * MAX_F + k, ln]
                                wn = w + step_a * f[k]
                                Z[R_WA + j * MAX_F + k, ln] = wn if on else w
                                if EPS:
                                    w = Z[R_WQ + j * MAX_F + k, ln]
                                    wn = w + dwq * f[k]
                                    Z[R_WQ + j * MAX_F + k, ln] = wn if on else w
                # -- 4. decide: the outputs in the new state
                for ln in range(L):
                    v = 0.0
                    for k in range(F):
                        v += f[k] * Z[R_WV + k, ln]
                    Z[R_V, ln] = v
                    for j in range(A):
                        act = 0.0
                        for k in range(F):
                            act += f[k] * Z[R_WA + j * MAX_F + k, ln]
                        Z[R_ACT + j, ln] = act
                        if EPS:
                            q = 0.0
                            for k in range(F):
                                q += f[k] * Z[R_WQ + j * MAX_F + k, ln]
                            Z[R_Q + j, ln] = q
                if EPS:
                    # eps_t = max(eps_min, eps_0 d^t): with probability eps_t a uniform action
                    # and grid point, else the first maximum of Q and the point nearest the
                    # actor's mean. A lane uses one, two or three words of its stream.
                    for ln in range(L):
                        eps = max(Z[R_EPS_MIN, ln], Z[R_EPS, ln])
                        Z[R_BETA, ln] = eps
                        Z[R_EPS, ln] = Z[R_EPS, ln] * Z[R_EPS_DECAY, ln]
                        g = 0.0
                        qg = Z[R_Q, ln]
                        for j in range(1, A):
                            qj = Z[R_Q + j, ln]
                            better = qj > qg
                            g = float(j) if better else g
                            qg = qj if better else qg
                        k1 = key[ln] + GOLDEN
                        k2 = k1 + GOLDEN
                        k3 = k2 + GOLDEN
                        explore = to_unit(mix64(k1)) < eps
                        a_u = min(math.floor(to_unit(mix64(k2)) * FA), TOP)
                        j_u = min(math.floor(to_unit(mix64(k3)) * n_grid), n_grid - 1.0)
                        a = a_u if explore else g
                        center = 0.0
                        for j in range(A):
                            center = Z[R_ACT + j, ln] if a == float(j) else center
                        jn = math.floor((center - pmin) / step + 0.5)
                        jn = min(max(jn, 0.0), n_grid - 1.0)
                        jj = j_u if explore else jn
                        Z[R_A, ln] = a
                        Z[R_J, ln] = jj
                        Z[R_THETA, ln] = pmin + jj * step
                        Z[R_SIGMA, ln] = 0.0
                        key[ln] = k3 if explore else k1
                else:
                    if UCB:
                        # S_j / N_j + c sqrt(log n / N_j), an arm never played first; n the
                        # sum of the discounted counts (D-UCB) or min(t, tau) (SW-UCB).
                        if SW:
                            log_t = math.log(float(arm_t)) if arm_t > 1 else 0.0
                            ft = float(arm_t)
                            for ln in range(L):
                                Z[R_LOGN, ln] = log_t if ft < Z[R_WIN, ln] else Z[R_LOGWIN, ln]
                        else:
                            for ln in range(L):
                                n = 0.0
                                for j in range(A):
                                    n += Z[R_N + j, ln]
                                Z[R_TMP, ln] = n
                            for ln in range(L):  # libm's log, lane by lane
                                n = Z[R_TMP, ln]
                                Z[R_LOGN, ln] = math.log(n) if n > 1.0 else 0.0
                        for ln in range(L):
                            log_n = Z[R_LOGN, ln]
                            c = Z[R_UCB_C, ln]
                            best = -np.inf
                            g = 0.0
                            for j in range(A):
                                nj = Z[R_N + j, ln]
                                x = Z[R_S + j, ln] / nj + c * math.sqrt(log_n / nj)
                                x = x if nj > 0.0 else np.inf
                                better = x > best
                                g = float(j) if better else g
                                best = x if better else best
                            Z[R_A, ln] = g
                    else:  # TS
                        # One normal per arm, x_j ~ N(S_j / (N_j + 1), s^2 / (N_j + 1)), the
                        # largest first: the ziggurat's one-word path for every lane and arm;
                        # R_BAD holds the first arm whose number needs more (A: none).
                        for ln in range(L):
                            k = key[ln]
                            key0[ln] = k
                            bad = FA
                            ts = Z[R_TS, ln]
                            for j in range(A):
                                k = k + GOLDEN
                                w = mix64(k)
                                li = np.int64(w & np.uint64(0xFF))
                                neg = ((w >> np.uint64(8)) & np.uint64(1)) != np.uint64(0)
                                xz = float(w >> np.uint64(11)) * _INV53 * ZIG_X[li]
                                ok = xz < ZIG_X[li + 1]
                                z = -xz if neg else xz
                                bad = float(j) if ((not ok) and bad == FA) else bad
                                n1 = Z[R_N + j, ln] + 1.0
                                Z[R_X + j, ln] = Z[R_S + j, ln] / n1 + ts * z / math.sqrt(n1)
                            key[ln] = k
                            Z[R_BAD, ln] = bad
                        n_bad = 0
                        for ln in range(L):
                            n_bad += 1 if Z[R_BAD, ln] < FA else 0
                        if n_bad > 0:  # from the first arm off the fast path: zig_normal
                            for ln in range(L):
                                jb = int(Z[R_BAD, ln])
                                if jb < A:
                                    k = key0[ln] + np.uint64(jb) * GOLDEN
                                    ts = Z[R_TS, ln]
                                    for j in range(jb, A):
                                        z, k = zig_normal(k)
                                        n1 = Z[R_N + j, ln] + 1.0
                                        Z[R_X + j, ln] = (Z[R_S + j, ln] / n1
                                                          + ts * z / math.sqrt(n1))
                                    key[ln] = k
                        for ln in range(L):
                            best = -np.inf
                            g = 0.0
                            for j in range(A):
                                x = Z[R_X + j, ln]
                                better = x > best
                                g = float(j) if better else g
                                best = x if better else best
                            Z[R_A, ln] = g
                    # The width: fixed, or G(-g var_a) from the chosen arm's reward variance;
                    # floored at 0.1. And the centre, the chosen action's actor output.
                    for ln in range(L):
                        a = Z[R_A, ln]
                        center = 0.0
                        na = 0.0
                        sa = 0.0
                        qa = 0.0
                        for j in range(A):
                            on = a == float(j)
                            center = Z[R_ACT + j, ln] if on else center
                            na = Z[R_N + j, ln] if on else na
                            sa = Z[R_S + j, ln] if on else sa
                            qa = Z[R_QS + j, ln] if on else qa
                        Z[R_CENTER, ln] = center
                        m = sa / na
                        var = max(qa / na - m * m, 0.0)
                        Z[R_TMP, ln] = -Z[R_GAIN, ln] * (var if na > 0.0 else 0.0)
                        Z[R_BETA, ln] = 0.0
                        Z[R_SIGMA, ln] = max(Z[R_SIGMA_FIX, ln], SIGMA_FLOOR)
                    if var_sigma:
                        for ln in range(L):
                            sg = sigmoid_width(sigma_max, Z[R_TMP, ln])
                            Z[R_SIGMA, ln] = max(sg, SIGMA_FLOOR)
                    # The parameter (Eq. 4), drawn on the grid.
                    for ln in range(L):
                        k1 = key[ln] + GOLDEN
                        key[ln] = k1
                        Z[R_U, ln] = to_unit(mix64(k1))
                    _draw_grid_lanes(Z, buf, G, L, pmin, step, n_grid)
                    for ln in range(L):
                        Z[R_THETA, ln] = pmin + Z[R_J, ln] * step
                if record:
                    col = t + 1
                    for ln in range(min(L, R - i0)):
                        trace[TR_E, i0 + ln, col] = Z[R_E, ln]
                        trace[TR_EHAT, i0 + ln, col] = Z[R_E, ln]
                        trace[TR_R, i0 + ln, col] = Z[R_R, ln] if t >= 0 else 0.0
                        trace[TR_A, i0 + ln, col] = Z[R_A, ln] + 1
                        trace[TR_THETA, i0 + ln, col] = Z[R_THETA, ln]
                        trace[TR_BETA, i0 + ln, col] = Z[R_BETA, ln]
                        trace[TR_SIGMA, i0 + ln, col] = Z[R_SIGMA, ln]
            for ln in range(min(L, R - i0)):
                out_e[i0 + ln] = (Z[R_SUME, ln] + e0) / (T + 1)
                out_r[i0 + ln] = Z[R_SUMR, ln] / (T + 1)

    return run


_KERNELS: dict[tuple[int, int, int], Callable[..., None]] = {}


def _kernel(rule: int, n_actions: int, n_features: int) -> Callable[..., None]:
    k = (rule, n_actions, n_features)
    if k not in _KERNELS:
        _KERNELS[k] = _make_kernel(*k)
    return _KERNELS[k]


def simulate_bandits(params, run_ids, seed, opts, tv, a_star, mu_star, s_idx, s_val,
                     n_actions, sigma2q_init, out_e, out_r, trace, lanes):
    """scalar.simulate_batch for the models :func:`supports` covers, ``lanes`` runs at a time
    (1 to ``lockstep.rows.ROW``); the arguments as
    :func:`engagerl.kernels.lockstep.softmax.simulate_lockstep`'s
    (``sigma2q_init`` is not read: no baseline keeps sigma^2_Q). The result does not depend
    on ``lanes``."""
    F = int(s_idx.shape[0])
    if not 1 <= lanes <= ROW or not supports(opts, n_actions, F):
        raise ValueError(f"lockstep_bandits: lanes must lie in 1..{ROW} and the model and "
                         "task be covered (lockstep.bandits.supports)")
    run = _kernel(int(opts[O_SELECT]), int(n_actions), F)
    run(params, run_ids, seed, opts[O_SIGMA] == S_ARM_VAR, bool(opts[O_CACLA]), tv, a_star,
        mu_star, np.ascontiguousarray(s_val, dtype=np.float64), out_e, out_r, trace,
        int(lanes))
