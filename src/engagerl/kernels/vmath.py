"""The exponential every float64 path of the kernel computes: :func:`vexp`.

The scalar step loop (:mod:`engagerl.kernels.scalar`), the online agent, the replay and the
lockstep blocks (:mod:`engagerl.kernels.lockstep`, :mod:`engagerl.kernels.lockstep.ktd`,
:mod:`engagerl.kernels.lockstep.bandits`) all take their exponentials from here, so a run gives
the same bits on every path: a path can be chosen for speed (one run alone, a block of
16) without changing a result. :func:`vexp` is plain arithmetic (no call into libm), which
the compiler inlines into a scalar loop and vectorises in a loop over lanes; it is within
2 units in the last place of libm's ``exp`` (tests/test_kernel_lockstep.py).
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

# The two float types the kernels compute in, with their LLVM types and the integer of
# their width.
_LLVM_FLOAT = {types.float64: ir.DoubleType(), types.float32: ir.FloatType()}
_BITS_FLOAT = {types.int64: types.float64, types.int32: types.float32}


@intrinsic
def _int_bits_as_float(typingctx, x):
    """The bits of an int64 (int32) read as a float64 (float32): a bit cast, no conversion."""
    ft = _BITS_FLOAT.get(x)
    if ft is None:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], _LLVM_FLOAT[ft])
    return ft(x), codegen


@intrinsic
def _fma(typingctx, a, b, c):
    """a * b + c rounded once, in float64 or float32 (all three of one type; llvm.fma: one
    instruction where the CPU has FMA, and it vectorises; the same bits in a vector lane as
    in a scalar one)."""
    if not (a == b == c and a in _LLVM_FLOAT):
        return None

    def codegen(context, builder, signature, args):
        d = _LLVM_FLOAT[a]
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)
    return a(a, a, a), codegen


_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # fdlibm's split of ln 2: n * hi is exact for |n| < 2^20
_LN2_LO = 1.90821492927058770002e-10
_SHIFTER = 6755399441055744.0  # 1.5 * 2^52: adding it rounds to an integer


@numba.njit(cache=True, inline="always", error_model="numpy")
def vexp(x: float) -> float:
    """exp(x), within 2 ulp of libm, from arithmetic only (so loops over it vectorise).

    x = k ln 2 + r with |r| <= ln 2 / 2 (Cody and Waite's two-part ln 2); exp(r) by its
    Taylor polynomial to degree 13 (truncation below 1e-17 relative), Horner's scheme in
    fused multiply-adds; times 2^k built from
    the exponent bits in two halves, so that gradual underflow and overflow to inf come out
    as in libm. NaN gives NaN.
    """
    x = min(max(x, -750.0), 710.0)
    kf = (x * _LOG2E + _SHIFTER) - _SHIFTER
    r = (x - kf * _LN2_HI) - kf * _LN2_LO
    p = 1.0 / 6227020800.0
    # (mypy reads an intrinsic's typing signature, which takes the typing context first.)
    p = _fma(p, r, 1.0 / 479001600.0)  # type: ignore[call-arg]
    p = _fma(p, r, 1.0 / 39916800.0)
    p = _fma(p, r, 1.0 / 3628800.0)
    p = _fma(p, r, 1.0 / 362880.0)
    p = _fma(p, r, 1.0 / 40320.0)
    p = _fma(p, r, 1.0 / 5040.0)
    p = _fma(p, r, 1.0 / 720.0)
    p = _fma(p, r, 1.0 / 120.0)
    p = _fma(p, r, 1.0 / 24.0)
    p = _fma(p, r, 1.0 / 6.0)
    p = _fma(p, r, 0.5)
    p = _fma(p, r, 1.0)
    p = _fma(p, r, 1.0)
    k = np.int64(kf)
    k1 = k >> 1
    k2 = k - k1
    s1: float = _int_bits_as_float((k1 + 1023) << 52)
    s2: float = _int_bits_as_float((k2 + 1023) << 52)
    return p * s1 * s2
