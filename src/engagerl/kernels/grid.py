"""The parameter's draw on the task's grid (Eq. 4 of the seed paper on a grid;
docs/model.md#parameter-sampling): the Gaussian's weights at the grid points about the
actor's output, drawn by inverse CDF.

:func:`scan_grid` is the one draw every path uses (the scalar loop, and the lockstep blocks
lane by lane); its neighbour ratios are :func:`right_ratio`, :func:`step_ratio` and
:func:`left_ratio`. :func:`grid_logprob` is the probability of a recorded parameter.
"""

from __future__ import annotations

import math

import numba

from engagerl.kernels.rules import PROB_FLOOR
from engagerl.kernels.vmath import vexp

GRID_TINY = 1e-20  # relative weight below which a grid point is left out of a draw
_LN_GRID_TINY = -math.log(GRID_TINY)


# ---------------------------------------------------------------------------------------
# Draws.
@numba.njit(cache=True, inline="always")
def draw_grid(vec, off, center, sigma, u, pmin, step, n_grid):
    """Index of the grid point drawn from weights exp(-(x_i - center)^2 / (2 sigma^2)).

    The original's inverse-CDF draw: the first point whose cumulative (normalised) weight
    reaches u. The weights are built outwards from the point nearest the centre with the
    neighbour ratios of a Gaussian (two exponentials in all) and stop where they fall below
    1e-20 of the peak (:func:`scan_grid`, which every path shares); when every weight
    underflows to zero the draw is the last point, as in the original.
    ``vec[off:off + n_grid]`` is scratch space.
    """
    j0 = int(math.floor((center - pmin) / step + 0.5))
    if j0 < 0:
        j0 = 0
    elif j0 > n_grid - 1:
        j0 = n_grid - 1
    d0 = pmin + j0 * step - center
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    peak = -d0 * d0 * inv2s2
    if peak < -700.0 and vexp(peak) == 0.0:
        return n_grid - 1
    # Both neighbours negligible (the common case once sigma is at its floor): no exp needed.
    if (step * step - 2.0 * abs(d0) * step) * inv2s2 > _LN_GRID_TINY:
        return j0
    right = right_ratio(d0, step, inv2s2)
    q2 = step_ratio(step, inv2s2)
    left = left_ratio(right, q2, d0, step, inv2s2)
    return scan_grid(vec, off, j0, right, left, q2, u, n_grid, GRID_TINY)


# The Gaussian's neighbour ratios on the grid, relative to the nearest point j0 (offset d0 =
# x_j0 - centre, inv2s2 = 1 / (2 sigma^2)); every float64 path's draw takes them from here.
@numba.njit(cache=True, inline="always")
def right_ratio(d0, step, inv2s2):
    """w[j0+1] / w[j0]."""
    return vexp(-(2.0 * d0 * step + step * step) * inv2s2)


@numba.njit(cache=True, inline="always")
def step_ratio(step, inv2s2):
    """q2: by how much each further step outwards shrinks the neighbour ratio."""
    return vexp(-2.0 * step * step * inv2s2)


@numba.njit(cache=True, inline="always")
def left_ratio(right, q2, d0, step, inv2s2):
    """w[j0-1] / w[j0]: q2 / right, or its own exponential where right underflowed."""
    return q2 / right if right > 0.0 else vexp((2.0 * d0 * step - step * step) * inv2s2)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _side_sums(buf, at, side, n, ratio, q2, tiny):
    """One side of the nearest point j0 (``side`` +1: right, -1: left): its weights outwards,
    w_k = w_(k-1) ratio q2^(k-1) (w_0 = 1), until the first below ``tiny`` or n of them;
    ``buf[at + side k]`` = the sum of the first k. Two points a step, each from the one two
    before (w_(k+2) = w_k ratio^2 q2^(2k+1)), so that the multiplications form two chains,
    and the pair's sum added to the sum before it (S_(k+2) = S_k + (w_(k+1) + w_(k+2)),
    S_(k+1) = S_k + w_(k+1) beside it), so that the additions form a chain half as long;
    the sums still never decrease. Returns (the count, their sum). In the type of its
    arguments (float64 or float32)."""
    q4 = (q2 * q2) * (q2 * q2)
    wa = ratio  # w_1
    wb = ratio * (ratio * q2)  # w_2
    pa = (ratio * ratio) * (q2 * (q2 * q2))  # w_3 / w_1
    pb = pa * (q2 * q2)  # w_4 / w_2
    total = tiny - tiny
    k = 0
    while k < n:
        if wa < tiny:
            break
        odd = total + wa
        buf[at + side * (k + 1)] = odd
        if k + 1 >= n or wb < tiny:
            return k + 1, odd
        total += wa + wb
        k += 2
        buf[at + side * k] = total
        wa *= pa
        wb *= pb
        pa *= q4
        pb *= q4
    return k, total


@numba.njit(cache=True, inline="always", error_model="numpy")
def scan_grid(buf, off, j0, right, left, q2, u, n_grid, tiny):
    """The grid draw after its exponentials, on every path and in both precisions: the first
    grid point whose cumulative weight (in grid order, normalised) reaches u.

    The weights (relative to w[j0] = 1) run outwards from j0 with the neighbour ratios
    ``right`` and ``left``, each step times q2, until the first below ``tiny`` on each side
    (:func:`_side_sums`). Each side's sums outwards are kept in ``buf[off + j0 +- k]`` (the
    n_grid slots from ``off``), and the point is found by bisecting them: a few steps,
    where a scan from the left end takes one a point (41 for sigma near its largest). All
    numbers are in the type of the arguments (float64 or float32; ``tiny`` GRID_TINY in it).
    NaN weights (from a NaN width, as a diverging meta-learner gives) draw the last point,
    as a scan that never reaches u does.
    """
    one = tiny / tiny
    at = off + j0  # (the bisections read the sums of 1 or more points, never buf[at])
    nl, sl = _side_sums(buf, at, -1, j0, left, q2, tiny)
    nr, sr = _side_sums(buf, at, 1, n_grid - 1 - j0, right, q2, tiny)
    target = u * ((sl + one) + sr)
    if target != target:  # NaN weights (a NaN width or centre): no point reaches it
        return n_grid - 1
    if target <= sl and nl > 0:
        # left of j0: the point j0 - k whose weights from the left end to it first reach
        # the target, i.e. the largest m = k - 1 with (left sum up to m) <= sl - target
        x = sl - target
        m = 0
        n = nl
        while n > 1:
            half = n >> 1
            m = m + half if buf[at - m - half] <= x else m
            n -= half
        return j0 - m - 1
    if target <= sl + one:
        return j0
    # right of j0: the smallest k with (right sum up to k) >= target - (sl + 1), else the last
    y = target - (sl + one)
    m = 0
    n = nr + 1
    while n > 1:
        half = n >> 1
        m = m + half if buf[at + m + half] < y else m
        n -= half
    return j0 + min(m + 1, nr)


@numba.njit(cache=True)
def grid_logprob(center, sigma, x, pmin, step, n_grid):
    """Log-probability of grid value x under the draw, computed directly, floored at 1e-100."""
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    total = 0.0
    wx = 0.0
    jx = int(math.floor((x - pmin) / step + 0.5))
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
