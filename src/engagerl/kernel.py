"""The hot path: one agent step as small jitted functions, and the batched loop over runs.

One step follows the original's order (SPEC.md A.2): the task answers the decision taken at
the end of the previous step; the reward averages and meta-parameters move (Eq. 7-8 of the
seed paper); KTD-Q, Q-learning (Eq. 1-2), the critic (Eq. 5) and the actor (Eq. 6) learn;
then the next decision is taken (softmax, Eq. 3; Gaussian exploration, Eq. 4).

Per-run learned state lives in a handful of small arrays (``AgentState`` below); the
per-run hyper-parameters are a row of the parameter matrix (columns: ``models.PARAM_NAMES``).
Every run draws from its own counter-based streams (:mod:`engagerl.rng`), so its result is
the same alone or in a batch of any size, on any number of threads.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from engagerl.headpose import headpose_respond
from engagerl.models import (
    B_META1,
    B_META2,
    S_FIXED,
    S_KALMAN,
    S_META1,
    S_META2,
    S_SIGMA2Q,
    S_SIGMA2Q_META1,
    V_KALMAN_BONUS,
    V_KALMAN_UNCERTAINTY,
    V_Q_SIGMA2,
)
from engagerl.rng import AGENT_STREAM, normal, stream_key, uniform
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

# Parameter columns (same order as models.PARAM_NAMES).
P_BETA, P_GAMMA, P_ALPHA_Q, P_ALPHA_C, P_ALPHA_A, P_SIGMA, P_GAIN, P_BONUS = range(8)
P_ETA, P_KAPPA, P_VAR_OBS, P_TAU1, P_TAU2, P_MU = range(8, 14)

# Scalars of the agent state.
S_R_SHORT, S_R_LONG, S_R_HAT, S_M1, S_M2, S_BETA, S_SIGMA, S_V, S_DELTA, S_DELTA_Q = range(10)
N_SCALARS = 10

# Option flags (int vector `opts`).
O_VALUES, O_BETA, O_SIGMA, O_KALMAN, O_CACLA, O_CONTINUOUS, O_HEADPOSE = range(7)
# Which optional learners to run: a model that does not read a quantity skips it (a replay
# computes them all). Besides saving work, this keeps the hot loop away from quantities
# that decay geometrically into subnormal numbers, on which arithmetic is ~100x slower.
O_NEED_S2Q, O_NEED_M1, O_NEED_M2 = 7, 8, 9
N_OPTS = 10

SIGMA_FLOOR = 0.1
SIGMOID_RATIO = 19.0  # sigma(0) = sigma_max / 20: sigma_0 = 1 for a range of 200
SIGMA_MAX_FRACTION = 0.1  # 0.1 M, M the parameter range (Eq. 8 of the seed paper)
LOGIT_CAP = 700.0
PROB_FLOOR = 1e-100
_GRID_TINY = 1e-20  # relative weight below which a grid point is left out of the draw


# ---------------------------------------------------------------------------------------
# Learned state
@numba.njit(cache=True)
def new_agent(n_features: int, n_actions: int, sigma2q_init: float):
    """Fresh learned state: weights at 0, P = I, sigma^2_Q at its initial value."""
    WQ = np.zeros((n_features, n_actions))
    wC = np.zeros(n_features)
    WA = np.zeros((n_features, n_actions))
    s2q = np.full(n_actions, sigma2q_init)
    kv = np.zeros(n_actions)
    P = np.eye(n_actions)
    sc = np.zeros(N_SCALARS)
    return WQ, wC, WA, s2q, kv, P, sc


@numba.njit(cache=True)
def new_work(n_actions: int, n_grid: int):
    """Scratch arrays: outputs Q, ACT, softmax values and probabilities, KTD and grid space."""
    Q = np.zeros(n_actions)
    ACT = np.zeros(n_actions)
    vals = np.zeros(n_actions)
    probs = np.zeros(n_actions)
    L = np.zeros((n_actions, n_actions))
    Y = np.zeros(2 * n_actions + 1)
    G = np.zeros(max(n_grid, 1))
    return Q, ACT, vals, probs, L, Y, G


@numba.njit(cache=True, inline="always")
def _dot_col(idx, val, W, j):
    s = 0.0
    for k in range(idx.shape[0]):
        s += val[k] * W[idx[k], j]
    return s


@numba.njit(cache=True, inline="always")
def _dot_vec(idx, val, w):
    s = 0.0
    for k in range(idx.shape[0]):
        s += val[k] * w[idx[k]]
    return s


# ---------------------------------------------------------------------------------------
# KTD-Q (Geist, Pietquin & Fricout 2009), deterministic case; SPEC.md A.2 step 3.
@numba.njit(cache=True)
def _cholesky_scaled(P, scale, L):
    """Lower Cholesky factor of scale * P into L; False if it is not positive definite."""
    n = P.shape[0]
    for j in range(n):
        s = scale * P[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            t = scale * P[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@numba.njit(cache=True)
def ktd_update(kv, P, a, r, gamma, kappa, var_obs, L, Y):
    """Sigma-point update of the action values v and their covariance P."""
    n = kv.shape[0]
    ok = _cholesky_scaled(P, n + kappa, L)
    w0 = kappa / (n + kappa)
    wj = 1.0 / (2.0 * n + kappa)  # the original's weight (not 1 / (2 (n + kappa)))
    npts = 2 * n + 1 if ok else 1
    # y_j = X_j[a] - gamma * max(X_j), X_0 = v, X_j = v + L[:, j], X_{j+n} = v - L[:, j]
    for j in range(npts):
        if j == 0:
            col, sign = 0, 0.0
        elif j <= n:
            col, sign = j - 1, 1.0
        else:
            col, sign = j - 1 - n, -1.0
        xmax = -np.inf
        for i in range(n):
            x = kv[i] + sign * L[i, col] if j > 0 else kv[i]
            if x > xmax:
                xmax = x
        xa = kv[a] + sign * L[a, col] if j > 0 else kv[a]
        Y[j] = xa - gamma * xmax
    yhat = w0 * Y[0]
    for j in range(1, npts):
        yhat += wj * Y[j]
    pyy = var_obs + w0 * (Y[0] - yhat) ** 2
    for j in range(1, npts):
        pyy += wj * (Y[j] - yhat) ** 2
    # P_vy: X_0 - v = 0, so only the 2n spread points contribute.
    K = np.zeros(n)
    if ok:
        for i in range(n):
            s = 0.0
            for c in range(n):
                s += wj * L[i, c] * (Y[c + 1] - yhat) - wj * L[i, c] * (Y[c + 1 + n] - yhat)
            K[i] = s / pyy
    innov = r - yhat
    for i in range(n):
        kv[i] += K[i] * innov
    for i in range(n):
        for c in range(n):
            P[i, c] -= K[i] * K[c] * pyy


# ---------------------------------------------------------------------------------------
# Learning: SPEC.md A.2 steps 2 to 6.
@numba.njit(cache=True, inline="always")
def agent_learn(p, opts, agent, work, a, theta, r, s_idx, s_val, n_idx, n_val):
    """Update every learner with the outcome r of decision (a, theta) taken in state s."""
    WQ, wC, WA, s2q, kv, P, sc = agent
    L, Y = work[4], work[5]
    # Reward running averages and meta-parameters (Eq. 7 of the seed paper).
    if opts[O_NEED_M1] or opts[O_NEED_M2]:
        sc[S_R_SHORT] += (r - sc[S_R_SHORT]) / p[P_TAU1]
    if opts[O_NEED_M1]:
        sc[S_R_LONG] += (sc[S_R_SHORT] - sc[S_R_LONG]) / p[P_TAU2]
        sc[S_M1] += p[P_MU] * (sc[S_R_SHORT] - sc[S_R_LONG])
    if opts[O_NEED_M2]:
        sc[S_R_HAT] += (r - sc[S_R_HAT]) / p[P_TAU2]
        sc[S_M2] += p[P_MU] * (sc[S_R_SHORT] - sc[S_R_HAT])
    gamma = p[P_GAMMA]
    if opts[O_KALMAN]:
        ktd_update(kv, P, a, r, gamma, p[P_KAPPA], p[P_VAR_OBS], L, Y)
    # Q-learning (Eq. 1-2) and the running variance of its error.
    n_actions = WQ.shape[1]
    qmax = -np.inf
    for j in range(n_actions):
        q = _dot_col(n_idx, n_val, WQ, j)
        if q > qmax:
            qmax = q
    dq = r + gamma * qmax - _dot_col(s_idx, s_val, WQ, a)
    aq = p[P_ALPHA_Q]
    if opts[O_NEED_S2Q]:
        s2q[a] = (1.0 - aq) * s2q[a] + aq * dq * dq
    for k in range(s_idx.shape[0]):
        WQ[s_idx[k], a] += aq * dq * s_val[k]
    # Critic (Eq. 5).
    delta = r + gamma * _dot_vec(n_idx, n_val, wC) - _dot_vec(s_idx, s_val, wC)
    for k in range(s_idx.shape[0]):
        wC[s_idx[k]] += p[P_ALPHA_C] * delta * s_val[k]
    # Actor (Eq. 6): towards the executed parameter, scaled by delta (or CACLA's delta > 0).
    err = theta - _dot_col(s_idx, s_val, WA, a)
    if opts[O_CACLA]:
        if delta > 0.0:
            for k in range(s_idx.shape[0]):
                WA[s_idx[k], a] += p[P_ALPHA_A] * err * s_val[k]
    else:
        for k in range(s_idx.shape[0]):
            WA[s_idx[k], a] += p[P_ALPHA_A] * delta * err * s_val[k]
    sc[S_DELTA] = delta
    sc[S_DELTA_Q] = dq


# ---------------------------------------------------------------------------------------
# Deciding: SPEC.md A.2 step 7.
@numba.njit(cache=True, inline="always")
def agent_policy(p, opts, agent, work, s_idx, s_val):
    """Outputs in state s, the KTD prediction, beta and the softmax weights (returns their sum).

    The weights are left unnormalised: dividing underflowed terms would make subnormal
    numbers, on which arithmetic is slow; draws compare against u * total instead.
    """
    WQ, wC, WA, s2q, kv, P, sc = agent
    Q, ACT, vals, probs = work[0], work[1], work[2], work[3]
    n_actions = WQ.shape[1]
    for j in range(n_actions):
        Q[j] = _dot_col(s_idx, s_val, WQ, j)
        ACT[j] = _dot_col(s_idx, s_val, WA, j)
    sc[S_V] = _dot_vec(s_idx, s_val, wC)
    if opts[O_KALMAN]:
        grow = 1.0 + p[P_ETA]
        for i in range(n_actions):
            for j in range(n_actions):
                P[i, j] *= grow
    rule = opts[O_VALUES]
    b = p[P_BONUS]
    for j in range(n_actions):
        if rule == V_KALMAN_BONUS:
            vals[j] = kv[j] + b * P[j, j]
        elif rule == V_Q_SIGMA2:
            vals[j] = Q[j] + b * s2q[j]
        elif rule == V_KALMAN_UNCERTAINTY:
            vals[j] = P[j, j]
        else:
            vals[j] = Q[j]
    if opts[O_BETA] == B_META1:
        beta = max(0.0, sc[S_M1] + 2.0)
    elif opts[O_BETA] == B_META2:
        beta = max(0.0, sc[S_M2] + 2.0)
    else:
        beta = p[P_BETA]
    sc[S_BETA] = beta
    # Softmax (Eq. 3) as the original: exp(min(beta v, 700)), no shift.
    total = 0.0
    for j in range(n_actions):
        x = math.exp(min(beta * vals[j], LOGIT_CAP))
        probs[j] = x
        total += x
    if not (total > 0.0 and total < np.inf):
        # Every term under- or overflowed (the original would give NaN): shift by the max.
        vmax = -np.inf
        for j in range(n_actions):
            vmax = max(vmax, beta * vals[j])
        total = 0.0
        for j in range(n_actions):
            x = math.exp(beta * vals[j] - vmax)
            probs[j] = x
            total += x
    return total


@numba.njit(cache=True, inline="always")
def agent_sigma(p, opts, agent, a, sigma_max):
    """Exploration width for the chosen action a (SPEC.md A.3), floored at 0.1."""
    s2q, P, sc = agent[3], agent[5], agent[6]
    rule = opts[O_SIGMA]
    g = p[P_GAIN]
    if rule == S_FIXED:
        sigma = p[P_SIGMA]
    elif rule == S_KALMAN:
        sigma = sigma_max / (1.0 + SIGMOID_RATIO * math.exp(-g * P[a, a]))
    elif rule == S_SIGMA2Q:
        sigma = sigma_max / (1.0 + SIGMOID_RATIO * math.exp(-g * s2q[a]))
    elif rule == S_SIGMA2Q_META1:
        sigma = sigma_max / (1.0 + SIGMOID_RATIO * math.exp(-g * s2q[a])) + sigma_max / (
            1.0 + SIGMOID_RATIO * math.exp(g * sc[S_M1]))
    elif rule == S_META1:
        sigma = sigma_max / (1.0 + SIGMOID_RATIO * math.exp(g * sc[S_M1]))
    elif rule == S_META2:
        sigma = sigma_max / (1.0 + SIGMOID_RATIO * math.exp(g * sc[S_M2]))
    else:
        sigma = p[P_SIGMA]
    sigma = max(sigma, SIGMA_FLOOR)
    sc[S_SIGMA] = sigma
    return sigma


@numba.njit(cache=True, inline="always")
def draw_index(weights, total, u):
    """First index whose cumulative weight reaches u * total (the last positive one if
    rounding says none): the original's inverse-CDF draw."""
    c = 0.0
    n = weights.shape[0]
    target = u * total
    for j in range(n):
        c += weights[j]
        if c >= target:
            return j
    for j in range(n - 1, -1, -1):
        if weights[j] > 0.0:
            return j
    return n - 1


@numba.njit(cache=True, inline="always")
def draw_grid(center, sigma, u, pmin, step, n_grid, wbuf):
    """Grid point drawn from weights exp(-(x_i - center)^2 / (2 sigma^2)), normalised.

    The weights are built outwards from the grid point nearest the centre with the
    neighbour ratios of a Gaussian (three exponentials in all), and stop where they vanish
    (below 1e-20 of the peak). As the original, when every weight underflows to zero the
    draw is the last grid point.
    """
    j0 = int(round((center - pmin) / step))
    if j0 < 0:
        j0 = 0
    elif j0 > n_grid - 1:
        j0 = n_grid - 1
    d0 = pmin + j0 * step - center
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    peak = -d0 * d0 * inv2s2
    if peak < -700.0 and math.exp(peak) == 0.0:
        return n_grid - 1
    q2 = math.exp(-2.0 * step * step * inv2s2)
    wbuf[j0] = 1.0
    total = 1.0
    hi = j0
    if j0 < n_grid - 1:
        ratio = math.exp(-(2.0 * d0 * step + step * step) * inv2s2)
        w = 1.0
        for j in range(j0 + 1, n_grid):
            w *= ratio
            if w < _GRID_TINY:
                break
            wbuf[j] = w
            total += w
            hi = j
            ratio *= q2
    lo = j0
    if j0 > 0:
        ratio = math.exp((2.0 * d0 * step - step * step) * inv2s2)
        w = 1.0
        for j in range(j0 - 1, -1, -1):
            w *= ratio
            if w < _GRID_TINY:
                break
            wbuf[j] = w
            total += w
            lo = j
            ratio *= q2
    target = u * total
    c = 0.0
    for j in range(lo, hi + 1):
        c += wbuf[j]
        if c >= target:
            return j
    return hi


@numba.njit(cache=True)
def grid_logprob(center, sigma, x, pmin, step, n_grid):
    """Log-probability of grid value x, computed directly (41 exponentials), floored 1e-100."""
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    total = 0.0
    wx = 0.0
    jx = int(round((x - pmin) / step))
    for j in range(n_grid):
        d = pmin + j * step - center
        w = math.exp(-d * d * inv2s2)
        total += w
        if j == jx:
            wx = w
    if total == 0.0:
        pr = 1.0 if jx == n_grid - 1 else 0.0
    else:
        pr = wx / total
    return math.log(max(pr, PROB_FLOOR))


@numba.njit(cache=True, inline="always")
def draw_param(opts, rng, center, sigma, tv, n_grid, wbuf):
    """The executed parameter: on the grid, or Gaussian clipped to the range (Eq. 4)."""
    if opts[O_CONTINUOUS]:
        x = center + sigma * normal(rng, AGENT_STREAM)
        return min(max(x, tv[T_PMIN]), tv[T_PMAX])
    j = draw_grid(center, sigma, uniform(rng, AGENT_STREAM), tv[T_PMIN], tv[T_STEP], n_grid,
                  wbuf)
    return tv[T_PMIN] + j * tv[T_STEP]


@numba.njit(cache=True, inline="always")
def agent_decide(p, opts, agent, work, rng, s_idx, s_val, tv, n_grid, sigma_max):
    """Take the next decision (a, theta) in state s."""
    total = agent_policy(p, opts, agent, work, s_idx, s_val)
    a = draw_index(work[3], total, uniform(rng, AGENT_STREAM))
    sigma = agent_sigma(p, opts, agent, a, sigma_max)
    theta = draw_param(opts, rng, work[1][a], sigma, tv, n_grid, work[6])
    return a, theta


# ---------------------------------------------------------------------------------------
# The task side of one step.
@numba.njit(cache=True, inline="always")
def task_respond(opts, tv, yaws, rng, a, theta, a_star, mu_star, e, e_hat):
    """New engagement, new estimate, and the reward the agent receives."""
    h = reengagement(theta, mu_star, tv[T_WIDTH])
    e_new = engagement_step(e, a == a_star, h, tv[T_ETA1], tv[T_ETA2], tv[T_EMIN], tv[T_EMAX])
    if not opts[O_HEADPOSE]:
        return e_new, e_new, reward(e_new, e, tv[T_LAM], tv[T_EMIN], tv[T_EMAX])
    eh_new, r = headpose_respond(rng, tv, a, theta, a_star, mu_star, e_hat)
    return e_new, eh_new, r


# ---------------------------------------------------------------------------------------
# The batched loop.
TR_E, TR_EHAT, TR_R, TR_A, TR_THETA, TR_BETA, TR_SIGMA = range(7)
N_TRACE = 7


@numba.njit(cache=True, parallel=True)
def simulate_batch(params, run_ids, seed, opts, tv, yaws, a_star, mu_star, s_idx, s_val,
                   n_actions, sigma2q_init, out_e, out_r, trace):
    """R independent runs in lockstep of T steps; writes per-run means (and a trace if given).

    ``trace`` has shape (N_TRACE, R, T + 1) to record, or (N_TRACE, 0, 0) not to.
    """
    R = params.shape[0]
    T = a_star.shape[0]
    n_grid = int(round((tv[T_PMAX] - tv[T_PMIN]) / tv[T_STEP])) + 1
    sigma_max = SIGMA_MAX_FRACTION * (tv[T_PMAX] - tv[T_PMIN])
    n_features = 0
    for k in range(s_idx.shape[0]):
        n_features = max(n_features, s_idx[k] + 1)
    record = trace.shape[1] == R and R > 0
    for i in numba.prange(R):
        p = params[i]
        rng = np.empty(2, dtype=np.uint64)
        rng[0] = stream_key(seed, run_ids[i], np.uint64(0))
        rng[1] = stream_key(seed, run_ids[i], np.uint64(1))
        agent = new_agent(n_features, n_actions, sigma2q_init)
        work = new_work(n_actions, n_grid)
        sc = agent[6]
        e = tv[T_E0]
        e_hat = e
        a, theta = agent_decide(p, opts, agent, work, rng, s_idx, s_val, tv, n_grid, sigma_max)
        sum_e = e
        sum_r = 0.0
        if record:
            trace[TR_E, i, 0] = e
            trace[TR_EHAT, i, 0] = e_hat
            trace[TR_R, i, 0] = 0.0
            trace[TR_A, i, 0] = a + 1
            trace[TR_THETA, i, 0] = theta
            trace[TR_BETA, i, 0] = sc[S_BETA]
            trace[TR_SIGMA, i, 0] = sc[S_SIGMA]
        for t in range(T):
            e, e_hat, r = task_respond(opts, tv, yaws, rng, a, theta, a_star[t], mu_star[t],
                                       e, e_hat)
            sum_e += e
            sum_r += r
            agent_learn(p, opts, agent, work, a, theta, r, s_idx, s_val, s_idx, s_val)
            a, theta = agent_decide(p, opts, agent, work, rng, s_idx, s_val, tv, n_grid,
                                    sigma_max)
            if record:
                trace[TR_E, i, t + 1] = e
                trace[TR_EHAT, i, t + 1] = e_hat
                trace[TR_R, i, t + 1] = r
                trace[TR_A, i, t + 1] = a + 1
                trace[TR_THETA, i, t + 1] = theta
                trace[TR_BETA, i, t + 1] = sc[S_BETA]
                trace[TR_SIGMA, i, t + 1] = sc[S_SIGMA]
        out_e[i] = sum_e / (T + 1)
        out_r[i] = sum_r / (T + 1)


# ---------------------------------------------------------------------------------------
# Replay of a recorded interaction (model fitting): same learners, recorded decisions.
RP_Q, RP_ACT = 0, 6
RP_V, RP_DELTA = 12, 13
RP_PA = 14
RP_SIGMA, RP_R_SHORT, RP_R_MID, RP_META = 20, 21, 22, 23
RP_KV, RP_KCOV = 24, 30
RP_BETA, RP_R_HAT, RP_META2, RP_DELTA_Q = 36, 37, 38, 39
RP_S2Q = 40
RP_LL_A, RP_LL_P = 46, 47
N_REPLAY = 48


@numba.njit(cache=True)
def replay(p, opts, rec_a, rec_theta, rec_r, s_idx, s_val, tv, n_actions, sigma2q_init, out):
    """Drive the learners with recorded decisions and rewards; fill out[(T+1), N_REPLAY].

    Row t holds the state after learning from step t and the policy for the decision of
    row t + 1 (row 0: the initial policy). rec_a[t] (0-based) and rec_theta[t] are the
    decision executed at step t (t >= 1), rec_r[t] its reward.
    """
    T1 = rec_a.shape[0]
    n_grid = int(round((tv[T_PMAX] - tv[T_PMIN]) / tv[T_STEP])) + 1
    sigma_max = SIGMA_MAX_FRACTION * (tv[T_PMAX] - tv[T_PMIN])
    n_features = 0
    for k in range(s_idx.shape[0]):
        n_features = max(n_features, s_idx[k] + 1)
    agent = new_agent(n_features, n_actions, sigma2q_init)
    work = new_work(n_actions, n_grid)
    WQ, wC, WA, s2q, kv, P, sc = agent
    Q, ACT, probs = work[0], work[1], work[3]
    for t in range(T1):
        if t > 0:
            agent_learn(p, opts, agent, work, rec_a[t], rec_theta[t], rec_r[t], s_idx, s_val,
                        s_idx, s_val)
        total = agent_policy(p, opts, agent, work, s_idx, s_val)
        for j in range(n_actions):
            probs[j] /= total
        row = out[t]
        for j in range(n_actions):
            row[RP_Q + j] = Q[j]
            row[RP_ACT + j] = ACT[j]
            row[RP_PA + j] = probs[j]
            row[RP_KV + j] = kv[j]
            row[RP_KCOV + j] = P[j, j]
            row[RP_S2Q + j] = s2q[j]
        row[RP_V] = sc[S_V]
        row[RP_DELTA] = sc[S_DELTA]
        row[RP_R_SHORT] = sc[S_R_SHORT]
        row[RP_R_MID] = sc[S_R_LONG]
        row[RP_META] = sc[S_M1]
        row[RP_BETA] = sc[S_BETA]
        row[RP_R_HAT] = sc[S_R_HAT]
        row[RP_META2] = sc[S_M2]
        row[RP_DELTA_Q] = sc[S_DELTA_Q]
        if t + 1 < T1:
            a_next = rec_a[t + 1]
            sigma = agent_sigma(p, opts, agent, a_next, sigma_max)
            row[RP_SIGMA] = sigma
            row[RP_LL_A] = math.log(max(probs[a_next], PROB_FLOOR))
            x = rec_theta[t + 1]
            if opts[O_CONTINUOUS]:
                z = (x - ACT[a_next]) / sigma
                row[RP_LL_P] = -0.5 * z * z - math.log(sigma * math.sqrt(2.0 * math.pi))
            else:
                row[RP_LL_P] = grid_logprob(ACT[a_next], sigma, x, tv[T_PMIN], tv[T_STEP],
                                            n_grid)
        else:
            row[RP_SIGMA] = np.nan
            row[RP_LL_A] = np.nan
            row[RP_LL_P] = np.nan


@numba.njit(cache=True)
def drive_task(opts, tv, yaws, rec_a, rec_theta, a_star, mu_star, seed, run, e_out, r_out):
    """The task's answer to a recorded sequence of decisions (rec_*[t] executed at step t)."""
    rng = np.empty(2, dtype=np.uint64)
    rng[0] = stream_key(seed, run, np.uint64(0))
    rng[1] = stream_key(seed, run, np.uint64(1))
    e = tv[T_E0]
    e_hat = e
    e_out[0] = e
    r_out[0] = 0.0
    for t in range(1, rec_a.shape[0]):
        e, e_hat, r = task_respond(opts, tv, yaws, rng, rec_a[t], rec_theta[t], a_star[t - 1],
                                   mu_star[t - 1], e, e_hat)
        e_out[t] = e
        r_out[t] = r
