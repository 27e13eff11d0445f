"""The JAX reference of `meta` (benchmarks/jax_meta.py) is the kernel's model: the same runs in
float64 (it draws from the project's streams), the same mean engagement in distribution in
float32 and float64. Skipped without the optional extra `bench` (jax)."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

jax = pytest.importorskip("jax", reason="the JAX reference needs the optional extra 'bench'")

from engagerl.engine import TCDS_FEATURES, simulate  # noqa: E402
from engagerl.models import preset_params  # noqa: E402
from engagerl.task import TaskConfig  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "benchmarks"))
jax.config.update("jax_enable_x64", True)
import jax_meta  # noqa: E402

PARAMS = preset_params("meta", "tcds-best")


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_arith_exp_within_two_ulp(dtype):
    import jax.numpy as jnp

    lo, hi = (-80.0, 80.0) if dtype == "float32" else (-700.0, 700.0)
    x = np.concatenate([np.linspace(lo, hi, 200_001), np.linspace(-1, 1, 10_001)]).astype(dtype)
    got = np.asarray(jax_meta.arith_exp(jnp.asarray(x)))
    want = np.exp(x.astype(np.float64))
    ulps = np.abs(got.astype(np.float64) - want) / np.spacing(want.astype(dtype)).astype(float)
    assert ulps.max() <= 2.0
    # Below the clamp: a tiny positive number, never a negative, NaN or garbage one.
    tiny = np.asarray(jax_meta.arith_exp(jnp.asarray(np.array([-1e4, -1000.0], dtype))))
    assert np.all((tiny > 0) & (tiny < 1e-37))


@pytest.mark.parametrize("grid_draw", ["exp", "ratio"])
@pytest.mark.parametrize("fast_exp", [False, True])
def test_float64_runs_are_the_kernels(grid_draw, fast_exp):
    """Drawing the kernel's uniforms, float64 JAX follows the kernel's runs (an exponential a
    few ulp apart can flip a draw at a boundary, so not every run: 99.5 % of 1000 full runs
    were equal when measured). A wrong rule or constant leaves none equal."""
    task = TaskConfig(blocks=2, block_length=300)
    R = 100
    kernel = simulate("meta", PARAMS, runs=R, seed=7, task=task).mean_engagement
    fn = jax_meta.make_meta(PARAMS, task, TCDS_FEATURES, "float64", grid_draw=grid_draw,
                            fast_exp=fast_exp)
    ours = np.asarray(fn(7, R))
    assert np.mean(np.abs(ours - kernel) < 1e-9) >= 0.9


def test_run_depends_only_on_seed_and_index():
    """Alone, in a larger batch or in padded chunks of 7 runs: run i gives the same result."""
    task = TaskConfig(blocks=1, block_length=200)
    fn = jax_meta.make_meta(PARAMS, task, TCDS_FEATURES, "float32")
    chunked = jax_meta.make_meta(PARAMS, task, TCDS_FEATURES, "float32", block=7)
    whole = np.asarray(fn(5, 24))
    assert np.array_equal(whole[:10], np.asarray(fn(5, 10)))
    assert np.array_equal(whole, np.asarray(chunked(5, 24)))
    assert not np.array_equal(np.asarray(fn(6, 10)), np.asarray(fn(5, 10)))


@pytest.mark.slow
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_mean_engagement_agrees_with_kernel(dtype):
    """R = 2000 full runs each, from different seeds (independent samples): the means agree
    within 4 standard errors of their difference."""
    task = TaskConfig()
    R = 2000
    kernel = simulate("meta", PARAMS, runs=R, seed=11, task=task).mean_engagement
    ours = np.asarray(jax_meta.make_meta(PARAMS, task, TCDS_FEATURES, dtype)(12, R),
                      dtype=np.float64)
    se = np.sqrt(kernel.var(ddof=1) / R + ours.var(ddof=1) / R)
    print(f"{dtype}: kernel {kernel.mean():.4f}, JAX {ours.mean():.4f}, SE {se:.4f}")
    assert abs(ours.mean() - kernel.mean()) < 4 * se
