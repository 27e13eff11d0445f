"""The lockstep blocks' grid draw: the spread lanes drawn together (a generated, written-out
draw) or lane by lane with :func:`engagerl.kernels.grid.scan_grid`, in either precision.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.core import types
from numba.extending import overload

from engagerl.kernels.grid import (
    _LN_GRID_TINY,
    GRID_TINY,
    left_ratio,
    right_ratio,
    scan_grid,
    step_ratio,
)
from engagerl.kernels.lockstep.precision import _F32, vexp32
from engagerl.kernels.lockstep.rows import (
    R_C,
    R_CENTER,
    R_D0,
    R_J,
    R_LRAT,
    R_Q2,
    R_RAT,
    R_SIGMA,
    R_SLOW,
    R_W,
    ROW,
)
from engagerl.kernels.vmath import vexp

# ---------------------------------------------------------------------------------------
# The spread lanes' grid draw, all lanes at once.
SPREAD_GRID = 41
"""Largest grid (points) the all-lanes spread draw covers (the TCDS task's 41); larger grids
draw their spread lanes one at a time."""
SPREAD_MIN = 8
"""The spread draw takes a block's lanes together when at least this many are spread: it
costs about as much whatever their number (every column of a block of 16), where the
draw lane by lane costs about an eighth of that per spread lane (measured at sigma 20 on
the TCDS grid: 47 ns a lane together, about 100 ns alone)."""
_SPREAD_PAIRS = SPREAD_GRID // 2  # pairs of points per side: SPREAD_GRID - 1 points
# The spread draw's scratch: rows of 2 ROW columns. Per side, column v < ROW is lane v's
# right side and column ROW + v its left side ("side columns"); the per-lane rows use the
# first ROW columns.
(V_RAT, V_Q2, V_CAP, V_T, V_N, V_THR, V_CNT, G_J0, G_U, G_SLOW, G_OUT, G_TGT) = range(12)
V_S = 12
G_ROWS = V_S + 2 * _SPREAD_PAIRS + 1
GW = 2 * ROW
"""The spread draw's scratch: G_ROWS rows of GW columns, flat (G_ROWS * GW floats in the
block's precision): with the row length a constant and every loop of a constant length,
the compiler proves the rows apart, as for the block's own rows (``ROW``)."""


def _spread_source(pairs: int) -> str:
    """Source of the all-lanes spread draw: :func:`engagerl.kernels.grid.scan_grid` for every lane
    at once, each side of each lane a column of G, the side's weights written out point by
    point (``pairs`` pairs of points) so that the loop over the columns is the only loop
    and vectorises.

    Column by column the same numbers as scan_grid's side, in its order: the two chains of
    weights from the neighbour ratio, each pair's sum added to the sum before it, the sums
    ``S_k`` in rows V_S + k. Where scan_grid stops (the side's end, the first weight below
    ``tiny``), the point and every one after it are masked out instead (its sum is not
    taken, and it is not counted). Its bisections become counts of the sums on the near
    side of the target (the sums never decrease, so the count is the point the bisection
    finds: left, S_k <= sl - target; right, S_k < target - (sl + 1)); its branches become
    selects. Exact: scan_grid's draw in every case, NaN weights included
    (tests/test_float32.py).
    """
    lines = [
        "def spread_draw(G, tiny, last):",
        "    zero = tiny - tiny",
        "    one = tiny / tiny",
        "    for v in range(GW):",
        "        q2 = G[(V_Q2) * GW + v]",
        "        q4 = (q2 * q2) * (q2 * q2)",
        "        r = G[(V_RAT) * GW + v]",
        "        wa = r",
        "        wb = r * (r * q2)",
        "        pa = (r * r) * (q2 * (q2 * q2))",
        "        pb = pa * (q2 * q2)",
        "        cap = G[(V_CAP) * GW + v]",
        "        t = zero",
        "        n = zero",
        "        on = one",
        "        k = zero",
    ]
    for i in range(pairs):
        lines += [
            "        oka = (on != zero) & (k < cap) & (not (wa < tiny))",
            "        okb = oka & (k + one < cap) & (not (wb < tiny))",
            "        odd = t + wa",
            "        even = t + (wa + wb)",
            f"        G[(V_S + {2 * i + 1}) * GW + v] = odd",
            f"        G[(V_S + {2 * i + 2}) * GW + v] = even",
            "        t = even if okb else (odd if oka else t)",
            "        n += (one if oka else zero) + (one if okb else zero)",
            "        on = one if okb else zero",
        ]
        if i < pairs - 1:
            lines += ["        wa *= pa", "        wb *= pb", "        pa *= q4",
                      "        pb *= q4", "        k += one + one"]
    lines += [
        "        G[(V_T) * GW + v] = t",
        "        G[(V_N) * GW + v] = n",
        "    for ln in range(ROW):",
        "        sl = G[(V_T) * GW + ROW + ln]",
        "        target = G[(G_U) * GW + ln] * ((sl + one) + G[(V_T) * GW + ln])",
        "        G[(G_TGT) * GW + ln] = target",
        "        G[(V_THR) * GW + ln] = target - (sl + one)",
        "        G[(V_THR) * GW + ROW + ln] = sl - target",
        "    for v in range(GW):",
        "        thr = G[(V_THR) * GW + v]",
        "        n = G[(V_N) * GW + v]",
        "        left = v >= ROW",
        "        c = zero",
        "        k = one",
    ]
    for i in range(1, 2 * pairs + 1):
        lines += [
            f"        s = G[(V_S + {i}) * GW + v]",
            "        c += one if (k <= n) & (((s <= thr) & left) | ((s < thr) & (not left))) "
            "else zero",
        ]
        if i < 2 * pairs:
            lines.append("        k += one")
    lines += [
        "        G[(V_CNT) * GW + v] = c",
        "    for ln in range(ROW):",
        "        sl = G[(V_T) * GW + ROW + ln]",
        "        nl = G[(V_N) * GW + ROW + ln]",
        "        nr = G[(V_N) * GW + ln]",
        "        j0 = G[(G_J0) * GW + ln]",
        "        target = G[(G_TGT) * GW + ln]",
        "        j = j0 + min(G[(V_CNT) * GW + ln] + one, nr)",
        "        j = j0 if target <= sl + one else j",
        "        jl = j0 - one - min(G[(V_CNT) * GW + ROW + ln], nl - one)",
        "        j = jl if (target <= sl) & (nl > zero) else j",
        "        j = last if target != target else j",
        "        G[(G_OUT) * GW + ln] = j if G[(G_SLOW) * GW + ln] != zero else j0",
    ]
    return "\n".join(lines) + "\n"


def _make_spread_draw(pairs: int):
    names = {k: v for k, v in globals().items() if k.startswith(("V_", "G_"))}
    names["ROW"] = ROW
    names["GW"] = GW
    exec(compile(_spread_source(pairs), f"<engagerl.kernels.lockstep spread draw, {pairs} pairs>",
                 "exec"), names)
    # A function of its own, not inlined into the block loop, whose compilation it slows.
    # (Generated code has no source file to cache by; the callers' caches hold it.)
    return numba.njit(error_model="numpy")(names["spread_draw"])


_spread_draw = _make_spread_draw(_SPREAD_PAIRS)
"""spread_draw(G, tiny, last): the grid index of every lane into G[G_OUT] (as a float),
from each side column's ratio V_RAT (the right neighbour's for lane v, the left one's for
ROW + v), q2 V_Q2 and number of points V_CAP, the nearest point G_J0 and the uniform
G_U; a lane whose G_SLOW is 0 keeps G_J0. ``tiny`` GRID_TINY and ``last`` n_grid - 1 in
the precision of G. Covers grids of up to SPREAD_GRID points."""


@numba.njit(cache=True, inline="always", error_model="numpy")
def spread_lanes(Z, u, G, L, r_j, r_right, r_left, r_q2, r_slow, tiny, last):
    """A block's spread lanes drawn all at once by :func:`_spread_draw`, for any layout of
    the block's rows: lane ln's nearest point Z[r_j, ln] (where its draw goes), its
    neighbour ratios Z[r_right, ln] and Z[r_left, ln], its q2 Z[r_q2, ln], whether it is
    spread Z[r_slow, ln] (a lane that is not keeps its nearest point) and its uniform u[ln].
    The inputs are copied into G (G_ROWS * GW floats, a separate array so that the draw's
    loops read and write one array's fixed rows), the draws back into Z.
    ``tiny`` and ``last`` (n_grid - 1) are in the precision of Z."""
    for ln in range(L):
        j0 = Z[r_j, ln]
        G[V_RAT * GW + ln] = Z[r_right, ln]
        G[V_RAT * GW + ROW + ln] = Z[r_left, ln]
        G[V_Q2 * GW + ln] = Z[r_q2, ln]
        G[V_Q2 * GW + ROW + ln] = Z[r_q2, ln]
        G[V_CAP * GW + ln] = last - j0
        G[V_CAP * GW + ROW + ln] = j0
        G[G_J0 * GW + ln] = j0
        G[G_U * GW + ln] = u[ln]
        G[G_SLOW * GW + ln] = Z[r_slow, ln]
    _spread_draw(G, tiny, last)
    for ln in range(L):
        Z[r_j, ln] = G[G_OUT * GW + ln]


@numba.njit(cache=True, inline="always", error_model="numpy")
def _draw_grid_block(Z, u, buf, G, L, pmin, step, n_grid):
    """grid.draw_grid for every lane: the grid index into Z[R_J] (as a float).

    Lane by lane the same operations as the scalar draw. Its tests and exponentials are
    taken for all lanes at once (vectorised); the common case (both neighbours of the
    nearest point negligible) needs nothing more, and the rare ones (every weight zero, or
    the right neighbour's ratio zero) are taken lane by lane. A lane whose
    neighbours carry weight then builds its weights from the neighbour ratios and finds the
    first cumulative weight reaching u (``grid.scan_grid``, lane by lane: the lanes'
    weights span different grid points), or, where at least SPREAD_MIN lanes do and the
    grid has at most SPREAD_GRID points, every lane at once with the same numbers
    (:func:`spread_lanes`). ``buf`` (n_grid) and ``G`` (G_ROWS * GW) are scratch space.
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
        deep = peak < -700.0  # (then exp(peak) may underflow to 0: every weight is 0)
        fast = (step * step - 2.0 * abs(d0) * step) * inv2s2 > _LN_GRID_TINY
        Z[R_J, ln] = jj
        Z[R_SLOW, ln] = 0.0 if fast else 1.0
        Z[R_W, ln] = inv2s2
        Z[R_D0, ln] = d0
        Z[R_C, ln] = peak
        n_slow += 0 if fast else 1
        n_deep += 1 if deep else 0
    if n_deep > 0:  # rare: the lanes whose every weight underflows draw the last point
        for ln in range(L):
            peak = Z[R_C, ln]
            if peak < -700.0 and vexp(peak) == 0.0:
                Z[R_J, ln] = n_grid - 1.0
                n_slow -= 1 if Z[R_SLOW, ln] != 0.0 else 0
                Z[R_SLOW, ln] = 0.0
    if n_slow == 0:
        return
    for ln in range(L):
        Z[R_RAT, ln] = right_ratio(Z[R_D0, ln], step, Z[R_W, ln])
        Z[R_Q2, ln] = step_ratio(step, Z[R_W, ln])
    if n_grid <= SPREAD_GRID and n_slow >= SPREAD_MIN:
        for ln in range(L):
            Z[R_LRAT, ln] = left_ratio(Z[R_RAT, ln], Z[R_Q2, ln], Z[R_D0, ln], step, Z[R_W, ln])
        spread_lanes(Z, u, G, L, R_J, R_RAT, R_LRAT, R_Q2, R_SLOW, GRID_TINY,
                     float(n_grid - 1))
        return
    for ln in range(L):
        if Z[R_SLOW, ln] != 0.0:
            right = Z[R_RAT, ln]
            q2 = Z[R_Q2, ln]
            left = left_ratio(right, q2, Z[R_D0, ln], step, Z[R_W, ln])
            Z[R_J, ln] = scan_grid(buf, 0, int(Z[R_J, ln]), right, left, q2, u[ln], n_grid,
                                   GRID_TINY)


_GRID_TINY_32 = _F32(GRID_TINY)
_LN_GRID_TINY_32 = _F32(_LN_GRID_TINY)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _draw_grid_block32(Z, u, buf, G, L, pmin, step, n_grid):
    """:func:`_draw_grid_block` in float32 (Z, u, buf, G, pmin and step float32).

    The same steps, with two differences. The test for "every weight underflows" keeps
    float64's threshold (the nearest point's log-weight below about -745, taken with
    :func:`vexp` in float64), so that float32's earlier underflow (-104) does not send a
    lane to the last point where float64 would draw the nearest one. The left neighbour's
    ratio is always its own exponential (float64 divides q2 by the right one's, which in
    float32 could be a quotient of subnormals).
    """
    zero = _F32(0.0)
    one = _F32(1.0)
    two = _F32(2.0)
    half = _F32(0.5)
    last = _F32(n_grid - 1)
    n_slow = 0
    n_deep = 0
    for ln in range(L):
        center = Z[R_CENTER, ln]
        sg = Z[R_SIGMA, ln]
        jj = _F32(math.floor((center - pmin) / step + half))
        jj = min(max(jj, zero), last)
        d0 = pmin + jj * step - center
        inv2s2 = one / (two * sg * sg)
        peak = -d0 * d0 * inv2s2
        deep = peak < _F32(-700.0)
        fast = (step * step - two * abs(d0) * step) * inv2s2 > _LN_GRID_TINY_32
        Z[R_J, ln] = jj
        Z[R_SLOW, ln] = zero if fast else one
        Z[R_W, ln] = inv2s2
        Z[R_D0, ln] = d0
        Z[R_C, ln] = peak
        n_slow += 0 if fast else 1
        n_deep += 1 if deep else 0
    if n_deep > 0:  # rare: the lanes whose every weight underflows (in float64) draw the last
        for ln in range(L):
            peak = Z[R_C, ln]
            if peak < _F32(-700.0) and vexp(np.float64(peak)) == 0.0:
                Z[R_J, ln] = last
                n_slow -= 1 if Z[R_SLOW, ln] != zero else 0
                Z[R_SLOW, ln] = zero
    if n_slow == 0:
        return
    for ln in range(L):
        d0 = Z[R_D0, ln]
        inv2s2 = Z[R_W, ln]
        Z[R_RAT, ln] = vexp32(-(two * d0 * step + step * step) * inv2s2)  # w[j0+1] / w[j0]
        Z[R_LRAT, ln] = vexp32((two * d0 * step - step * step) * inv2s2)  # w[j0-1] / w[j0]
        Z[R_Q2, ln] = vexp32(-two * step * step * inv2s2)
    if n_grid <= SPREAD_GRID and n_slow >= SPREAD_MIN:
        spread_lanes(Z, u, G, L, R_J, R_RAT, R_LRAT, R_Q2, R_SLOW, _GRID_TINY_32, last)
        return
    for ln in range(L):
        if Z[R_SLOW, ln] != zero:
            Z[R_J, ln] = scan_grid(buf, 0, int(Z[R_J, ln]), Z[R_RAT, ln], Z[R_LRAT, ln],
                                   Z[R_Q2, ln], u[ln], n_grid, _GRID_TINY_32)


def _draw_grid(Z, u, buf, G, L, pmin, step, n_grid):  # pragma: no cover - typed by its overload
    raise NotImplementedError


@overload(_draw_grid, inline="always")
def _draw_grid_by_type(Z, u, buf, G, L, pmin, step, n_grid):
    """The grid draw in the precision of Z."""
    if Z.dtype == types.float32:
        return lambda Z, u, buf, G, L, pmin, step, n_grid: _draw_grid_block32(
            Z, u, buf, G, L, pmin, step, n_grid)
    return lambda Z, u, buf, G, L, pmin, step, n_grid: _draw_grid_block(
        Z, u, buf, G, L, pmin, step, n_grid)
