"""The bandit baselines on the lockstep path (engagerl.kernels.lockstep.bandits) against the scalar
kernel: full traces bit for bit, per-run settings, other task shapes, lanes and threads."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from engagerl.engine import AgentOptions, option_vector, simulate, sparse_features
from engagerl.errors import UsageError
from engagerl.kernels import layout
from engagerl.kernels.lockstep import bandits as lockstep_bandits
from engagerl.kernels.lockstep import rows
from engagerl.models import BASELINES, ORIGINAL_MODELS, get_model, param_matrix, preset_params
from engagerl.task import TaskConfig

SHORT = TaskConfig(blocks=3, block_length=120)
FIELDS = ("engagement", "e_hat", "reward", "action", "param", "beta", "sigma")


def _same_traces(a, b):
    # Both paths take the same transcendental functions (libm's log and sqrt, vmath.vexp).
    for name in FIELDS:
        np.testing.assert_array_equal(a.trace[name], b.trace[name], err_msg=name)
    np.testing.assert_array_equal(a.mean_engagement, b.mean_engagement)
    np.testing.assert_array_equal(a.mean_reward, b.mean_reward)


def _both(model, params, runs, seed, task=SHORT, agent=None):
    agent = agent or AgentOptions()
    a = simulate(model, params, runs=runs, seed=seed, task=task, agent=agent, trace=True,
                 backend="scalar")
    b = simulate(model, params, runs=runs, seed=seed, task=task, agent=agent, trace=True,
                 backend="lockstep")
    return a, b


@pytest.mark.parametrize("model", BASELINES)
def test_bandits_lockstep_equals_scalar(model):
    # 37 runs: two full blocks of 16 and a padded one; the tuned preset (sigma near 18: the
    # grid draw's weights spread over the whole grid) and CACLA's actor.
    p = preset_params(model, "tuned")
    _same_traces(*_both(model, p, 37, 4))
    _same_traces(*_both(model, p, 20, 5, agent=AgentOptions(cacla=True)))


def _random_settings(model: str, runs: int, rng: np.random.Generator) -> dict[str, object]:
    """Per-run settings over the parameters' ranges, the edges included: sigma at its floor
    (the draw's one-point case) and far beyond the range, windows of 1 and past the run's
    length, discounts near 0 and 1, gains small and large, epsilons 0 and 1."""
    p: dict[str, object] = dict(preset_params(model, "tuned"))
    p["gamma"] = rng.uniform(0.0, 1.0, runs)
    p["alpha_c"] = rng.uniform(0.0, 1.0, runs)
    p["alpha_a"] = rng.uniform(0.0, 1.5, runs)
    p["alpha_q"] = rng.uniform(0.0, 1.0, runs)
    p["sigma"] = rng.choice([0.05, 0.1, 1.0, 3.0, 18.0, 60.0, 1e3], runs)
    p["gain"] = 10.0 ** rng.uniform(-1.0, 5.0, runs)
    p["bandit_discount"] = rng.choice([1e-3, 0.5, 0.9, 0.99, 1.0], runs)
    p["ucb_c"] = rng.choice([0.0, 1e-3, 0.5, 3.0], runs)
    p["window"] = rng.choice([1.0, 2.0, 7.5, 50.0, 359.0, 360.0, 1e4], runs)
    p["ts_scale"] = rng.choice([0.0, 0.01, 0.3, 5.0], runs)
    p["eps0"] = rng.uniform(0.0, 1.0, runs)
    p["eps_decay"] = rng.choice([0.5, 0.99, 1.0], runs)
    p["eps_min"] = rng.choice([0.0, 0.05, 1.0], runs)
    return p


@pytest.mark.parametrize("model", BASELINES)
def test_bandits_lockstep_per_run_settings(model):
    # Every lane its own settings (as in a sweep's chunk): the same traces.
    rng = np.random.default_rng(abs(hash(model)) % 2**32)
    _same_traces(*_both(model, _random_settings(model, 40, rng), 40, 11))


@pytest.mark.parametrize("model", ["eps-greedy", "sw-ucb-var", "d-ts"])
def test_bandits_lockstep_other_shapes(model):
    # 4 actions and 3 non-zero features (each a constant of its own compiled kernel).
    task = TaskConfig(blocks=2, block_length=150, n_actions=4,
                      schedule=((2, 10.0), (4, -30.0)),
                      cube_yaws=tuple(np.linspace(-45.0, 45.0, 4)))
    agent = AgentOptions(features=(0.5, 1.0, 0.0, 2.0, 0.0))
    _same_traces(*_both(model, preset_params(model, "tuned"), 19, 2, task=task, agent=agent))


def _direct(model: str, runs: int, lanes: int, run_ids: np.ndarray | None = None):
    m = get_model(model)
    agent = AgentOptions()
    opts = option_vector(m, SHORT, agent)
    ids = np.arange(runs, dtype=np.uint64) if run_ids is None else run_ids
    p = dict(preset_params(model, "tuned"))
    if model.startswith("sw-"):  # a window per run (run i's whatever the batch)
        p["window"] = np.resize([5.0, 50.0, 300.0, 17.0, 1.0], 64)[ids.astype(np.int64)]
    pm = param_matrix(p, runs)
    a_star, mu_star = SHORT.schedule_arrays()
    s_idx, s_val = sparse_features(agent.features)
    out_e = np.empty(runs)
    out_r = np.empty(runs)
    lockstep_bandits.simulate_bandits(pm, ids, np.uint64(3), opts, SHORT.vector(), a_star,
                                      mu_star, s_idx, s_val, SHORT.n_actions, 1.0, out_e,
                                      out_r, np.empty((layout.N_TRACE, 0, 0)), lanes)
    return out_e, out_r


@pytest.mark.parametrize("model", ["eps-greedy", "sw-ucb", "d-ts"])
def test_bandits_independent_of_lanes_and_threads(model):
    ref = _direct(model, 45, 16)
    for lanes in (1, 3, 13):
        got = _direct(model, 45, lanes)
        np.testing.assert_array_equal(got[0], ref[0], err_msg=f"lanes={lanes}")
        np.testing.assert_array_equal(got[1], ref[1])
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = _direct(model, 45, 16)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(one[0], ref[0])
    alone = _direct(model, 1, 16, run_ids=np.array([17], dtype=np.uint64))
    assert alone[0][0] == ref[0][17]


def test_bandits_coverage_and_dispatch():
    for name in BASELINES:
        opts = option_vector(get_model(name), SHORT, AgentOptions())
        assert lockstep_bandits.supports(opts, 6, 2)
        assert not lockstep_bandits.supports(opts, rows.MAX_A + 1, 2)
        assert not lockstep_bandits.supports(opts, 6, rows.MAX_F + 1)
        for task in (TaskConfig(sampling="continuous"), TaskConfig(reward_source="headpose")):
            assert not lockstep_bandits.supports(option_vector(get_model(name), task,
                                                               AgentOptions()), 6, 2)
    for name in ORIGINAL_MODELS:
        assert not lockstep_bandits.supports(option_vector(get_model(name), SHORT,
                                                           AgentOptions()), 6, 2)
    # "auto" takes this path for a baseline; a continuous task goes to the scalar path.
    p = preset_params("d-ucb", "tuned")
    auto = simulate("d-ucb", p, runs=5, seed=1, task=SHORT, trace=True)
    lock = simulate("d-ucb", p, runs=5, seed=1, task=SHORT, trace=True, backend="lockstep")
    _same_traces(auto, lock)
    cont = TaskConfig(blocks=1, block_length=50, sampling="continuous")
    simulate("d-ucb", p, runs=3, task=cont)  # auto: scalar
    with pytest.raises(UsageError, match="lockstep backend does not cover"):
        simulate("d-ucb", p, runs=3, task=cont, backend="lockstep")
    with pytest.raises(UsageError, match="precision"):
        simulate("d-ucb", p, runs=3, task=SHORT, precision="float32")
    with pytest.raises(ValueError, match="lanes"):
        _direct("d-ucb", 4, 17)
