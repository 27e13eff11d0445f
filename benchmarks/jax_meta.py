"""A JAX reference implementation of the model `meta` on the grid (for bench_kernel.py).

The same step as the kernel (docs/model.md#one-step): the task answers (a, theta), the
reward averages and m1 move (Eq. 7), Q-learning, the critic and the actor learn, then
beta = max(0, m1 + 2), a softmax draw of the action, sigma = G(g m1) floored at 0.1 and a
grid draw of the parameter (Eq. 3, 4, 8). Runs are vmapped, steps a lax.scan, the whole
jit-compiled by XLA. Its random numbers come from JAX's generator, not the project's
streams, so it agrees with the kernel in distribution (mean engagement), not run by run.
Requires the optional extra `bench` (jax).
"""

from __future__ import annotations

import numpy as np


def make_meta(params: dict[str, float], task, features, dtype: str):
    """A jitted f(key, runs) -> per-run mean engagement, and its per-step schedule."""
    import jax
    import jax.numpy as jnp

    dt = jnp.float32 if dtype == "float32" else jnp.float64
    a_star_np, mu_star_np = task.schedule_arrays()
    a_star = jnp.asarray(a_star_np, dtype=jnp.int32)
    mu_star = jnp.asarray(mu_star_np, dtype=dt)
    f = jnp.asarray(features, dtype=dt)
    A = task.n_actions
    grid = jnp.asarray(task.grid(), dtype=dt)
    pmin, pmax = float(task.grid()[0]), float(task.grid()[-1])
    sigma_max = 0.1 * (pmax - pmin)
    tv = task.vector()
    from engagerl.task import T_E0, T_EMAX, T_EMIN, T_ETA1, T_ETA2, T_LAM, T_WIDTH

    eta1, eta2, width = float(tv[T_ETA1]), float(tv[T_ETA2]), float(tv[T_WIDTH])
    e_min, e_max, lam, e0 = float(tv[T_EMIN]), float(tv[T_EMAX]), float(tv[T_LAM]), float(tv[T_E0])
    half = 0.5 * (e_max - e_min)
    centre = e_min + half
    g, aq, ac, aa = params["gamma"], params["alpha_q"], params["alpha_c"], params["alpha_a"]
    tau1, tau2, mu, gain = params["tau1"], params["tau2"], params["mu"], params["gain"]

    def decide(W, m1, u):
        Q = W[:A] @ f
        act = W[A:2 * A] @ f
        beta = jnp.maximum(0.0, m1 + 2.0)
        w = jnp.exp(jnp.minimum(beta * Q, 700.0))
        c = jnp.cumsum(w)
        a = jnp.minimum(jnp.sum(c < u[0] * c[-1]), A - 1)
        sigma = jnp.maximum(sigma_max / (1.0 + 19.0 * jnp.exp(gain * m1)), 0.1)
        gw = jnp.exp(-((grid - act[a]) ** 2) / (2.0 * sigma * sigma))
        gc = jnp.cumsum(gw)
        j = jnp.minimum(jnp.sum(gc < u[1] * gc[-1]), grid.shape[0] - 1)
        return a, j

    def run_step(state, a_opt, mu_opt, u):
        W, e, r_short, r_long, m1, a, j, sum_e = state
        theta = grid[j]
        h = 2.0 * (jnp.exp(-((theta - mu_opt) ** 2) / (2.0 * width * width)) - 0.5)
        e_new = jnp.where(a == a_opt,
                          jnp.where(h >= 0.0, e + eta1 * h * (e_max - e),
                                    e - eta2 * h * (e_min - e)),
                          e + eta2 * (e_min - e))
        r = (1.0 - lam) * (e_new - centre) / half + lam * 2.0 * (e_new - e)
        r_short = r_short + (r - r_short) / tau1
        r_long = r_long + (r_short - r_long) / tau2
        m1 = m1 + mu * (r_short - r_long)
        Q = W[:A] @ f
        v = W[2 * A] @ f
        dq = r + g * jnp.max(Q) - Q[a]
        delta = r + g * v - v
        err = theta - W[A + a] @ f
        W = W.at[a].add(aq * dq * f).at[2 * A].add(ac * delta * f).at[A + a].add(
            aa * delta * err * f)
        a, j = decide(W, m1, u)
        return (W, e_new, r_short, r_long, m1, a, j, sum_e + e_new)

    step_runs = jax.vmap(run_step, in_axes=(0, None, None, 0))
    decide_runs = jax.vmap(decide, in_axes=(0, 0, 0))

    def simulate(key, runs):
        k0, k1 = jax.random.split(key)
        W = jnp.zeros((runs, 2 * A + 1, f.shape[0]), dtype=dt)
        zeros = jnp.zeros(runs, dtype=dt)
        u0 = jax.random.uniform(k0, (runs, 2), dtype=dt)
        m1 = zeros
        a, j = decide_runs(W, m1, u0)
        state = (W, zeros + e0, zeros, zeros, m1, a, j, zeros)

        def body(state, xs):
            t, a_opt, mu_opt = xs
            u = jax.random.uniform(jax.random.fold_in(k1, t), (runs, 2), dtype=dt)
            return step_runs(state, a_opt, mu_opt, u), None

        ts = jnp.arange(a_star.shape[0])
        state, _ = jax.lax.scan(body, state, (ts, a_star, mu_star))
        return (state[7] + e0) / (a_star.shape[0] + 1)

    return jax.jit(simulate, static_argnums=1)


__all__ = ["make_meta", "np"]
