"""Counter-based random streams, one per (seed, run, stream), usable inside Numba kernels.

Each stream is SplitMix64 (Steele, Lea & Flood 2014): the k-th output is ``mix(key + k * G)``
with G the golden-ratio increment, so a run's numbers depend only on its key, never on how
many other runs share the batch, the chunk or the worker. The key of a stream is a hash of
the user's seed, the run's global index and the stream's number. Stream 0 is the agent's
noise (action and parameter draws), stream 1 the simulated person's (head-pose samples).
"""

from __future__ import annotations

import math

import numba
import numpy as np

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV53 = 1.0 / 9007199254740992.0  # 2^-53

AGENT_STREAM = 0
HUMAN_STREAM = 1


@numba.njit(cache=True, inline="always")
def mix64(z: np.uint64) -> np.uint64:
    """The SplitMix64 finaliser (a bijection on 64-bit words)."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@numba.njit(cache=True)
def stream_key(seed: np.uint64, run: np.uint64, stream: np.uint64) -> np.uint64:
    """Key of one stream: a hash of (seed, run, stream)."""
    k = mix64(np.uint64(seed) + GOLDEN)
    k = mix64(k ^ np.uint64(run))
    return mix64(k + (np.uint64(stream) + np.uint64(1)) * GOLDEN)


@numba.njit(cache=True, inline="always")
def to_unit(z: np.uint64) -> float:
    """A 64-bit word as a number uniform on the open interval (0, 1) (53 bits)."""
    return (float(z >> _S11) + 0.5) * _INV53


@numba.njit(cache=True, inline="always")
def uniform(state: np.ndarray, k: int) -> float:
    """Next number of stream k, uniform on the open interval (0, 1)."""
    state[k] += GOLDEN
    return to_unit(mix64(state[k]))


@numba.njit(cache=True, inline="always")
def normal(state: np.ndarray, k: int) -> float:
    """A standard normal number (Box-Muller; one of the pair is used)."""
    u1 = uniform(state, k)
    u2 = uniform(state, k)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


# The ziggurat of Marsaglia & Tsang (2000) for the standard normal, 256 layers of equal area
# V: X[0] = V / f(R) is the base strip's notional width, X[1] = R the tail's start, and each
# next edge solves X[i+1] f-area equation; F = f(X) with f(x) = exp(-x^2 / 2).
ZIG_LAYERS = 256
ZIG_R = 3.6541528853610088
ZIG_V = 0.00492867323399


def _ziggurat_tables() -> tuple[np.ndarray, np.ndarray]:
    x = np.empty(ZIG_LAYERS + 1)
    f = math.exp(-0.5 * ZIG_R * ZIG_R)
    x[0] = ZIG_V / f
    x[1] = ZIG_R
    for i in range(1, ZIG_LAYERS - 1):
        x[i + 1] = math.sqrt(-2.0 * math.log(ZIG_V / x[i] + math.exp(-0.5 * x[i] * x[i])))
    x[ZIG_LAYERS] = 0.0
    return x, np.exp(-0.5 * x * x)


ZIG_X, ZIG_F = _ziggurat_tables()
_MASK8 = np.uint64(0xFF)
_S8 = np.uint64(8)
_ONE = np.uint64(1)


@numba.njit(cache=True, inline="always")
def zig_normal(key: np.uint64) -> tuple[float, np.uint64]:
    """A standard normal number from the stream at `key` (ziggurat), and the stream's new key.

    One word per number in 98.8 % of cases: its low 8 bits pick the layer, bit 8 the sign,
    the top 53 bits the position in the layer. The rest fall in a layer's wedge or in the
    tail beyond R and draw more words (Marsaglia & Tsang's tail method).
    """
    xs = ZIG_X
    fs = ZIG_F
    while True:
        key += GOLDEN
        w = mix64(key)
        i = int(w & _MASK8)
        neg = ((w >> _S8) & _ONE) != 0
        x = float(w >> _S11) * _INV53 * xs[i]
        if x < xs[i + 1]:
            return (-x if neg else x), key
        if i == 0:  # the tail beyond R
            while True:
                key += GOLDEN
                xx = -math.log(to_unit(mix64(key))) / ZIG_R
                key += GOLDEN
                yy = -math.log(to_unit(mix64(key)))
                if yy + yy > xx * xx:
                    x = ZIG_R + xx
                    return (-x if neg else x), key
        key += GOLDEN
        y = fs[i + 1] + to_unit(mix64(key)) * (fs[i] - fs[i + 1])
        if y < math.exp(-0.5 * x * x):
            return (-x if neg else x), key


def new_state(seed: int, run: int) -> np.ndarray:
    """The two streams (agent, person) of one run, ready for :func:`uniform`."""
    st = np.empty(2, dtype=np.uint64)
    for s in (AGENT_STREAM, HUMAN_STREAM):
        st[s] = stream_key(np.uint64(seed % 2**64), np.uint64(run % 2**64), np.uint64(s))
    return st


SEED_LIMIT = 2**64


def check_seed(seed: object, what: str = "seed") -> int:
    """A user's seed as an int in [0, 2^64): the streams are keyed on 64-bit words, so a
    larger or negative seed would silently alias another one (2^70 would give seed 0)."""
    from engagerl.errors import UsageError

    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise UsageError(f"{what}={seed!r} must be an integer in [0, 2^64)")
    s = int(seed)
    if not 0 <= s < SEED_LIMIT:
        raise UsageError(f"{what}={s} is outside [0, 2^64 - 1]; give a non-negative seed "
                         "below 18446744073709551616")
    return s
