"""KTD-Q, the Kalman temporal-difference learner of the Kalman models (Geist, Pietquin &
Fricout 2009, deterministic case; docs/model.md#ktd-q): one update of one run's action
values and their covariance.
"""

from __future__ import annotations

import math

import numba
import numpy as np


# ---------------------------------------------------------------------------------------
# KTD-Q (Geist, Pietquin & Fricout 2009), deterministic case; docs/model.md#ktd-q.
@numba.njit(cache=True, inline="always")
def ktd_update(vec, kv, P, L, Y, n, a, r, gamma, kappa, var_obs):
    """Sigma-point update of the action values vec[kv:] and their covariance vec[P:]."""
    # Lower Cholesky factor of (n + kappa) P; on failure only the mean point is used.
    scale = n + kappa
    ok = True
    for j in range(n):
        s = scale * vec[P + j * n + j]
        for k in range(j):
            s -= vec[L + j * n + k] ** 2
        if not s > 0.0:
            ok = False
            break
        d = math.sqrt(s)
        vec[L + j * n + j] = d
        for i in range(j + 1, n):
            t = scale * vec[P + i * n + j]
            for k in range(j):
                t -= vec[L + i * n + k] * vec[L + j * n + k]
            vec[L + i * n + j] = t / d
    w0 = kappa / (n + kappa)
    wj = 1.0 / (2.0 * n + kappa)  # the original's weight (not 1 / (2 (n + kappa)))
    npts = 2 * n + 1 if ok else 1
    # y_j = X_j[a] - gamma max(X_j); X_0 = v, X_j = v + L[:, j], X_{j+n} = v - L[:, j].
    xmax = -np.inf
    for i in range(n):
        if vec[kv + i] > xmax:
            xmax = vec[kv + i]
    vec[Y] = vec[kv + a] - gamma * xmax
    for j in range(1, npts):
        col = j - 1 if j <= n else j - 1 - n
        sign = 1.0 if j <= n else -1.0
        xmax = -np.inf
        for i in range(n):
            x = vec[kv + i] + sign * vec[L + i * n + col]
            if x > xmax:
                xmax = x
        vec[Y + j] = (vec[kv + a] + sign * vec[L + a * n + col]) - gamma * xmax
    yhat = w0 * vec[Y]
    for j in range(1, npts):
        yhat += wj * vec[Y + j]
    pyy = var_obs + w0 * (vec[Y] - yhat) ** 2
    for j in range(1, npts):
        pyy += wj * (vec[Y + j] - yhat) ** 2
    innov = r - yhat
    if ok:  # P_vy: X_0 - v = 0, so only the 2n spread points contribute.
        K = Y + 2 * n + 1
        for i in range(n):
            s = 0.0
            for c in range(n):
                li = vec[L + i * n + c]
                s += wj * li * (vec[Y + c + 1] - yhat) - wj * li * (vec[Y + c + 1 + n] - yhat)
            vec[K + i] = s / pyy
        for i in range(n):
            vec[kv + i] += vec[K + i] * innov
        for i in range(n):
            for c in range(n):
                vec[P + i * n + c] -= vec[K + i] * vec[K + c] * pyy
