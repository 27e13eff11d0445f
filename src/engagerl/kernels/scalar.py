"""The hot path: the agent's step loop, shared by batched runs, replays and the online agent.

One step keeps the original's order (docs/model.md#one-step): the task answers the decision taken at
the end of the previous step; the reward averages and meta-parameters move (Eq. 7-8 of the
seed paper); KTD-Q, Q-learning (Eq. 1-2), the critic (Eq. 5) and the actor (Eq. 6) learn;
then the next decision is taken (softmax, Eq. 3; Gaussian exploration, Eq. 4).

Learners are linear in a state feature vector: row j < A of ``W`` holds the Q-weights of
action j, row A + j the actor weights of action j, row 2A the critic weights.

Why the loop is one function over flat arrays: in Numba every array handed to a function
(even an inlined one) costs atomic reference-count updates, and arrays shared by all
threads turn those into cache-line traffic between cores. So the loop takes its arrays
once per run, keeps scalars in locals, and calls scalar helpers: the step's phases (act on
the task, meta-learn, learn, decide) as small pure functions of the step's numbers, inlined
(:func:`meta_learn`, :func:`td_errors`, :func:`actor_step`, :func:`s2q_update`,
:func:`softmax_beta`, :func:`exploration_width`, and the task's in :mod:`engagerl.task`).

One :class:`Mode` record tells :func:`run_agent` whether it runs a batch, a replay or the
online agent. :mod:`engagerl.kernels.lockstep` computes a block of runs at once, vectorised across
the runs, for the models it covers.

Every run draws from its own counter-based streams (:mod:`engagerl.kernels.rng`), so its result is
the same alone or in a batch of any size, on any number of threads.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from engagerl.kernels.grid import draw_grid, grid_logprob
from engagerl.kernels.headpose import headpose_respond
from engagerl.kernels.ktd import ktd_update
from engagerl.kernels.layout import (
    C_A,
    C_ARM_T,
    C_BETA,
    C_DELTA,
    C_DELTA_Q,
    C_E,
    C_E_HAT,
    C_EPS_SCALE,
    C_J,
    C_M1,
    C_M2,
    C_MU_TAB,
    C_R_HAT,
    C_R_LONG,
    C_R_SHORT,
    C_SIGMA,
    C_THETA,
    C_V,
    N_REPLAY,
    N_SCALARS,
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
    P_BANDIT_DISCOUNT,
    P_BETA,
    P_BONUS,
    P_EPS0,
    P_EPS_DECAY,
    P_EPS_MIN,
    P_ETA,
    P_GAIN,
    P_GAMMA,
    P_KAPPA,
    P_MU,
    P_SIGMA,
    P_TAU1,
    P_TAU2,
    P_TS_SCALE,
    P_UCB_C,
    P_VAR_OBS,
    P_WINDOW,
    RP_ACT,
    RP_BETA,
    RP_DELTA,
    RP_DELTA_Q,
    RP_KCOV,
    RP_KV,
    RP_LL_A,
    RP_LL_P,
    RP_META,
    RP_META2,
    RP_PA,
    RP_Q,
    RP_R_HAT,
    RP_R_MID,
    RP_R_SHORT,
    RP_S2Q,
    RP_SIGMA,
    RP_V,
    TR_A,
    TR_BETA,
    TR_E,
    TR_EHAT,
    TR_R,
    TR_SIGMA,
    TR_THETA,
    vec_layout,
)
from engagerl.kernels.rng import GOLDEN, mix64, stream_key, to_unit
from engagerl.kernels.rules import (
    LOGIT_CAP,
    PROB_FLOOR,
    SIGMA_MAX_FRACTION,
    actor_step,
    exploration_width,
    meta_learn,
    s2q_update,
    saturation_point,
    softmax_beta,
    softmax_value,
    td_errors,
)
from engagerl.kernels.select import select_baseline
from engagerl.kernels.vmath import vexp
from engagerl.models import S_EPSILON, SEL_EPSILON, SEL_SOFTMAX, SEL_SWUCB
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


def new_state(n_features: int, n_actions: int, n_grid: int, sigma2q_init: float,
              n_window: int = 0):
    """Fresh learned state (weights at 0, P = I, sigma^2_Q at its initial value); ``n_window``
    slots for SW-UCB's window (:func:`window_slots`)."""
    return _new_state(n_features, n_actions, n_grid, sigma2q_init, n_window)


def window_slots(p: np.ndarray, opts: np.ndarray) -> int:
    """Length of the (action, reward) window a run of these parameters and options keeps."""
    return int(p[P_WINDOW]) if opts[O_SELECT] == SEL_SWUCB else 0


@numba.njit(cache=True)
def _new_state(n_features, n_actions, n_grid, sigma2q_init, n_window):
    W = np.zeros((2 * n_actions + 1, n_features))
    off = vec_layout(n_actions, n_grid)
    vec = np.zeros(off[11] + 2 * n_window)
    for j in range(n_actions):
        vec[off[3] + j] = sigma2q_init
        vec[off[5] + j * n_actions + j] = 1.0
    sc = np.zeros(N_SCALARS)
    sc[C_MU_TAB] = np.nan
    return W, vec, sc


# ---------------------------------------------------------------------------------------
# The loop.
class Mode(NamedTuple):
    """How a call of :func:`run_agent` is driven (one record instead of positional flags)."""

    init: bool
    """first take the initial decision alone, as at the start of a run"""
    draw: bool
    """decisions drawn from the agent's stream; otherwise the recorded ones"""
    task_reward: bool
    """the task (its schedule) gives the reward; otherwise the recorded reward"""
    same_state: bool
    """the next state is always the decision's state (one-state tasks such as TCDS)"""


BATCHED = Mode(init=True, draw=True, task_reward=True, same_state=True)
"""Simulated runs of a one-state task."""
REPLAY = Mode(init=True, draw=False, task_reward=False, same_state=False)
"""A recorded sequence of decisions and rewards."""


def online_mode(init: bool) -> Mode:
    """The online agent: decisions drawn, rewards given by the caller, any state."""
    return Mode(init=bool(init), draw=True, task_reward=False, same_state=False)



@numba.njit(cache=True)
def _loop(p, opts, tv, s_idx, s_val, n_idx, n_val, a_star, mu_star, W, vec, sc, hrng,
          tvl, key, n_steps, init, draw, task_reward, rec_a, rec_theta, rec_r, trace, tr_i, rp,
          same_state=False):
    """Run `n_steps` steps of one agent; returns (sum of engagement, sum of reward, key).

    The mode (:class:`Mode`) as separate flags, so that simulate_batch passes them as
    constants and the compiler drops the other modes' code from the batched loop (measured:
    3x the speed of eps-greedy's step, 1.5x that of meta, against a Mode record):

    * ``init``: first take the initial decision (phase 7 alone), as at the start of a run.
    * ``draw``: decisions are drawn from the agent's stream ``key``; otherwise they are the
      recorded ``rec_a[t]`` (0-based), ``rec_theta[t]`` executed at step t.
    * ``task_reward``: the task (schedule ``a_star``, ``mu_star``) gives the reward;
      otherwise step t's reward is ``rec_r[t]``.
    * ``same_state``: the next state is always the decision's state (s = s', one-state
      tasks such as TCDS). The outputs computed for the decision (Q, ACT, V) then serve the
      next step's updates, and after learning only the learned action's rows and V are
      recomputed: the same numbers as the general path, with 3 of its 23 dot products (A = 6).

    ``trace`` (N_TRACE x R x T+1) is written at run ``tr_i`` when it has T+1 columns;
    ``rp`` (T+1 x N_REPLAY), the full replay trace, when it has T+1 rows.
    State lives in W, vec, sc (and the person's stream in hrng), so calls can be chained.

    The loop's sections are the step's phases, in order: 1 act on the task (the task
    answers: engagement_step, reward), 2 meta-learn (:func:`meta_learn`, Eq. 7), 3-6 learn
    (:func:`ktd_update`; :func:`td_errors`, :func:`s2q_update`, :func:`actor_step` and the
    weight updates), 7 decide (the outputs, :func:`softmax_beta` and the softmax,
    :func:`exploration_width`, the draws). The phase functions take and return scalars and
    are inlined, so the compiled step is the one body it was; what stays written out in the
    loop are the loops over arrays (outputs, weights, softmax terms): handing the state's
    arrays to phase functions cost reference-count updates at each step, and such a split
    (ten phase functions taking the arrays, bit for bit the same results) ran 1.5x slower
    for meta and kalman-ql and 3x for eps-greedy.
    """
    A = W.shape[0] // 2
    n_grid = int(math.floor((tv[T_PMAX] - tv[T_PMIN]) / tv[T_STEP] + 0.5)) + 1
    o_q, o_act, o_w, o_s2q, o_kv, o_P, o_L, o_Y, o_g, o_h, o_arm, o_buf = vec_layout(A, n_grid)
    # Parameters and options as scalars.
    beta_fixed = p[P_BETA]
    gamma = p[P_GAMMA]
    alpha_q = p[P_ALPHA_Q]
    alpha_c = p[P_ALPHA_C]
    alpha_a = p[P_ALPHA_A]
    sigma_fixed = p[P_SIGMA]
    gain = p[P_GAIN]
    bonus = p[P_BONUS]
    eta = p[P_ETA]
    kappa = p[P_KAPPA]
    var_obs = p[P_VAR_OBS]
    tau1 = p[P_TAU1]
    tau2 = p[P_TAU2]
    mu = p[P_MU]
    values_rule = opts[O_VALUES]
    beta_rule = opts[O_BETA]
    sigma_rule = opts[O_SIGMA]
    kalman = opts[O_KALMAN] != 0
    cacla = opts[O_CACLA] != 0
    continuous = opts[O_CONTINUOUS] != 0
    headpose = opts[O_HEADPOSE] != 0
    need_s2q = opts[O_NEED_S2Q] != 0
    need_m1 = opts[O_NEED_M1] != 0
    need_m2 = opts[O_NEED_M2] != 0
    sigma_trend = opts[O_SIGMA_TREND] != 0
    select_rule = opts[O_SELECT]
    need_arms = opts[O_NEED_ARMS] != 0
    # (The baselines' other parameters are read from p where they are used: fewer live
    # values in the loop of the seven original models.)
    win = int(p[P_WINDOW]) if select_rule == SEL_SWUCB else 0
    if vec.shape[0] < o_buf + 2 * win:
        raise ValueError("the state has no room for the SW-UCB window (scalar.window_slots)")
    eta1 = tv[T_ETA1]
    eta2 = tv[T_ETA2]
    width = tv[T_WIDTH]
    e_min = tv[T_EMIN]
    e_max = tv[T_EMAX]
    lam = tv[T_LAM]
    pmin = tv[T_PMIN]
    pmax = tv[T_PMAX]
    step = tv[T_STEP]
    sigma_max = SIGMA_MAX_FRACTION * (pmax - pmin)
    x_sat = saturation_point(sigma_max)
    record = trace.shape[2] == n_steps + 1
    replaying = rp.shape[0] == n_steps + 1
    # Learned scalars.
    r_short = sc[C_R_SHORT]
    r_long = sc[C_R_LONG]
    r_hat = sc[C_R_HAT]
    m1 = sc[C_M1]
    m2 = sc[C_M2]
    beta = sc[C_BETA]
    sigma = sc[C_SIGMA]
    delta = sc[C_DELTA]
    dq = sc[C_DELTA_Q]
    e = sc[C_E]
    e_hat = sc[C_E_HAT]
    a = int(sc[C_A])
    theta = sc[C_THETA]
    j_theta = int(sc[C_J])
    mu_tab = sc[C_MU_TAB]
    eps_scale = p[P_EPS0] if init else sc[C_EPS_SCALE]
    arm_t = int(sc[C_ARM_T])
    explore = False
    sum_e = 0.0
    sum_r = 0.0
    r = 0.0
    v_now = sc[C_V]
    for t in range(-1 if init else 0, n_steps):
        if t >= 0:
            # -- 1. the task answers decision (a, theta) -----------------------------------
            if task_reward:
                a_opt = a_star[t]
                mu_opt = mu_star[t]
                if continuous:
                    h = reengagement(theta, mu_opt, width)
                else:  # theta is grid point j_theta: H from a table rebuilt when mu* moves
                    if mu_opt != mu_tab:
                        for j in range(n_grid):
                            vec[o_h + j] = reengagement(pmin + j * step, mu_opt, width)
                        mu_tab = mu_opt
                    h = vec[o_h + j_theta]
                e_new = engagement_step(e, a == a_opt, h, eta1, eta2, e_min, e_max)
                if headpose:
                    e_hat, r = headpose_respond(hrng, tvl, a, theta, a_opt, mu_opt, e_hat, e,
                                                e_new)
                else:
                    r = reward(e_new, e, lam, e_min, e_max)
                    e_hat = e_new
                e = e_new
            else:
                r = rec_r[t + 1]
            sum_e += e
            sum_r += r
            # -- 2. meta-learn (Eq. 7) --------------------------------------------------------
            r_short, r_long, r_hat, m1, m2 = meta_learn(r, r_short, r_long, r_hat, m1, m2, tau1,
                                                        tau2, mu, need_m1, need_m2)
            # -- 2b. the bandit baselines' arm statistics N_j, S_j, Q_j (docs/baselines.md) ----
            if need_arms:
                if select_rule == SEL_SWUCB:  # the last `win` (a, r): drop the oldest
                    slot = arm_t % win
                    if arm_t >= win:
                        a_old = int(vec[o_buf + slot])
                        r_old = vec[o_buf + win + slot]
                        vec[o_arm + a_old] -= 1.0
                        vec[o_arm + A + a_old] -= r_old
                        vec[o_arm + 2 * A + a_old] -= r_old * r_old
                    vec[o_buf + slot] = a
                    vec[o_buf + win + slot] = r
                else:  # discounted: every arm's statistics decay by the discount
                    for j in range(3 * A):
                        vec[o_arm + j] *= p[P_BANDIT_DISCOUNT]
                vec[o_arm + a] += 1.0
                vec[o_arm + A + a] += r
                vec[o_arm + 2 * A + a] += r * r
                arm_t += 1
            # -- 3. KTD-Q ------------------------------------------------------------------
            if kalman:
                ktd_update(vec, o_kv, o_P, o_L, o_Y, A, a, r, gamma, kappa, var_obs)
            # -- 4. Q-learning (Eq. 1-2) -----------------------------------------------------
            if same_state:  # s' = s = the decision's state: its outputs are in vec already
                qmax = -np.inf
                for j in range(A):
                    qmax = max(qmax, vec[o_q + j])
                q_sa = vec[o_q + a]
                act_a = vec[o_act + a]
                v_s = v_now
                v_n = v_now
            else:
                qmax = -np.inf
                for j in range(A):
                    q = 0.0
                    for k in range(n_idx.shape[0]):
                        q += n_val[k] * W[j, n_idx[k]]
                    qmax = max(qmax, q)
                q_sa = 0.0
                v_s = 0.0
                v_n = 0.0
                act_a = 0.0
                for k in range(s_idx.shape[0]):
                    q_sa += s_val[k] * W[a, s_idx[k]]
                    v_s += s_val[k] * W[2 * A, s_idx[k]]
                    act_a += s_val[k] * W[A + a, s_idx[k]]
                for k in range(n_idx.shape[0]):
                    v_n += n_val[k] * W[2 * A, n_idx[k]]
            dq, delta = td_errors(r, gamma, qmax, q_sa, v_s, v_n)
            if need_s2q:
                vec[o_s2q + a] = s2q_update(vec[o_s2q + a], alpha_q, dq)
            # -- 5. critic (Eq. 5) and 6. actor (Eq. 6), both from the critic's delta --------
            step_a = actor_step(alpha_a, delta, theta, act_a, cacla)
            for k in range(s_idx.shape[0]):
                f = s_idx[k]
                W[a, f] += alpha_q * dq * s_val[k]
                W[2 * A, f] += alpha_c * delta * s_val[k]
                W[A + a, f] += step_a * s_val[k]
        # -- 7. decide: outputs in the new state, KTD prediction, beta, softmax ---------------
        # (With same_state only the rows of the action just learned have changed.)
        j_lo, j_hi = (a, a + 1) if same_state and t >= 0 else (0, A)
        for j in range(j_lo, j_hi):
            q = 0.0
            act = 0.0
            for k in range(n_idx.shape[0]):
                q += n_val[k] * W[j, n_idx[k]]
                act += n_val[k] * W[A + j, n_idx[k]]
            vec[o_q + j] = q
            vec[o_act + j] = act
        v_now = 0.0
        for k in range(n_idx.shape[0]):
            v_now += n_val[k] * W[2 * A, n_idx[k]]
        if kalman:
            grow = 1.0 + eta
            for k in range(A * A):
                vec[o_P + k] *= grow
        if select_rule == SEL_SOFTMAX:
            beta = softmax_beta(beta_rule, m1, m2, beta_fixed)
            total = 0.0
            for j in range(A):
                v = softmax_value(values_rule, vec[o_q + j], vec[o_kv + j], vec[o_P + j * A + j],
                                  vec[o_s2q + j], bonus)
                x = vexp(min(beta * v, LOGIT_CAP))  # Eq. 3, as the original: no shift
                vec[o_w + j] = x
                total += x
            if not (total > 0.0 and total < np.inf):
                # Every term under- or overflowed (the original would give NaN): shift by the max.
                vmax = -np.inf
                for j in range(A):
                    v = softmax_value(values_rule, vec[o_q + j], vec[o_kv + j],
                                      vec[o_P + j * A + j], vec[o_s2q + j], bonus)
                    vec[o_w + j] = beta * v
                    vmax = max(vmax, beta * v)
                total = 0.0
                for j in range(A):
                    x = vexp(vec[o_w + j] - vmax)
                    vec[o_w + j] = x
                    total += x
            # The action: drawn (first cumulative weight reaching u * total) or recorded.
            if draw:
                key += GOLDEN
                target = to_unit(mix64(key)) * total
                a = -1
                c = 0.0
                for j in range(A):
                    c += vec[o_w + j]
                    if c >= target:
                        a = j
                        break
                if a < 0:  # rounding left the cumulative sum short of target: last positive
                    for j in range(A - 1, -1, -1):
                        if vec[o_w + j] > 0.0:
                            a = j
                            break
            elif t + 2 < rec_a.shape[0]:
                a = rec_a[t + 2]
        else:
            a, beta, explore, key = select_baseline(
                vec, o_q, o_w, o_arm, A, select_rule, eps_scale, p[P_EPS_MIN], p[P_UCB_C],
                p[P_TS_SCALE], win, arm_t, key, draw, rec_a, t, a)
            total = 1.0
            if select_rule == SEL_EPSILON:
                eps_scale *= p[P_EPS_DECAY]
        # Its exploration width (docs/model.md#the-seven-models), floored at 0.1.
        sigma = exploration_width(sigma_rule, sigma_fixed, gain, vec[o_P + a * A + a],
                                  vec[o_s2q + a], vec[o_arm + a], vec[o_arm + A + a],
                                  vec[o_arm + 2 * A + a], m1, m2, r_short, r_long, r_hat, mu,
                                  sigma_trend, sigma_max, x_sat)
        # The parameter (Eq. 4): drawn on the grid or Gaussian clipped to the range, or recorded.
        center = vec[o_act + a]
        if draw and sigma_rule == S_EPSILON:
            if explore:  # uniform on the range (on the grid: a uniform grid point)
                key += GOLDEN
                u = to_unit(mix64(key))
                if continuous:
                    theta = pmin + u * (pmax - pmin)
                else:
                    j_theta = min(int(u * n_grid), n_grid - 1)
                    theta = pmin + j_theta * step
            elif continuous:
                theta = min(max(center, pmin), pmax)
            else:  # the grid point nearest the actor's mean
                j_theta = min(max(int(math.floor((center - pmin) / step + 0.5)), 0), n_grid - 1)
                theta = pmin + j_theta * step
        elif draw:
            key += GOLDEN
            u = to_unit(mix64(key))
            if continuous:
                key += GOLDEN
                u2 = to_unit(mix64(key))
                z = math.sqrt(-2.0 * math.log(u)) * math.cos(2.0 * math.pi * u2)
                theta = min(max(center + sigma * z, pmin), pmax)
            else:
                j_theta = draw_grid(vec, o_g, center, sigma, u, pmin, step, n_grid)
                theta = pmin + j_theta * step
        elif t + 2 < rec_a.shape[0]:
            theta = rec_theta[t + 2]
            j_theta = int(math.floor((theta - pmin) / step + 0.5))
        # -- records -------------------------------------------------------------------------
        if record:
            col = t + 1
            trace[TR_E, tr_i, col] = e
            trace[TR_EHAT, tr_i, col] = e_hat
            trace[TR_R, tr_i, col] = r if t >= 0 else 0.0
            trace[TR_A, tr_i, col] = a + 1
            trace[TR_THETA, tr_i, col] = theta
            trace[TR_BETA, tr_i, col] = beta
            trace[TR_SIGMA, tr_i, col] = sigma
        if replaying:
            row = t + 1
            for j in range(A):
                rp[row, RP_Q + j] = vec[o_q + j]
                rp[row, RP_ACT + j] = vec[o_act + j]
                rp[row, RP_PA + j] = vec[o_w + j] / total
                rp[row, RP_KV + j] = vec[o_kv + j]
                rp[row, RP_KCOV + j] = vec[o_P + j * A + j]
                rp[row, RP_S2Q + j] = vec[o_s2q + j]
            rp[row, RP_V] = v_now
            rp[row, RP_DELTA] = delta
            rp[row, RP_R_SHORT] = r_short
            rp[row, RP_R_MID] = r_long
            rp[row, RP_META] = m1
            rp[row, RP_BETA] = beta
            rp[row, RP_R_HAT] = r_hat
            rp[row, RP_META2] = m2
            rp[row, RP_DELTA_Q] = dq
            if t + 2 < rec_a.shape[0]:
                rp[row, RP_SIGMA] = sigma
                rp[row, RP_LL_A] = math.log(max(vec[o_w + a] / total, PROB_FLOOR))
                if sigma_rule == S_EPSILON:
                    rp[row, RP_LL_P] = np.nan  # a mixture with a point mass: no density
                elif continuous:
                    z = (theta - center) / sigma
                    rp[row, RP_LL_P] = -0.5 * z * z - math.log(sigma * math.sqrt(2.0 * math.pi))
                else:
                    rp[row, RP_LL_P] = grid_logprob(center, sigma, theta, pmin, step, n_grid)
            else:  # no recorded next decision: the sigma the final variables give (for the
                # action-dependent rules, that of the last executed action), as the log has it
                rp[row, RP_SIGMA] = sigma
                rp[row, RP_LL_A] = np.nan
                rp[row, RP_LL_P] = np.nan
    # Keep the learned scalars for a later call.
    sc[C_R_SHORT] = r_short
    sc[C_R_LONG] = r_long
    sc[C_R_HAT] = r_hat
    sc[C_M1] = m1
    sc[C_M2] = m2
    sc[C_BETA] = beta
    sc[C_SIGMA] = sigma
    sc[C_V] = v_now
    sc[C_DELTA] = delta
    sc[C_DELTA_Q] = dq
    sc[C_E] = e
    sc[C_E_HAT] = e_hat
    sc[C_A] = a
    sc[C_THETA] = theta
    sc[C_J] = j_theta
    sc[C_MU_TAB] = mu_tab
    sc[C_EPS_SCALE] = eps_scale
    sc[C_ARM_T] = arm_t
    return sum_e, sum_r, key


@numba.njit(cache=True)
def agent_run(p, opts, tv, s_idx, s_val, n_idx, n_val, a_star, mu_star,
              W, vec, sc, hrng, tvl, key, n_steps, init, draw, task_reward,
              rec_a, rec_theta, rec_r, trace, tr_i, rp, same_state=False):
    """:func:`run_agent` with the mode as positional flags (the earlier signature)."""
    return _loop(p, opts, tv, s_idx, s_val, n_idx, n_val, a_star, mu_star, W, vec, sc,
                 hrng, tvl, key, n_steps, init, draw, task_reward, rec_a, rec_theta, rec_r,
                 trace, tr_i, rp, same_state)


@numba.njit(cache=True)
def run_agent(p, opts, tv, s_idx, s_val, n_idx, n_val, a_star, mu_star, W, vec, sc, hrng,
              tvl, key, n_steps, mode, rec_a, rec_theta, rec_r, trace, tr_i, rp):
    """The agent's loop driven by a :class:`Mode` record: scalar.BATCHED, scalar.REPLAY or
    scalar.online_mode(init); the arguments otherwise as :func:`agent_run`'s."""
    return _loop(p, opts, tv, s_idx, s_val, n_idx, n_val, a_star, mu_star, W, vec, sc,
                 hrng, tvl, key, n_steps, mode.init, mode.draw, mode.task_reward, rec_a,
                 rec_theta, rec_r, trace, tr_i, rp, mode.same_state)


# ---------------------------------------------------------------------------------------
# Batched runs.
@numba.njit(cache=True, parallel=True)
def simulate_batch(params, run_ids, seed, opts, tv, a_star, mu_star, s_idx, s_val,
                   n_features, n_actions, sigma2q_init, out_e, out_r, trace):
    """R independent runs of T steps; writes per-run means (and a trace if given).

    ``trace`` has shape (N_TRACE, R, T + 1) to record, or (N_TRACE, 0, 0) not to.
    """
    R = params.shape[0]
    T = a_star.shape[0]
    n_grid = int(math.floor((tv[T_PMAX] - tv[T_PMIN]) / tv[T_STEP] + 0.5)) + 1
    no_rec_i = np.zeros(1, dtype=np.int64)
    no_rec_f = np.zeros(1)
    no_rp = np.zeros((0, N_REPLAY))
    for i in numba.prange(R):
        n_window = int(params[i, P_WINDOW]) if opts[O_SELECT] == SEL_SWUCB else 0
        W, vec, sc = _new_state(n_features, n_actions, n_grid, sigma2q_init, n_window)
        sc[C_E] = tv[T_E0]
        sc[C_E_HAT] = tv[T_E0]
        hrng = np.empty(2, dtype=np.uint64)
        hrng[0] = stream_key(seed, run_ids[i], np.uint64(0))
        hrng[1] = stream_key(seed, run_ids[i], np.uint64(1))
        tvl = tv.copy()
        key = hrng[0]
        sum_e, sum_r, key = _loop(params[i], opts, tvl, s_idx, s_val, s_idx, s_val,
                                  a_star, mu_star, W, vec, sc, hrng, tvl, key, T, True,
                                  True, True, no_rec_i, no_rec_f, no_rec_f, trace, i,
                                  no_rp, True)
        out_e[i] = (sum_e + tv[T_E0]) / (T + 1)
        out_r[i] = sum_r / (T + 1)


@numba.njit(cache=True)
def drive_task(opts, tv, rec_a, rec_theta, a_star, mu_star, seed, run, e_out, r_out):
    """The task's answer to a recorded sequence of decisions (rec_*[t] executed at step t)."""
    hrng = np.empty(2, dtype=np.uint64)
    hrng[0] = stream_key(seed, run, np.uint64(0))
    hrng[1] = stream_key(seed, run, np.uint64(1))
    e = tv[T_E0]
    e_hat = e
    e_out[0] = e
    r_out[0] = 0.0
    for t in range(1, rec_a.shape[0]):
        theta = rec_theta[t]
        h = reengagement(theta, mu_star[t - 1], tv[T_WIDTH])
        e_new = engagement_step(e, rec_a[t] == a_star[t - 1], h, tv[T_ETA1], tv[T_ETA2],
                                tv[T_EMIN], tv[T_EMAX])
        if opts[O_HEADPOSE]:
            e_hat, r = headpose_respond(hrng, tv, rec_a[t], theta, a_star[t - 1],
                                        mu_star[t - 1], e_hat, e, e_new)
        else:
            r = reward(e_new, e, tv[T_LAM], tv[T_EMIN], tv[T_EMAX])
        e = e_new
        e_out[t] = e
        r_out[t] = r
