"""The Kalman models on the lockstep path (engagerl.kernels.lockstep.ktd) against the scalar
kernel."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from engagerl.engine import AgentOptions, option_vector, replay_log, simulate, sparse_features
from engagerl.errors import UsageError
from engagerl.kernels import layout
from engagerl.kernels.lockstep import ktd as lockstep_ktd
from engagerl.kernels.lockstep import rows
from engagerl.kernels.lockstep import softmax as lockstep_softmax
from engagerl.models import get_model, param_matrix, preset_params
from engagerl.task import TaskConfig

KALMAN = ("kalman-ql", "kalman-uncertainty")
SHORT = TaskConfig(blocks=3, block_length=120)


def _same_traces(a, b):
    # Both paths take their exponentials from vmath.vexp: every number equal to the bit.
    assert a.trace.keys() == b.trace.keys()
    for name in a.trace:
        np.testing.assert_array_equal(a.trace[name], b.trace[name], err_msg=name)
    np.testing.assert_array_equal(a.mean_engagement, b.mean_engagement)
    np.testing.assert_array_equal(a.mean_reward, b.mean_reward)


def _spread(runs: int) -> dict[str, np.ndarray]:
    """Per-run settings over the Kalman parameters' ranges (every lane its own)."""
    rng = np.random.default_rng(11)
    return {"beta": rng.uniform(0.0, 60.0, runs), "gamma": rng.uniform(0.0, 1.0, runs),
            "alpha_c": rng.uniform(0.0, 1.0, runs), "alpha_a": rng.uniform(0.0, 1.5, runs),
            "gain": 10.0 ** rng.uniform(-1.0, 3.0, runs), "bonus": rng.uniform(0.0, 20.0, runs),
            "eta": 10.0 ** rng.uniform(-5.0, -1.0, runs),
            "kappa": 10.0 ** rng.uniform(-3.0, 0.5, runs),
            "var_obs": 10.0 ** rng.uniform(-3.0, 0.0, runs)}


@pytest.mark.parametrize("model", KALMAN)
@pytest.mark.parametrize("agent", [AgentOptions(), AgentOptions(cacla=True)],
                         ids=["delta-rule", "cacla"])
def test_kalman_lockstep_matches_scalar(model, agent):
    # 37 runs: two full blocks of 16 and a padded one; the whole trace of every run.
    p = preset_params(model, "tcds-best")
    a = simulate(model, p, runs=37, seed=4, task=SHORT, trace=True, backend="scalar",
                 agent=agent)
    b = simulate(model, p, runs=37, seed=4, task=SHORT, trace=True, backend="lockstep",
                 agent=agent)
    _same_traces(a, b)


@pytest.mark.parametrize("model", KALMAN)
def test_kalman_lockstep_matches_scalar_over_random_settings(model):
    p = _spread(40)
    a = simulate(model, p, runs=40, seed=9, task=SHORT, trace=True, backend="scalar")
    b = simulate(model, p, runs=40, seed=9, task=SHORT, trace=True, backend="lockstep")
    _same_traces(a, b)
    # The settings explore: several actions and grid points, sigma off its floor.
    assert np.unique(a.trace["action"]).size == 6
    assert np.unique(a.trace["param"]).size > 10
    assert np.mean(a.trace["sigma"] > 1.0) > 0.05


def _failed_updates(model: str, p: dict[str, float], run: int) -> int:
    """Steps of one scalar run at which KTD-Q's factorisation failed (ok = False): the
    replayed run's values unchanged and its variances inflated by (1 + eta) alone."""
    res = simulate(model, p, runs=1, seed=5, task=SHORT, trace=True, backend="scalar",
                   run_ids=np.array([run]))
    ta, th, tr = (res.trace[k][0] for k in ("action", "param", "reward"))
    rp = replay_log(model, p, np.r_[ta[0], ta[:-1]].astype(np.int64), np.r_[th[0], th[:-1]],
                    tr, task=SHORT)
    v = np.column_stack([rp[f"kalman_v{j}"] for j in range(1, 7)])
    c = np.column_stack([rp[f"kalman_cov{j}"] for j in range(1, 7)])
    grow = 1.0 + p.get("eta", 0.005)
    same = np.all(v[2:] == v[1:-1], axis=1) & np.all(c[2:] == c[1:-1] * grow, axis=1)
    return int(same.sum())


@pytest.mark.parametrize("model", KALMAN)
def test_kalman_lockstep_cholesky_failure_branch(model):
    # var_obs = 0 makes the update P - P_vy P_vy' / P_yy singular: the next factorisation
    # fails (ktd.ktd_update's ok = False: v and P are kept) at most steps. Runs of
    # var_obs 0 and 0.07 alternate, so that the failing and the factorising lanes share
    # blocks.
    assert _failed_updates(model, {"var_obs": 0.0}, 1) > 100
    assert _failed_updates(model, {"var_obs": 0.07}, 0) == 0
    runs = 24
    p = {"var_obs": np.where(np.arange(runs) % 2 == 1, 0.0, 0.07)}
    a = simulate(model, p, runs=runs, seed=5, task=SHORT, trace=True, backend="scalar")
    b = simulate(model, p, runs=runs, seed=5, task=SHORT, trace=True, backend="lockstep")
    _same_traces(a, b)


def _direct(model: str, runs: int, lanes: int, run_ids: np.ndarray | None = None):
    m = get_model(model)
    agent = AgentOptions()
    opts = option_vector(m, SHORT, agent)
    pm = param_matrix(_spread(runs), runs)
    ids = np.arange(runs, dtype=np.uint64) if run_ids is None else run_ids
    a_star, mu_star = SHORT.schedule_arrays()
    s_idx, s_val = sparse_features(agent.features)
    out_e = np.empty(runs)
    out_r = np.empty(runs)
    lockstep_ktd.simulate_lockstep_ktd(pm, ids, np.uint64(3), opts, SHORT.vector(), a_star,
                                       mu_star, s_idx, s_val, SHORT.n_actions, 1.0, out_e,
                                       out_r, np.empty((layout.N_TRACE, 0, 0)), lanes)
    return out_e, out_r


def test_kalman_lockstep_independent_of_lanes_and_threads():
    ref = _direct("kalman-ql", 45, 16)
    for lanes in (1, 3, 8, 13):
        got = _direct("kalman-ql", 45, lanes)
        np.testing.assert_array_equal(got[0], ref[0], err_msg=f"lanes={lanes}")
        np.testing.assert_array_equal(got[1], ref[1], err_msg=f"lanes={lanes}")
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = _direct("kalman-ql", 45, 16)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(one[0], ref[0])
    np.testing.assert_array_equal(one[1], ref[1])
    with pytest.raises(ValueError, match="lanes"):
        _direct("kalman-ql", 3, 17)


@pytest.mark.parametrize("n_actions", [4, 6])
def test_kalman_lockstep_other_shapes(n_actions):
    # 3 non-zero features: the general decision loops; with 4 actions the general KTD-Q
    # loops too (the TCDS shape, 6 actions and 2 features, has its own).
    yaws = tuple(np.linspace(-45.0, 45.0, n_actions))
    task = TaskConfig(blocks=2, block_length=150, n_actions=n_actions,
                      schedule=((2, 10.0), (4, -30.0)), cube_yaws=yaws)
    agent = AgentOptions(features=(0.5, 1.0, 0.0, 2.0, 0.0))
    for model in KALMAN:
        p = preset_params(model, "tcds-best")
        a = simulate(model, p, runs=19, seed=2, task=task, agent=agent, trace=True,
                     backend="scalar")
        b = simulate(model, p, runs=19, seed=2, task=task, agent=agent, trace=True,
                     backend="lockstep")
        _same_traces(a, b)


def test_kalman_models_are_covered_where_computed():
    for name in KALMAN:
        opts = option_vector(get_model(name), SHORT, AgentOptions())
        assert lockstep_softmax.supports(opts, 6, 2)
        assert not lockstep_softmax.supports(opts, rows.MAX_A + 1, 2)
        for task in (TaskConfig(sampling="continuous"), TaskConfig(reward_source="headpose")):
            opts = option_vector(get_model(name), task, AgentOptions())
            assert not lockstep_softmax.supports(opts, 6, 2)
            with pytest.raises(UsageError, match="lockstep backend"):
                simulate(name, {}, runs=2, task=task, backend="lockstep")
    # A replay's option vector (every learner on) is not a batched Kalman model.
    opts = option_vector(get_model("kalman-ql"), SHORT, AgentOptions(), kalman=True)
    assert not lockstep_softmax.supports(opts, 6, 2)
    # "auto" takes the lockstep path for them.
    p = preset_params("kalman-ql", "tcds-best")
    auto = simulate("kalman-ql", p, runs=20, seed=2, task=SHORT, trace=True, backend="auto")
    lock = simulate("kalman-ql", p, runs=20, seed=2, task=SHORT, trace=True,
                    backend="lockstep")
    np.testing.assert_array_equal(auto.trace["sigma"], lock.trace["sigma"])
