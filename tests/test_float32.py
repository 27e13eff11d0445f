"""The lockstep path's opt-in float32 precision: its exponential, its types, its
independence of lanes, threads, batch and chunk, its statistics against float64, and the
errors of asking for it where it does not run."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest

from _sweep_util import SMALL, reference, results, spec_of
from engagerl.cli import main
from engagerl.engine import AgentOptions, option_vector, simulate, sparse_features
from engagerl.errors import UsageError
from engagerl.kernels import grid, layout, rules, vmath
from engagerl.kernels.lockstep import precision as fp32
from engagerl.kernels.lockstep import rows, spread
from engagerl.kernels.lockstep import softmax as lockstep_softmax
from engagerl.kernels.rng import to_unit
from engagerl.models import get_model, param_matrix, preset_params
from engagerl.sweep import Plan, run_sweep
from engagerl.sweep.spec import with_overrides
from engagerl.task import TaskConfig, reward

SHORT = TaskConfig(blocks=3, block_length=120)
WIDE = TaskConfig(blocks=2, block_length=80, n_actions=8, schedule=((8, 10.0), (2, -30.0)),
                  cube_yaws=tuple(np.linspace(-60.0, 60.0, 8)))
F32 = np.float32


@numba.njit(cache=True)
def _vexp32_all(x):
    out = np.empty_like(x)
    for i in range(x.size):
        out[i] = fp32.vexp32(x[i])
    return out


def test_vexp32_within_one_ulp_of_exp():
    xs = np.concatenate([np.linspace(-110.0, 95.0, 200001), np.linspace(-1.0, 1.0, 20001),
                         [0.0, -0.0, 1e-30, -1e-30, 88.72, -87.33, -87.34, -103.2, -103.9]])
    xs = xs.astype(F32)
    got = _vexp32_all(xs)
    assert got.dtype == F32
    ref = np.exp(xs.astype(np.float64))  # float64 exp: the exact value to float32's scale
    tiny = float(np.finfo(F32).tiny)
    big = float(np.finfo(F32).max)
    normal = (ref >= tiny) & (ref <= big)
    ulp = np.spacing(ref[normal].astype(F32)).astype(np.float64)
    assert np.max(np.abs(got[normal] - ref[normal]) / ulp) <= 1.0
    sub = ref < tiny  # subnormal results: within one subnormal step (2^-149)
    assert np.max(np.abs(got[sub] - ref[sub])) <= 2.0 ** -149
    assert np.all(got[ref > big] == np.inf)


def test_vexp32_edges():
    got = _vexp32_all(np.array([88.8, 200.0, np.inf, -np.inf, -104.0, -1e30, np.nan, 0.0], F32))
    assert list(got[:4]) == [np.inf, np.inf, np.inf, 0.0]
    assert got[4] == 0.0 and got[5] == 0.0
    assert math.isnan(got[6])
    assert got[7] == 1.0


@numba.njit(cache=True)
def _helpers(x, y, z):
    return (fp32._fexp(x), fp32._sigmoid_width(y, x), fp32._reward(x, y, y, x, y),
            fp32._unit(np.float32, z), fp32._unit(np.float64, z))


@numba.njit(cache=True)
def _helpers64(x, y, z):
    return (fp32._fexp(x), fp32._sigmoid_width(y, x), fp32._reward(x, y, y, x, y))


@numba.njit(cache=False)  # not cached: it inlines grid.scan_grid, whose edits a cache misses
def _scan_both(j0, right, left, q2, u, n_grid):
    """Each case's draw by the shared scan (grid.scan_grid: pairs and bisection) in float32
    and in float64, on the same numbers."""
    n = j0.size
    out32 = np.empty(n, dtype=np.int64)
    out64 = np.empty(n, dtype=np.int64)
    buf32 = np.empty(n_grid, dtype=np.float32)
    buf64 = np.empty(n_grid)
    for i in range(n):
        out32[i] = grid.scan_grid(buf32, 0, j0[i], np.float32(right[i]), np.float32(left[i]),
                                  np.float32(q2[i]), np.float32(u[i]), n_grid,
                                  np.float32(grid.GRID_TINY))
        out64[i] = grid.scan_grid(buf64, 0, j0[i], right[i], left[i], q2[i], u[i], n_grid,
                                  grid.GRID_TINY)
    return out32, out64


def _inverse_cdf(center, sigma, u, grid):
    """The grid draw by its definition, in NumPy: the first point whose cumulative weight
    exp(-(x - center)^2 / (2 sigma^2)), normalised, reaches u; weights below 1e-20 of the
    nearest point's left out (a point of no weight is never drawn)."""
    d = grid[None, :] - center[:, None]
    j0 = np.argmin(np.abs(d), axis=1)
    logw = -(d * d - d[np.arange(d.shape[0]), j0][:, None] ** 2) / (2.0 * sigma[:, None] ** 2)
    w = np.where(logw >= math.log(1e-20), np.exp(logw), 0.0)
    c = np.cumsum(w, axis=1)
    return ((c < (u * c[:, -1])[:, None]) | (c == 0.0)).sum(axis=1)  # (u = 0: the first weighed)


def test_float32_grid_scan_draws_the_float64_scans_point():
    """The shared scan builds each side's weights two at a time and bisects their sums. In
    float64 it draws the point of the inverse CDF itself (NumPy, from the centre and width)
    in all but cases where u lands within rounding of a boundary; in float32 it lands on the
    same point but where u * total falls within float32 rounding of a cumulative weight
    (then on a neighbour). An off-by-one in either bisection, a pair advanced by the wrong
    ratio or a side cut short moves many draws (a quarter of the uniforms in each tail,
    where the far points are drawn)."""
    rng = np.random.default_rng(11)
    n, n_grid, pmin, step = 40_000, 41, -100.0, 5.0
    sigma = np.where(rng.random(n) < 0.5, rng.uniform(0.5, 4.0, n), rng.uniform(4.0, 20.0, n))
    sigma[: n // 10] = 20.0  # sigma at its largest: every point of the grid weighs
    center = rng.uniform(-110.0, 110.0, n)
    j0 = np.clip(np.floor((center - pmin) / step + 0.5), 0, n_grid - 1).astype(np.int64)
    d0 = pmin + j0 * step - center
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    with np.errstate(over="ignore"):  # a far-off centre's ratio is inf in float32, as there
        right = np.exp(-(2.0 * d0 * step + step * step) * inv2s2).astype(np.float32)
        left = np.exp((2.0 * d0 * step - step * step) * inv2s2).astype(np.float32)
        q2 = np.exp(-2.0 * step * step * inv2s2).astype(np.float32)
    k = rng.integers(0, 2**24, n)
    k[n // 2: 3 * n // 4] = rng.integers(0, 2**10, n // 4)  # the tails: the far points
    k[3 * n // 4:] = 2**24 - 1 - rng.integers(0, 2**10, n - 3 * n // 4)
    u = (k * 2.0**-24).astype(np.float32)
    got, got64 = _scan_both(j0, right.astype(np.float64), left.astype(np.float64),
                            q2.astype(np.float64), u.astype(np.float64), n_grid)
    want = _inverse_cdf(center, sigma, u.astype(np.float64), pmin + step * np.arange(n_grid))
    # float64 (from float32-rounded ratios, so not the centre's exact weights): measured 0
    # of the 40 000 off the definition's point
    assert (got64 != want).mean() < 1e-3, (got64 != want).mean()
    off = np.abs(got - want)
    assert off.max() <= 1
    assert (off > 0).mean() < 1e-3, (off > 0).mean()
    assert (got != j0).mean() > 0.5  # the cases do reach past the nearest point


@pytest.mark.parametrize("ft", [np.float64, np.float32])
def test_all_lanes_spread_draw_is_the_lane_by_lane_scan(ft):
    """spread._spread_draw (every lane's grid at once, points written out, masks for where
    the scan stops, counts for its bisections) draws exactly grid.scan_grid's point in
    every case: widths from the floor to the largest, centres on and off the grid, uniforms
    in the tails and at 0, NaN weights, grids smaller than the 41 points it is written for,
    blocks of 16 and 5 lanes, and lanes marked not spread keeping their nearest point. A
    point masked one too early or late, a count compared with < for <=, or a side's end
    taken from the other side moves draws here."""
    rng = np.random.default_rng(12)
    tiny = ft(grid.GRID_TINY)
    for n_grid, L in ((41, 16), (41, 5), (21, 16), (2, 16), (1, 3)):
        n = 8000 if n_grid == 41 else 800
        pmin, step = 0.0, 200.0 / max(n_grid - 1, 1)
        sigma = np.exp(rng.uniform(math.log(0.1), math.log(20.0), n))
        sigma[: n // 4] = 20.0
        center = rng.uniform(-40.0, 240.0, n)
        j0 = np.clip(np.floor((center - pmin) / step + 0.5), 0, n_grid - 1).astype(np.int64)
        d0 = pmin + j0 * step - center
        inv2s2 = 1.0 / (2.0 * sigma * sigma)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            right = np.exp(-(2.0 * d0 * step + step * step) * inv2s2)
            q2 = np.exp(-2.0 * step * step * inv2s2)
            left = np.exp((2.0 * d0 * step - step * step) * inv2s2)
        u = rng.random(n)
        u[::7] = rng.random(u[::7].size) * 1e-6  # the far left tail
        u[1::7] = 1.0 - rng.random(u[1::7].size) * 1e-6  # the far right tail
        u[2::97] = 0.0
        right[3::101] = np.nan  # a NaN width's weights
        left[3::101] = np.nan
        q2[3::101] = np.nan
        slow = rng.random(n) < 0.8
        with np.errstate(over="ignore"):  # a far-off centre's ratio is inf in float32
            right, left, q2, u = (x.astype(ft) for x in (right, left, q2, u))
        buf = np.empty(n_grid, dtype=ft)
        flat = np.zeros(spread.G_ROWS * spread.GW, dtype=ft)
        G = flat.reshape(spread.G_ROWS, spread.GW)  # a view: rows of GW columns
        W = rows.ROW
        for i0 in range(0, n - L + 1, L):
            sl = slice(i0, i0 + L)
            G[spread.V_RAT, :L] = right[sl]
            G[spread.V_RAT, W:W + L] = left[sl]
            G[spread.V_Q2, :L] = q2[sl]
            G[spread.V_Q2, W:W + L] = q2[sl]
            G[spread.V_CAP, :L] = n_grid - 1 - j0[sl]
            G[spread.V_CAP, W:W + L] = j0[sl]
            G[spread.G_J0, :L] = j0[sl]
            G[spread.G_U, :L] = u[sl]
            G[spread.G_SLOW, :L] = slow[sl]
            spread._spread_draw(flat, tiny, ft(n_grid - 1))
            for ln in range(L):
                i = i0 + ln
                want = (grid.scan_grid(buf, 0, j0[i], right[i], left[i], q2[i], u[i],
                                       n_grid, tiny) if slow[i] else j0[i])
                assert G[spread.G_OUT, ln] == want, (n_grid, L, i, ft)


def test_grid_scan_draws_the_last_point_for_nan_weights():
    """A NaN width (a diverging meta-learner's) or centre makes every weight NaN: no point's
    cumulative weight reaches u, and the draw is the last point (as the scan of the original
    gives), in both precisions."""
    for ft in (np.float64, np.float32):
        buf = np.empty(41, dtype=ft)
        nan = ft(np.nan)
        for j0 in (0, 20, 40):
            got = grid.scan_grid(buf, 0, j0, nan, nan, nan, ft(0.3), 41, ft(grid.GRID_TINY))
            assert got == 40, (ft, j0, got)
    vec = np.zeros(41)
    assert grid.draw_grid(vec, 0, 3.0, np.nan, 0.3, -100.0, 5.0, 41) == 40
    assert grid.draw_grid(vec, 0, np.nan, 10.0, 0.3, -100.0, 5.0, 41) == 40


def test_helpers_are_chosen_by_type():
    z = np.uint64(0xFEDCBA9876543210)
    r32 = _helpers(F32(-0.3), F32(2.0), z)
    (sig,) = _helpers.nopython_signatures
    assert [str(t) for t in sig.return_type] == ["float32"] * 4 + ["float64"]
    assert r32[0] == fp32.vexp32(F32(-0.3))
    assert abs(r32[1] - 2.0 / (1.0 + 19.0 * math.exp(-0.3))) < 1e-6
    assert abs(r32[2] - reward(-0.3, 2.0, 2.0, -0.3, 2.0)) < 1e-5
    # The float32 uniform: the top 24 bits, exactly; the float64 one rng.to_unit's.
    assert r32[3] == (int(z) >> 40) / 2.0 ** 24
    assert r32[4] == to_unit(z)
    assert _unit32_max() == 1.0 - 2.0 ** -24
    # With float64 arguments each is the float64 function, to the bit.
    r64 = _helpers64(-0.3, 2.0, z)
    assert r64 == (vmath.vexp(-0.3), rules.sigmoid_width(2.0, -0.3),
                   reward(-0.3, 2.0, 2.0, -0.3, 2.0))


@numba.njit(cache=True)
def _unit32_max_jit():
    return fp32._unit(np.float32, np.uint64(0xFFFFFFFFFFFFFFFF))


def _unit32_max():
    return float(_unit32_max_jit())


def _direct(model, runs, lanes, precision, run_ids=None, task=SHORT, agent=None):
    agent = agent or AgentOptions()
    opts = option_vector(get_model(model), task, agent)
    pm = param_matrix(preset_params(model, "tcds-best"), runs)
    ids = np.arange(runs, dtype=np.uint64) if run_ids is None else run_ids
    a_star, mu_star = task.schedule_arrays()
    s_idx, s_val = sparse_features(agent.features)
    out_e = np.empty(runs)
    out_r = np.empty(runs)
    lockstep_softmax.simulate_lockstep(pm, ids, np.uint64(3), opts, task.vector(), a_star, mu_star,
                                       s_idx, s_val, task.n_actions, 1.0, out_e, out_r,
                                       np.empty((layout.N_TRACE, 0, 0)), lanes, precision)
    return out_e, out_r


@pytest.mark.parametrize("model", ["meta", "fixed", "hybrid", "sigma2q", "meta-2"])
def test_float32_independent_of_lanes_threads_and_batch(model):
    ref = _direct(model, 45, 16, "float32")
    f64 = _direct(model, 45, 16, "float64")
    assert not np.array_equal(ref[0], f64[0])  # float32 is its own arithmetic
    for lanes in (1, 3, 8, 13):
        got = _direct(model, 45, lanes, "float32")
        np.testing.assert_array_equal(got[0], ref[0], err_msg=f"lanes={lanes}")
        np.testing.assert_array_equal(got[1], ref[1], err_msg=f"lanes={lanes}")
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = _direct(model, 45, 16, "float32")
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(one[0], ref[0])
    # A run alone (its id), and a chunk of the batch (ids 20..29), give their numbers in it.
    alone = _direct(model, 1, 16, "float32", run_ids=np.array([17], dtype=np.uint64))
    assert alone[0][0] == ref[0][17] and alone[1][0] == ref[1][17]
    chunk = _direct(model, 10, 16, "float32", run_ids=np.arange(20, 30, dtype=np.uint64))
    np.testing.assert_array_equal(chunk[0], ref[0][20:30])


def test_float32_other_shapes_and_cacla_independent_of_lanes():
    agent = AgentOptions(cacla=True, features=(1.0, 0.5, 0.0, 2.0, 1.0))
    ref = _direct("hybrid", 21, 16, "float32", task=WIDE, agent=agent)
    got = _direct("hybrid", 21, 5, "float32", task=WIDE, agent=agent)
    np.testing.assert_array_equal(got[0], ref[0])
    # Runs follow their float64 runs until a draw falls the other way, then go their own way.
    f64 = _direct("hybrid", 21, 16, "float64", task=WIDE, agent=agent)
    assert np.median(np.abs(ref[0] - f64[0])) < 1e-3


def test_simulate_float32_slices_and_traces():
    # simulate's slices (SLICE_STEPS) and trace=True change nothing in a float32 run.
    import engagerl.engine as engine

    p = preset_params("meta", "tcds-best")
    a = simulate("meta", p, runs=40, seed=9, task=SHORT, precision="float32", trace=True)
    old = engine.SLICE_STEPS
    try:
        engine.SLICE_STEPS = 7 * SHORT.steps  # slices of 7 runs
        b = simulate("meta", p, runs=40, seed=9, task=SHORT, precision="float32")
    finally:
        engine.SLICE_STEPS = old
    np.testing.assert_array_equal(a.mean_engagement, b.mean_engagement)
    assert a.mean_engagement.dtype == np.float64 and a.trace is not None
    # The traced quantities are float32 numbers (stored in float64 arrays).
    for name in ("engagement", "param", "beta", "sigma"):
        v = a.trace[name]
        np.testing.assert_array_equal(v, v.astype(F32).astype(np.float64), err_msg=name)


def test_float32_usage_errors():
    with pytest.raises(UsageError, match=r"precision='float16'; valid: float64, float32"):
        simulate("meta", {}, runs=2, task=SHORT, precision="float16")
    with pytest.raises(UsageError, match="use backend='lockstep' or 'auto'"):
        simulate("meta", {}, runs=2, task=SHORT, backend="scalar", precision="float32")
    for model in ("eps-greedy", "kalman-ql"):
        with pytest.raises(UsageError, match=f"not {model} on this task; use "
                                             "precision='float64'"):
            simulate(model, {}, runs=2, task=SHORT, precision="float32")
    with pytest.raises(UsageError, match="not meta on this task"):
        simulate("meta", {}, runs=2, task=TaskConfig(sampling="continuous"),
                 precision="float32")
    with pytest.raises(ValueError, match="precision must be one of"):
        _direct("meta", 2, 16, "float16")


# -- statistics: float32 against float64 on common seeds ---------------------------------
STAT_MODELS = ("meta", "fixed", "hybrid")


def _paired(model: str, runs: int) -> tuple[float, float]:
    """Mean engagement difference float32 - float64 over `runs` runs on the same seeds, and
    its standard error (from the paired differences)."""
    p = preset_params(model, "tcds-best")
    a = simulate(model, p, runs=runs, seed=2024, precision="float64").mean_engagement
    b = simulate(model, p, runs=runs, seed=2024, precision="float32").mean_engagement
    d = b - a
    return float(d.mean()), float(d.std(ddof=1) / math.sqrt(runs))


@pytest.mark.parametrize("model", STAT_MODELS)
def test_float32_mean_engagement_within_sampling_error(model):
    # 10^4 runs: the paired difference's mean within 4 of its standard errors (the two
    # precisions share seeds, so most runs take the same decisions for a while and the
    # differences are small: SE about 1e-4, against 2e-3 for unpaired means).
    diff, se = _paired(model, 10_000)
    assert abs(diff) <= 4.0 * se + 1e-6, (diff, se)


@pytest.mark.slow
@pytest.mark.parametrize("model", STAT_MODELS)
def test_float32_mean_engagement_within_002_over_1e5_runs(model):
    # The criterion: within 0.02 over 10^5 runs (and within 4 SE).
    diff, se = _paired(model, 100_000)
    assert abs(diff) <= 0.02
    assert abs(diff) <= 4.0 * se + 1e-6, (diff, se)


# -- the float32 body computes in float32 (the LLVM IR of its parallel loop) -------------
_PROBE = r"""
import numpy as np
from engagerl.engine import AgentOptions, option_vector, sparse_features
from engagerl.kernels import layout
from engagerl.kernels.lockstep import softmax as lockstep_softmax
from engagerl.models import get_model, param_matrix
from engagerl.task import TaskConfig
t = TaskConfig(blocks=2, block_length=20)
agent = AgentOptions()
a_star, mu_star = t.schedule_arrays()
s_idx, s_val = sparse_features(agent.features)
lockstep_softmax.simulate_lockstep(param_matrix({}, 4), np.arange(4, dtype=np.uint64),
                                   np.uint64(1), option_vector(get_model("meta"), t, agent),
                                   t.vector(), a_star, mu_star, s_idx, s_val, 6, 1.0,
                                   np.empty(4), np.empty(4), np.empty((layout.N_TRACE, 0, 0)),
                                   16, "float32")
"""

_VEC_OP = re.compile(r"= (fadd|fsub|fmul|fdiv|fcmp \w+)( \w+)* <(\d+) x (float|double)>|"
                     r"@llvm\.(fma|minnum|maxnum)\.v(\d+)(f32|f64)\(")


@pytest.mark.slow
def test_float32_body_vector_code_is_float32(tmp_path: Path):
    # Compiled afresh (its own cache directory) with the optimised IR dumped: the parallel
    # loop's vector arithmetic is float32 but for the few float64 sums and the rare
    # "every weight underflows" test. A float64 literal or exponential in a lane loop
    # brings float64 vectors in (measured: 1278 float32 and 45 float64 operations; with the
    # float64 vexp for one action of the softmax, 107 float64 ones).
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path), NUMBA_DUMP_OPTIMIZED="1")
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                         text=True, check=True).stdout
    start = out.index("OPTIMIZED DUMP __numba_parfor_gufunc")
    ir = out[start:out.index("OPTIMIZED DUMP", start + 40)]
    f32 = f64 = 0
    for m in _VEC_OP.finditer(ir):
        is64 = m.group(4) == "double" or m.group(7) == "f64"
        f64 += is64
        f32 += not is64
    assert f32 > 1000, (f32, f64)
    assert f64 <= F64_VECTOR_OPS, (f32, f64)


F64_VECTOR_OPS = 60
"""float64 vector operations allowed in the float32 loop: its float64 sums and the deep
branch's float64 exponential (45 measured, see the test)."""


# -- sweeps: [sweep] precision, --precision, the identity and resume ------------------------
def test_sweep_precision_is_part_of_the_identity_and_refused_on_resume(tmp_path):
    f64 = spec_of(SMALL)
    assert f64.precision == "float64"
    explicit = spec_of(SMALL.replace("runs = 3", 'runs = 3\nprecision = "float64"'))
    assert explicit.identity() == f64.identity()  # float64 sweeps keep their identity
    assert "precision" not in f64.resolved()
    f32 = spec_of(SMALL.replace("runs = 3", 'runs = 3\nprecision = "float32"'))
    assert f32.precision == "float32" and f32.identity() != f64.identity()
    assert with_overrides(f64, precision="float32").identity() == f32.identity()
    # A float32 sweep's numbers are the engine's float32 numbers for its runs.
    out = tmp_path / "o"
    run_sweep(f32, out, chunk_size=7, progress=False)
    unit = Plan(f32).unit(0, f32.n_settings)
    ref = simulate(f32.model, unit.run_params(), runs=f32.n_settings * f32.runs, seed=f32.seed,
                   task=f32.task, run_ids=unit.run_ids(), agent=unit.agent, precision="float32")
    got = np.stack(results(out)["engagement_runs"].to_numpy())
    np.testing.assert_array_equal(got.ravel(), ref.mean_engagement)
    assert not np.array_equal(got, reference(f64)[0])  # not the float64 sweep's numbers
    # Resuming that directory in float64 is refused, naming the precision to use.
    with pytest.raises(UsageError, match=r"in precision float32, not float64; resume it with "
                                         r"--precision float32"):
        run_sweep(f64, out, chunk_size=7, progress=False)
    file = tmp_path / "small.toml"
    file.write_text(SMALL)
    assert main(["sweep", str(file), "--out", str(out), "--no-progress", "--workers", "1",
                 "--precision", "float32"]) == 0  # resumes: nothing left to run
    assert main(["sweep", str(file), "--out", str(out), "--no-progress", "--workers", "1"]) == 2


def test_sweep_precision_errors():
    with pytest.raises(UsageError, match=r"\[sweep\] precision.*'float16'; valid: float64, "
                                         r"float32"):
        spec_of(SMALL.replace("runs = 3", 'runs = 3\nprecision = "float16"'))
    eps = """
[sweep]
model = "eps-greedy"
runs = 2

[task]
block_length = 30
blocks = 2

[random]
samples = 3
eps0 = [0, 1]
"""
    with pytest.raises(UsageError, match="not eps-greedy on this task; use "
                                         "precision float64"):
        spec_of(eps.replace("runs = 2", 'runs = 2\nprecision = "float32"'))
    with pytest.raises(UsageError, match="--precision: float32 covers fixed, sigma2q, hybrid"):
        with_overrides(spec_of(eps), precision="float32")
