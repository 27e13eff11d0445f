"""float32 for the lockstep blocks (``precision="float32"``): the helpers that differ by
precision, each picked by the type of its arguments, so that one block loop body serves
float64 and float32.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.core import types
from numba.extending import overload

from engagerl.kernels.lockstep.rows import R_SUMR, ROW
from engagerl.kernels.rng import to_unit
from engagerl.kernels.rules import SIGMOID_RATIO
from engagerl.kernels.rules import sigmoid_width as vsigmoid_width
from engagerl.kernels.vmath import _fma, _int_bits_as_float, vexp
from engagerl.task import reward

# ---------------------------------------------------------------------------------------
# float32 (``precision="float32"``): the same block loop with every lane quantity a float32,
# twice the lanes to a vector register. The helpers below are chosen by the type of their
# arguments (numba.extending.overload), so that one loop body serves both precisions: with
# float64 arguments each is the float64 function above, unchanged.
_F32 = np.float32
_LOG2E_32 = _F32(1.4426950408889634)
_LN2_HI_32 = _F32(0.693145751953125)  # 15 significant bits: n * hi is exact for |n| < 2^9
_LN2_LO_32 = _F32(math.log(2.0) - 0.693145751953125)
_SHIFTER_32 = _F32(12582912.0)  # 1.5 * 2^23: adding it rounds to an integer
_EXP_LO_32 = _F32(-104.0)  # below -103.98 exp rounds to 0 in float32
_EXP_HI_32 = _F32(89.0)  # above 88.73 it overflows to inf
_TAYLOR_32 = tuple(_F32(1.0 / math.factorial(n)) for n in range(8))
_UNIT_24 = _F32(2.0 ** -24)


@numba.njit(cache=True, inline="always", error_model="numpy")
def vexp32(x):
    """exp(x) of a float32, in float32 arithmetic only (so loops over it vectorise), within
    a few float32 ulp of the exact value.

    As :func:`vexp`: x = k ln 2 + r with |r| <= ln 2 / 2 (ln 2 in two float32 parts), exp(r)
    by its Taylor polynomial to degree 7 (truncation below 6e-9 relative, a tenth of a
    float32 ulp) in fused multiply-adds, times 2^k built from the exponent bits in two
    halves (gradual underflow and overflow to inf as in libm's expf). NaN gives NaN.
    """
    x = min(max(x, _EXP_LO_32), _EXP_HI_32)
    kf = (x * _LOG2E_32 + _SHIFTER_32) - _SHIFTER_32
    r = (x - kf * _LN2_HI_32) - kf * _LN2_LO_32
    c = _TAYLOR_32
    p = _fma(c[7], r, c[6])
    p = _fma(p, r, c[5])
    p = _fma(p, r, c[4])
    p = _fma(p, r, c[3])
    p = _fma(p, r, c[2])
    p = _fma(p, r, c[1])
    p = _fma(p, r, c[0])
    k = np.int32(kf)
    k1 = k >> np.int32(1)
    k2 = k - k1
    # (numba widens int32 arithmetic to int64: the exponent fields as int32 again)
    s1 = _int_bits_as_float(np.int32((k1 + np.int32(127)) << np.int32(23)))
    s2 = _int_bits_as_float(np.int32((k2 + np.int32(127)) << np.int32(23)))
    return p * s1 * s2


def _fexp(x):  # pragma: no cover - typed by its overload only
    raise NotImplementedError


@overload(_fexp, inline="always")
def _fexp_by_type(x):
    """exp in the precision of x: :func:`vexp32` for a float32, :func:`vexp` otherwise."""
    if x == types.float32:
        return lambda x: vexp32(x)
    return lambda x: vexp(x)


def _sigmoid_width(sigma_max, x):  # pragma: no cover - typed by its overload only
    raise NotImplementedError


@overload(_sigmoid_width, inline="always")
def _sigmoid_width_by_type(sigma_max, x):
    """:func:`vsigmoid_width` in the precision of x."""
    if x == types.float32:
        one = _F32(1.0)
        ratio = _F32(SIGMOID_RATIO)
        return lambda sigma_max, x: sigma_max / (one + ratio * vexp32(x))
    return lambda sigma_max, x: vsigmoid_width(sigma_max, x)


def _reward(e, e_prev, lam, e_min, e_max):  # pragma: no cover - typed by its overload only
    raise NotImplementedError


@overload(_reward, inline="always")
def _reward_by_type(e, e_prev, lam, e_min, e_max):
    """task.reward in the precision of e."""
    if e == types.float32:
        half_ = _F32(0.5)
        one = _F32(1.0)
        two = _F32(2.0)

        def reward32(e, e_prev, lam, e_min, e_max):
            half = half_ * (e_max - e_min)
            centre = e_min + half
            return (one - lam) * (e - centre) / half + lam * two * (e - e_prev)
        return reward32
    return lambda e, e_prev, lam, e_min, e_max: reward(e, e_prev, lam, e_min, e_max)


def _unit(ft, z):  # pragma: no cover - typed by its overload only
    raise NotImplementedError


@overload(_unit, inline="always")
def _unit_by_type(ft, z):
    """A uniform in [0, 1) of type ``ft`` from the 64 bits z: rng.to_unit's 53 bits for
    float64; for float32 the top 24 bits times 2^-24 (exact, at most 1 - 2^-24: a float64
    uniform rounded to float32 would reach 1.0)."""
    if ft.instance_type == types.float32:
        return lambda ft, z: _F32(np.int64(z >> np.uint64(40))) * _UNIT_24
    return lambda ft, z: to_unit(z)


def _shifts(ft):  # pragma: no cover - typed by its overload only
    raise NotImplementedError


@overload(_shifts, inline="always")
def _shifts_by_type(ft):
    """Whether the softmax of this precision subtracts the largest (capped) logit before its
    exponentials. float64 does not (Eq. 3 as the original, LOGIT_CAP keeping each term
    finite); float32 does, since its exponential overflows past 88.7 and loses precision
    below -87 (subnormals): the probabilities are the same as float64's unshifted ones
    (each logit capped at LOGIT_CAP as there), up to rounding."""
    if ft.instance_type == types.float32:
        return lambda ft: True
    return lambda ft: False


def _sums(Z):  # pragma: no cover - typed by its overload only
    raise NotImplementedError


@overload(_sums, inline="always")
def _sums_by_type(Z):
    """The float64 rows (R_SUME, R_SUMR) a block sums its runs' engagement and reward in:
    Z itself for float64, a small float64 array beside a float32 Z."""
    if Z.dtype == types.float32:
        return lambda Z: np.zeros((R_SUMR + 1, ROW))
    return lambda Z: Z
