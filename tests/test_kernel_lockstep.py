"""The lockstep batched path (engagerl.kernels.lockstep) against the scalar kernel, and its
exponential."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from engagerl.engine import (
    AgentOptions,
    block_lanes,
    option_vector,
    simulate,
    sparse_features,
)
from engagerl.errors import UsageError
from engagerl.kernels import layout, scalar, vmath
from engagerl.kernels.lockstep import rows
from engagerl.kernels.lockstep import softmax as lockstep_softmax
from engagerl.models import get_model, param_matrix, preset_params
from engagerl.task import TaskConfig

COVERED = ("fixed", "sigma2q", "hybrid", "meta", "meta-2")
SHORT = TaskConfig(blocks=3, block_length=120)


def test_vexp_within_two_ulp_of_libm():
    xs = np.concatenate([np.linspace(-745.0, 709.7, 20001), np.linspace(-1.0, 1.0, 2001),
                         [0.0, -0.0, 1e-300, -1e-300, 709.78, -744.0, -708.4, -740.0]])
    got = np.array([vmath.vexp(x) for x in xs])
    ref = np.exp(xs)
    normal = ref > 2.3e-308
    ulp = np.spacing(ref[normal])
    assert np.max(np.abs(got[normal] - ref[normal]) / ulp) <= 2.0
    # Subnormal results: within one subnormal step (5e-324) of libm's.
    assert np.max(np.abs(got[~normal] - ref[~normal])) <= 1e-323


def test_vexp_edges():
    assert vmath.vexp(710.0) == math.inf
    assert vmath.vexp(math.inf) == math.inf
    assert vmath.vexp(-math.inf) == 0.0
    assert vmath.vexp(-800.0) == 0.0
    assert math.isnan(vmath.vexp(math.nan))
    assert vmath.vexp(0.0) == 1.0


def _assert_same_bits(a, b):
    assert a.trace.keys() == b.trace.keys()
    for name in a.trace:
        np.testing.assert_array_equal(a.trace[name], b.trace[name], err_msg=name)
    np.testing.assert_array_equal(a.mean_engagement, b.mean_engagement)
    np.testing.assert_array_equal(a.mean_reward, b.mean_reward)


@pytest.mark.parametrize("model", COVERED)
@pytest.mark.parametrize("agent", [AgentOptions(), AgentOptions(cacla=True),
                                   AgentOptions(features=(1.0, 0.5, 2.0))])  # not TCDS's shape
def test_lockstep_gives_the_scalar_paths_bits(model, agent):
    # Both paths take every exponential from vmath.vexp and compute each step's operations
    # in the same order, so every traced number (beta and sigma included) is equal to the
    # bit, at the tuned setting and at settings that differ run by run. 37 runs: two full
    # blocks of 16 and a padded one.
    rng = np.random.default_rng(11)
    for p in (preset_params(model, "tcds-best"),
              {"tau1": rng.uniform(1.0, 60.0, 37), "mu": rng.uniform(0.005, 0.9, 37),
               "beta": rng.uniform(1.0, 60.0, 37), "sigma": rng.uniform(0.5, 30.0, 37),
               "gain": rng.uniform(0.0, 3.0, 37), "alpha_q": rng.uniform(0.01, 0.5, 37)}):
        p = {k: v for k, v in p.items() if k in get_model(model).uses}
        a = simulate(model, p, runs=37, seed=4, task=SHORT, trace=True, backend="scalar",
                     agent=agent)
        b = simulate(model, p, runs=37, seed=4, task=SHORT, trace=True, backend="lockstep",
                     agent=agent)
        _assert_same_bits(a, b)


def test_sigma_trend_gives_the_scalar_paths_bits():
    ag = AgentOptions(sigma_trend=True)
    a = simulate("meta", {}, runs=20, seed=8, task=SHORT, trace=True, backend="scalar", agent=ag)
    b = simulate("meta", {}, runs=20, seed=8, task=SHORT, trace=True, backend="lockstep",
                 agent=ag)
    _assert_same_bits(a, b)


def _direct(model: str, runs: int, lanes: int, run_ids: np.ndarray | None = None):
    m = get_model(model)
    agent = AgentOptions()
    opts = option_vector(m, SHORT, agent)
    pm = param_matrix(preset_params(model, "tcds-best"), runs)
    ids = np.arange(runs, dtype=np.uint64) if run_ids is None else run_ids
    a_star, mu_star = SHORT.schedule_arrays()
    s_idx, s_val = sparse_features(agent.features)
    out_e = np.empty(runs)
    out_r = np.empty(runs)
    lockstep_softmax.simulate_lockstep(pm, ids, np.uint64(3), opts, SHORT.vector(), a_star, mu_star,
                                       s_idx, s_val, SHORT.n_actions, 1.0, out_e, out_r,
                                       np.empty((layout.N_TRACE, 0, 0)), lanes)
    return out_e, out_r


def test_result_independent_of_block_size_and_threads():
    ref = _direct("meta", 45, 16)
    for lanes in (1, 3, 8, 13):
        got = _direct("meta", 45, lanes)
        np.testing.assert_array_equal(got[0], ref[0], err_msg=f"lanes={lanes}")
        np.testing.assert_array_equal(got[1], ref[1])
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = _direct("meta", 45, 16)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(one[0], ref[0])
    # A run alone (its id) gives its number in the batch.
    alone = _direct("meta", 1, 16, run_ids=np.array([17], dtype=np.uint64))
    assert alone[0][0] == ref[0][17]


def test_lockstep_covers_only_what_it_computes():
    for name in COVERED:
        opts = option_vector(get_model(name), SHORT, AgentOptions())
        assert lockstep_softmax.supports(opts, 6, 2)
    for name in ("eps-greedy", "d-ucb", "sw-ucb", "d-ts"):
        opts = option_vector(get_model(name), SHORT, AgentOptions())
        assert not lockstep_softmax.supports(opts, 6, 2)
    for task in (TaskConfig(sampling="continuous"), TaskConfig(reward_source="headpose")):
        opts = option_vector(get_model("meta"), task, AgentOptions())
        assert not lockstep_softmax.supports(opts, 6, 2)
    # The default is "auto": the lockstep path where it applies, exactly.
    a = simulate("meta", {}, runs=5, seed=1, task=SHORT, trace=True)
    b = simulate("meta", {}, runs=5, seed=1, task=SHORT, trace=True, backend="lockstep")
    np.testing.assert_array_equal(a.trace["sigma"], b.trace["sigma"])


def test_lanes_for_small_batches():
    assert block_lanes(1, 2) == 1
    assert block_lanes(7, 2) == 4
    assert block_lanes(12, 2) == 8  # two 8-lane blocks, one per thread
    assert block_lanes(16, 2) == 8
    assert block_lanes(20, 2) == rows.LANES  # 16 + a padded 16: sooner than 3 of 8
    assert block_lanes(33, 2) == rows.LANES
    assert block_lanes(16, 1) == rows.LANES
    assert block_lanes(5, 0) == 5
    assert block_lanes(20, 2, vector=False) == 10  # the bandit kernels: split evenly
    # A lone run gives its numbers in a batch of 16-lane blocks (scalar and lockstep path).
    p = preset_params("meta", "tcds-best")
    one = simulate("meta", p, runs=1, seed=3, task=SHORT, run_ids=np.array([40]), trace=True)
    many = simulate("meta", p, runs=64, seed=3, task=SHORT, trace=True)
    assert one.mean_engagement[0] == many.mean_engagement[40]
    for name in one.trace:
        np.testing.assert_array_equal(one.trace[name][0], many.trace[name][40], err_msg=name)


def test_auto_puts_a_small_softmax_batch_on_the_scalar_path(monkeypatch):
    import engagerl.engine as engine

    monkeypatch.setattr(engine, "kernel_ready", lambda *a, **k: True)  # compiled: no cold rule
    calls = []
    real = lockstep_softmax.simulate_lockstep

    def spy(params, *args, **kwargs):
        calls.append(params.shape[0])
        return real(params, *args, **kwargs)

    monkeypatch.setattr(lockstep_softmax, "simulate_lockstep", spy)
    for runs in (1, 7, 8, 30):
        simulate("meta", {}, runs=runs, seed=1, task=SHORT)
    assert calls == [8, 30]
    simulate("meta", {}, runs=3, seed=1, task=SHORT, backend="lockstep")  # as asked
    simulate("meta", {}, runs=3, seed=1, task=SHORT, precision="float32")  # lockstep only
    assert calls == [8, 30, 3, 3]


def test_backend_errors():
    with pytest.raises(UsageError, match="backend"):
        simulate("meta", {}, runs=2, task=SHORT, backend="gpu")
    with pytest.raises(UsageError, match="lockstep backend does not cover"):
        simulate("eps-greedy", {}, runs=2, backend="lockstep",
                 task=TaskConfig(blocks=1, block_length=50, sampling="continuous"))


def test_mode_record_and_legacy_wrapper_agree():
    # agent_run (positional flags) and run_agent (Mode) are the same step.
    m = get_model("meta")
    opts = option_vector(m, SHORT, AgentOptions())
    p = param_matrix({}, 1)[0]
    s_idx, s_val = sparse_features(AgentOptions().features)
    a_star, mu_star = SHORT.schedule_arrays()
    tv = SHORT.vector()
    outs = []
    for legacy in (False, True):
        W, vec, sc = scalar.new_state(5, 6, 41, 1.0, 0)
        sc[layout.C_E] = sc[layout.C_E_HAT] = tv[0]
        hrng = np.zeros(2, dtype=np.uint64)
        args = (p, opts, tv, s_idx, s_val, s_idx, s_val, a_star, mu_star, W, vec, sc, hrng,
                tv.copy(), np.uint64(99), 200)
        rest = (np.zeros(1, np.int64), np.zeros(1), np.zeros(2),
                np.empty((layout.N_TRACE, 0, 0)), 0, np.empty((0, layout.N_REPLAY)))
        if legacy:
            r = scalar.agent_run(*args, True, True, True, *rest, True)
        else:
            r = scalar.run_agent(*args, scalar.BATCHED, *rest)
        outs.append((r, W.copy(), sc.copy()))
    assert outs[0][0] == outs[1][0]
    np.testing.assert_array_equal(outs[0][1], outs[1][1])
    np.testing.assert_array_equal(outs[0][2], outs[1][2])
    assert scalar.online_mode(False) == scalar.Mode(False, True, False, False)
    assert scalar.REPLAY.draw is False and scalar.BATCHED.same_state is True


def test_auto_backend_picks_lockstep_where_it_applies():
    p = preset_params("meta", "tcds-best")
    auto = simulate("meta", p, runs=20, seed=2, task=SHORT, trace=True, backend="auto")
    lock = simulate("meta", p, runs=20, seed=2, task=SHORT, trace=True, backend="lockstep")
    np.testing.assert_array_equal(auto.trace["sigma"], lock.trace["sigma"])
    # Outside its shapes (9 actions, 5 non-zero features) or models: the scalar path.
    wide = TaskConfig(blocks=2, block_length=50, n_actions=9, schedule=((9, 10.0), (2, -30.0)),
                      cube_yaws=tuple(np.linspace(-60.0, 60.0, 9)))
    for task, agent in ((wide, AgentOptions()),
                        (SHORT, AgentOptions(features=(1.0, 0.5, 1.0, 2.0, 1.0)))):
        opts = option_vector(get_model("meta"), task, agent)
        assert lockstep_softmax.supports(opts, 6, 2)  # the model is covered, the shape is not:
        n_features = len(sparse_features(agent.features)[0])
        assert not lockstep_softmax.supports(opts, task.n_actions, n_features)
        a = simulate("meta", {}, runs=5, seed=1, task=task, agent=agent, trace=True,
                     backend="auto")
        b = simulate("meta", {}, runs=5, seed=1, task=task, agent=agent, trace=True,
                     backend="scalar")
        np.testing.assert_array_equal(a.trace["sigma"], b.trace["sigma"])
        with pytest.raises(UsageError, match="lockstep backend does not cover"):
            simulate("meta", {}, runs=5, task=task, agent=agent, backend="lockstep")
    k = simulate("eps-greedy", {}, runs=3, seed=1, task=SHORT, trace=True, backend="auto")
    s = simulate("eps-greedy", {}, runs=3, seed=1, task=SHORT, trace=True, backend="scalar")
    np.testing.assert_array_equal(k.trace["sigma"], s.trace["sigma"])


def test_sweep_chunks_run_on_the_lockstep_path(monkeypatch):
    # A chunk whose settings differ run by run (every lane its own parameters): its numbers
    # are the lockstep path's for those runs, and simulate was asked for backend="auto".
    import engagerl.engine as engine
    from engagerl.sweep.executors import run_unit
    from engagerl.sweep.plan import WorkUnit

    asked = []
    real = engine.simulate

    def spy(*args, **kwargs):
        asked.append(kwargs.get("backend"))
        return real(*args, **kwargs)

    monkeypatch.setattr(engine, "simulate", spy)
    values = np.column_stack([np.linspace(2.0, 40.0, 9), np.linspace(0.01, 0.9, 9)])
    unit = WorkUnit("meta", {}, ("tau1", "mu"), values, 3, 12, 2, 5, SHORT, AgentOptions(), "x")
    res = run_unit(unit)
    assert asked == ["auto"]
    ref = real("meta", unit.run_params(), runs=18, seed=5, task=SHORT, run_ids=unit.run_ids(),
               backend="lockstep")
    np.testing.assert_array_equal(res.engagement, ref.mean_engagement)
    np.testing.assert_array_equal(res.reward, ref.mean_reward)
