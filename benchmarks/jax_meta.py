"""A JAX reference implementation of the model `meta` on the grid (for bench_kernel.py).

The step is the kernel's (docs/model.md#one-step): the task answers (a, theta), the reward
averages and m1 move (Eq. 7), Q-learning, the critic and the actor learn, then
beta = max(0, m1 + 2), a softmax draw of the action (Eq. 3), sigma = G(g m1) floored at 0.1
and a grid draw of the parameter (Eq. 4, 8; docs/model.md#parameter-sampling). One run is
scalar code, vmapped over runs, the steps a ``lax.scan``, the whole jit-compiled by XLA.

What makes it fast, each measured on the project's 2-core machine (agent-steps/s, R = 10^4,
float32 / float64; `python benchmarks/bench_kernel.py --compare` prints the final figures):
the first version (a weight matrix per run, `W @ f`, `.at[].add`, threefry bits per step by
`fold_in`, 41 exponentials a grid draw) ran at 2.5e6 / 1.9e6; this one at 4.6-6.4e7 /
3.0-3.5e7 (several alternated runs).

* The task has one state (s' = s), so each linear learner's output moves by
  ``alpha * delta * (f . f)`` along the learned action: the reference carries the outputs
  Q, ACT, V (6 + 6 + 1 numbers a run) instead of the weight matrix and a dot product per
  output, as the kernel reuses a decision's outputs in the next step's updates.
* Random numbers are the project's own streams (``engagerl.kernels.rng``: SplitMix64, the k-th
  number of a run ``mix(key + k G)``) computed in 64-bit integer ops inside the scan: two
  hashes a step and no key splitting. In float64 a run therefore draws the very uniforms
  the kernel's run of the same seed and index draws (and follows it: tests/test_bench_jax.py);
  in float32 their top 23 bits.
* Per-action state is a tuple of per-run scalars, so the learned action's updates are
  selects (no scatter) and the step is elementwise over runs.
  (These three together, on one XLA device: 2.9e7 / 1.2e7.)
* The runs are split over one XLA CPU device per core (``devices``; XLA_FLAGS
  ``--xla_force_host_platform_device_count`` must be set before jax is imported): one device
  kept about 1.5 cores busy, two run 1.35-1.55x faster (4.5e7 / 1.6e7).
* float64 only: exponentials in plain arithmetic (``arith_exp``; 1.4x) and the grid draw by
  the kernel's neighbour ratios, three exponentials instead of 41 (1.2x): 3.0e7. In float32
  both were slower than XLA's own exponential on all 41 points (2.8-3.1e7 against 4.6e7).
* Each device runs its runs in chunks of ``block`` = 5000 (at R = 10^5, 1.2x in float32).

Tried and not kept: ``lax.scan(unroll=2 or 4)`` (0.4-0.5x), optimisation barriers against
XLA's recomputation of shared terms in several fusions (no change), four devices on two
cores (no change), XLA_FLAGS ``--xla_cpu_enable_fast_math``,
``--xla_cpu_enable_concurrency_optimized_scheduler``,
``--xla_cpu_copy_insertion_use_region_analysis``,
``--xla_cpu_enable_platform_dependent_math`` (each within the noise, +-5 %),
``--xla_cpu_use_thunk_runtime=false`` (no longer supported: 0.9x), two 23-bit uniforms
from one hash in float32 (no change).

The softmax is shifted by its maximum after the kernel's cap at 700 (the same
probabilities; float32 cannot hold exp(700)). Requires the optional extra `bench` (jax) and
``jax_enable_x64`` (the streams' 64-bit integers; float32 is chosen per array).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

GOLDEN = 0x9E3779B97F4A7C15
_M1 = 0xBF58476D1CE4E5B9
_M2 = 0x94D049BB133111EB
# ln 2 split in two: the first with its low mantissa bits cleared (n ln2_hi is exact for the
# n of an exponent), the second ln 2 - ln2_hi (computed with 60 decimal digits).
_LN2_F32 = (0.693115234375, 3.1946184945309415e-05)
_LN2_F64 = (0.6931471803691238, 1.9082149292705877e-10)


def arith_exp(x: Any) -> Any:
    """exp(x) of a float32 or float64 jax array in plain arithmetic, which XLA vectorises
    (measured in the whole step: float64 1.3x faster than XLA's exp; float32 slower, so
    float32 keeps XLA's). x = n ln2 + r with |r| <= ln2 / 2 (ln2 in two parts, so n ln2_hi
    is exact), exp(r) by its Taylor polynomial (degree 7 in float32, truncation 5e-9;
    12 in float64, 2e-16), 2^n added to the exponent bits. x is clamped to [-86, 88]
    (float32) or [-707, 709] (float64): below, it returns exp(-86) or exp(-707) instead
    of a smaller number (all uses here take such a value for 0)."""
    import jax.numpy as jnp
    from jax import lax

    if x.dtype == jnp.float32:
        ibits, mant, deg, lo_x, hi_x, (ln2_hi, ln2_lo) = jnp.int32, 23, 7, -86.0, 88.0, _LN2_F32
    else:
        ibits, mant, deg, lo_x, hi_x, (ln2_hi, ln2_lo) = jnp.int64, 52, 12, -707.0, 709.0, _LN2_F64
    dt = x.dtype
    x = jnp.clip(x, jnp.asarray(lo_x, dt), jnp.asarray(hi_x, dt))
    n = jnp.floor(x * jnp.asarray(1.0 / math.log(2.0), dt) + jnp.asarray(0.5, dt))
    r = (x - n * jnp.asarray(ln2_hi, dt)) - n * jnp.asarray(ln2_lo, dt)
    p = jnp.asarray(1.0 / math.factorial(deg), dt)
    for k in range(deg - 1, -1, -1):
        p = p * r + jnp.asarray(1.0 / math.factorial(k), dt)
    bits = lax.bitcast_convert_type(p, ibits) + (n.astype(ibits) << mant)
    return lax.bitcast_convert_type(bits, dt)


def make_meta(params: dict[str, float], task: Any, features: Any, dtype: str, *,
              grid_draw: str | None = None, unroll: int = 1, devices: int = 1,
              fast_exp: bool | None = None, block: int = 5000) -> Callable[[int, int], Any]:
    """A function run(seed, runs) -> the per-run mean engagement (a jax array, not waited on).

    Run i draws from the agent stream of (seed, i), as the kernel's run i does.
    ``grid_draw``: 'exp' (one exponential per grid point) or 'ratio' (the kernel's neighbour
    ratios: three exponentials, then multiplications outwards from the nearest point).
    ``fast_exp``: exponentials in plain arithmetic (see ``exp`` below) instead of XLA's.
    The defaults (None) are the faster choice of each for the dtype, as measured on the
    project's 2-core machine: float32 'exp' with XLA's exponential, float64 'ratio' with
    the arithmetic one. ``unroll`` is lax.scan's (1 was the fastest: 2 halved the rate).
    ``devices``: see the module docstring. ``block``: runs per chunk on a device, the
    chunks one after another (at R = 10^5 a device's 50 000 runs in one chunk ran at 0.8x
    the rate of chunks of 5000, whose state stays in cache).
    """
    import jax
    import jax.numpy as jnp
    from jax import lax

    from engagerl.task import T_E0, T_EMAX, T_EMIN, T_ETA1, T_ETA2, T_LAM, T_WIDTH

    if not jax.config.jax_enable_x64:
        raise RuntimeError("jax_meta needs jax_enable_x64 (64-bit integer random streams)")
    dt = jnp.float32 if dtype == "float32" else jnp.float64
    if grid_draw is None:  # the faster of the two, as measured (README, "Speed")
        grid_draw = "exp" if dt == jnp.float32 else "ratio"
    if fast_exp is None:
        fast_exp = dt == jnp.float64
    a_star_np, mu_star_np = task.schedule_arrays()
    T = int(a_star_np.shape[0])
    grid_np = task.grid()
    G = int(grid_np.shape[0])
    pmin = float(grid_np[0])
    step = float(grid_np[1] - grid_np[0])
    sigma_max = 0.1 * (float(grid_np[-1]) - pmin)
    ff = float(np.dot(features, features))  # output change per unit weight step (s' = s)
    A = task.n_actions
    tv = task.vector()
    eta1, eta2, width = float(tv[T_ETA1]), float(tv[T_ETA2]), float(tv[T_WIDTH])
    e_min, e_max, lam, e0 = float(tv[T_EMIN]), float(tv[T_EMAX]), float(tv[T_LAM]), float(tv[T_E0])
    half = 0.5 * (e_max - e_min)
    centre = e_min + half
    g, aq, ac, aa = params["gamma"], params["alpha_q"], params["alpha_c"], params["alpha_a"]
    tau1, tau2, mu, gain = params["tau1"], params["tau2"], params["mu"], params["gain"]
    inv2w2 = 1.0 / (2.0 * width * width)

    def c(x: float) -> Any:
        return jnp.asarray(x, dtype=dt)

    u64 = jnp.uint64

    def mix64(z: Any) -> Any:
        z = (z ^ (z >> u64(30))) * u64(_M1)
        z = (z ^ (z >> u64(27))) * u64(_M2)
        return z ^ (z >> u64(31))

    def to_unit(z: Any) -> Any:
        if dt == jnp.float32:  # 23 bits: (n + 0.5) 2^-23 is exact in float32, in (0, 1)
            return ((z >> u64(41)).astype(jnp.int32).astype(dt) + c(0.5)) * c(2.0 ** -23)
        return ((z >> u64(11)).astype(jnp.int64).astype(dt) + c(0.5)) * c(2.0 ** -53)

    def exp(x: Any) -> Any:
        return arith_exp(x) if fast_exp else jnp.exp(x)

    def count_below(ws: list, u: Any) -> Any:
        """How many of the cumulative sums of ``ws`` stay below u times their total: the index
        a draw u picks (summed left to right, as the kernel does)."""
        total = ws[0]
        for w in ws[1:]:
            total = total + w
        target = u * total
        cum = c(0.0)
        count = jnp.int32(0)
        for w in ws:
            cum = cum + w
            count = count + (cum < target).astype(jnp.int32)
        return count

    def outward(ratio: Any, q2: Any) -> list:
        """The G - 1 grid weights on one side of the centre point, from the first neighbour's
        ratio; each next ratio is the last times q2 (grid.draw_grid)."""
        out = []
        w = c(1.0)
        for _o in range(1, G):
            w = w * ratio
            ratio = ratio * q2
            out.append(w)
        return out

    def grid_index(center: Any, sigma: Any, u: Any) -> Any:
        """The first grid point whose cumulative weight reaches u (grid.draw_grid)."""
        j0 = jnp.clip(jnp.floor((center - c(pmin)) / c(step) + c(0.5)), 0, G - 1)
        d0 = c(pmin) + j0 * c(step) - center
        inv2s2 = c(1.0) / (c(2.0) * sigma * sigma)
        peak = d0 * d0 * inv2s2
        if grid_draw == "exp":
            ws = []
            for k in range(G):
                d = c(pmin + k * step) - center
                ws.append(exp(peak - d * d * inv2s2))
            j = jnp.minimum(count_below(ws, u), G - 1)
        else:
            right = exp(-(c(2.0) * d0 * c(step) + c(step * step)) * inv2s2)
            left = exp((c(2.0) * d0 * c(step) - c(step * step)) * inv2s2)
            q2 = exp(-c(2.0 * step * step) * inv2s2)
            jj = j0.astype(jnp.int32)
            # Offsets -(G-1)..(G-1) from j0, in grid order; those off the grid weigh 0.
            wr = [c(1.0), *outward(right, q2)]
            wl = outward(left, q2)
            zero = c(0.0)
            seq = [jnp.where(jj >= o, wl[o - 1], zero) for o in range(G - 1, 0, -1)]
            seq += [wr[0]] + [jnp.where(jj + o <= G - 1, wr[o], zero) for o in range(1, G)]
            j = jnp.minimum(jj + count_below(seq, u) - (G - 1), G - 1)
        # Every weight underflowed (the centre far off the grid, sigma small): the last point.
        return jnp.where(peak > c(745.14), G - 1, j).astype(jnp.int32)  # exp(-745.14) = 0

    def decide(q: tuple, act: tuple, m1: Any, kz: Any) -> tuple:
        beta = jnp.maximum(c(0.0), m1 + c(2.0))
        z = [jnp.minimum(beta * qj, c(700.0)) for qj in q]
        zmax = z[0]
        for zj in z[1:]:
            zmax = jnp.maximum(zmax, zj)
        w = [exp(zj - zmax) for zj in z]
        kz = kz + u64(GOLDEN)
        u1 = to_unit(mix64(kz))
        kz = kz + u64(GOLDEN)
        u2 = to_unit(mix64(kz))
        a = jnp.minimum(count_below(w, u1), A - 1)
        center = act[0]
        for k in range(1, A):
            center = jnp.where(a == k, act[k], center)
        sigma = jnp.maximum(c(sigma_max) / (c(1.0) + c(19.0) * exp(c(gain) * m1)), c(0.1))
        j = grid_index(center, sigma, u2)
        return a, j, kz

    def step_run(state: tuple, xs: tuple) -> tuple:
        q, act, v, e, r_s, r_l, m1, a, j, sum_e, kz = state
        a_opt, mu_opt = xs
        theta = c(pmin) + j.astype(dt) * c(step)
        d = theta - mu_opt
        h = c(2.0) * (exp(-(d * d) * c(inv2w2)) - c(0.5))
        e_new = jnp.where(a == a_opt,
                          jnp.where(h >= c(0.0), e + c(eta1) * h * (c(e_max) - e),
                                    e - c(eta2) * h * (c(e_min) - e)),
                          e + c(eta2) * (c(e_min) - e))
        r = (c(1.0 - lam) * (e_new - c(centre)) / c(half)
             + c(lam) * c(2.0) * (e_new - e))
        sum_e = sum_e + e_new
        r_s = r_s + (r - r_s) / c(tau1)
        r_l = r_l + (r_s - r_l) / c(tau2)
        m1 = m1 + c(mu) * (r_s - r_l)
        qmax = q[0]
        q_a, act_a = q[0], act[0]
        for k in range(1, A):
            qmax = jnp.maximum(qmax, q[k])
            q_a = jnp.where(a == k, q[k], q_a)
            act_a = jnp.where(a == k, act[k], act_a)
        dq = r + c(g) * qmax - q_a
        delta = r + c(g) * v - v
        err = theta - act_a
        q_step = c(aq) * dq * c(ff)
        a_step = c(aa) * delta * err * c(ff)
        q = tuple(jnp.where(a == k, q[k] + q_step, q[k]) for k in range(A))
        act = tuple(jnp.where(a == k, act[k] + a_step, act[k]) for k in range(A))
        v = v + c(ac) * delta * c(ff)
        a, j, kz = decide(q, act, m1, kz)
        return (q, act, v, e_new, r_s, r_l, m1, a, j, sum_e, kz)

    a_star = jnp.asarray(a_star_np, dtype=jnp.int32)  # 0-based, as a in the step
    mu_star = jnp.asarray(mu_star_np, dtype=dt)

    def one_run(key: Any) -> Any:
        zero = c(0.0)
        q = tuple(zero for _ in range(A))
        act = tuple(zero for _ in range(A))
        a, j, kz = decide(q, act, zero, key)
        state = (q, act, zero, c(e0), zero, zero, zero, a, j, zero, kz)
        state, _ = lax.scan(lambda s, x: (step_run(s, x), None), state, (a_star, mu_star),
                            unroll=unroll)
        return (state[9] + c(e0)) / c(T + 1)

    def keys(seed: Any, run_ids: Any) -> Any:
        k = mix64(seed + u64(GOLDEN))
        k = mix64(k ^ run_ids)
        return mix64(k + u64(1) * u64(GOLDEN))  # stream 0, the agent's (engagerl.kernels.rng)

    batched = jax.vmap(one_run)

    def run_block(seed: Any, run_ids: Any) -> Any:  # run_ids: (chunks, runs per chunk)
        return lax.map(lambda ids: batched(keys(seed, ids)), run_ids)

    fn = jax.pmap(run_block, in_axes=(None, 0)) if devices > 1 else jax.jit(run_block)
    compiled: dict[int, Any] = {}

    def ids_of(runs: int) -> np.ndarray:
        """Run ids 0..runs-1 as (devices, chunks, runs per chunk), padded with ids >= runs
        (computed, then dropped) so that every chunk has the same size."""
        per_dev = -(-runs // devices)
        chunks = max(1, -(-per_dev // block))
        size = -(-per_dev // chunks)
        ids = np.arange(devices * chunks * size, dtype=np.uint64)
        return ids.reshape(devices, chunks, size) if devices > 1 else ids.reshape(chunks, size)

    def compile_for(runs: int) -> None:
        """Compile for this many runs (a later run(seed, runs) then only executes)."""
        if runs not in compiled:
            compiled[runs] = fn.lower(np.uint64(0), ids_of(runs)).compile()

    def run(seed: int, runs: int) -> Any:
        compile_for(runs)
        return compiled[runs](np.uint64(seed), ids_of(runs)).reshape(-1)[:runs]

    run.compile = compile_for  # type: ignore[attr-defined]
    return run
