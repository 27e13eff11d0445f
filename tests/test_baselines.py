"""The bandit baselines (docs/baselines.md): selection rules against plain-Python references,
the batched run against the online agent, per-run streams, presets."""

from __future__ import annotations

import math
from collections import deque

import gymnasium as gym
import numpy as np
import pytest

import engagerl.envs  # noqa: F401  (registers engagerl/TCDS-v0)
from conftest import run_episode
from engagerl.agent import OnlineAgent
from engagerl.engine import replay_log, simulate
from engagerl.errors import UsageError
from engagerl.kernels import layout, scalar
from engagerl.kernels.rng import GOLDEN, new_state
from engagerl.models import (
    BASELINES,
    MODELS,
    ORIGINAL_MODELS,
    PARAM_INDEX,
    best_preset,
    preset_params,
    tuned_presets,
)
from engagerl.task import TaskConfig

A = 6


def _rewards(a: int, t: int) -> float:
    """A reward that favours arm 3 (0-based 2), then arm 5 after step 150: a changing bandit."""
    best = 2 if t < 150 else 4
    return (0.6 if a == best else 0.1) + 0.2 * math.sin(0.7 * t + a)


def _drive(agent: OnlineAgent, steps: int) -> tuple[list[int], list[float], list[float]]:
    """Feed the agent `_rewards`; its actions (0-based), parameters and sigmas."""
    d = agent.act()
    acts, params, sigmas = [d.action - 1], [d.param], [agent.sigma]
    for t in range(steps):
        d = agent.learn(_rewards(acts[-1], t))
        acts.append(d.action - 1)
        params.append(d.param)
        sigmas.append(agent.sigma)
    return acts, params, sigmas


def _sigmoid_width(var: float, gain: float) -> float:
    return max(20.0 / (1.0 + 19.0 * math.exp(-gain * var)), 0.1)


@pytest.mark.parametrize("model", ["d-ucb", "d-ucb-var"])
def test_d_ucb_decisions_equal_a_python_reference(model):
    disc, c, gain = 0.95, 0.3, 40.0
    params = {"bandit_discount": disc, "ucb_c": c}
    params["gain" if model.endswith("var") else "sigma"] = gain if model.endswith("var") else 7.0
    acts, _, sigmas = _drive(OnlineAgent(model, params, seed=4), 300)
    N, S, Q = np.zeros(A), np.zeros(A), np.zeros(A)
    for t in range(300 + 1):
        if t > 0:
            a, r = acts[t - 1], _rewards(acts[t - 1], t - 1)
            N, S, Q = disc * N, disc * S, disc * Q
            N[a] += 1.0
            S[a] += r
            Q[a] += r * r
        n = N.sum()
        log_n = math.log(n) if n > 1 else 0.0
        index = [S[j] / N[j] + c * math.sqrt(log_n / N[j]) if N[j] > 0 else math.inf
                 for j in range(A)]
        assert acts[t] == int(np.argmax(index)), t
        a = acts[t]
        if model == "d-ucb-var":
            var = max(Q[a] / N[a] - (S[a] / N[a]) ** 2, 0.0) if N[a] > 0 else 0.0
            assert sigmas[t] == pytest.approx(_sigmoid_width(var, gain), rel=1e-9, abs=1e-12)
        else:
            assert sigmas[t] == 7.0
    # It follows the change of the best arm.
    assert np.bincount(acts[100:150], minlength=A).argmax() == 2
    assert np.bincount(acts[250:], minlength=A).argmax() == 4


@pytest.mark.parametrize("model", ["sw-ucb", "sw-ucb-var"])
def test_sw_ucb_decisions_equal_a_python_reference(model):
    tau, c, gain = 40, 0.25, 30.0
    params = {"window": float(tau), "ucb_c": c}
    params["gain" if model.endswith("var") else "sigma"] = gain if model.endswith("var") else 5.0
    acts, _, sigmas = _drive(OnlineAgent(model, params, seed=2), 300)
    hist: deque[tuple[int, float]] = deque(maxlen=tau)
    for t in range(300 + 1):
        if t > 0:
            hist.append((acts[t - 1], _rewards(acts[t - 1], t - 1)))
        N = np.array([sum(1 for a, _ in hist if a == j) for j in range(A)], dtype=float)
        S = np.array([sum(r for a, r in hist if a == j) for j in range(A)])
        Q = np.array([sum(r * r for a, r in hist if a == j) for j in range(A)])
        n = min(t, tau)
        log_n = math.log(n) if n > 1 else 0.0
        index = [S[j] / N[j] + c * math.sqrt(log_n / N[j]) if N[j] > 0 else math.inf
                 for j in range(A)]
        best = max(index)
        # The kernel's running window sums differ from fresh sums by rounding only: the chosen
        # arm must be (one of) the reference's best.
        assert index[acts[t]] == pytest.approx(best, rel=1e-9, abs=1e-12), t
        if model == "sw-ucb-var":
            a = acts[t]
            var = max(Q[a] / N[a] - (S[a] / N[a]) ** 2, 0.0) if N[a] > 0 else 0.0
            assert sigmas[t] == pytest.approx(_sigmoid_width(var, gain), rel=1e-7, abs=1e-9)
    assert np.bincount(acts[250:], minlength=A).argmax() == 4


def test_d_ts_decisions_equal_a_python_reference():
    disc, s = 0.9, 0.2
    agent = OnlineAgent("d-ts", {"bandit_discount": disc, "ts_scale": s, "sigma": 3.0}, seed=9)
    acts, _, _ = _drive(agent, 200)
    key = int(new_state(9, 0)[0])  # the agent's stream
    mask = 2**64 - 1

    def word() -> int:  # SplitMix64 in plain Python (engagerl.kernels.rng)
        nonlocal key
        key = (key + int(GOLDEN)) & mask
        z = key
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
        return z ^ (z >> 31)

    def uniform() -> float:
        return ((word() >> 11) + 0.5) * 2.0**-53

    # Marsaglia & Tsang's ziggurat, 256 layers, its edges built here from R and V.
    r, v = 3.6541528853610088, 0.00492867323399
    xs = [v / math.exp(-r * r / 2), r]
    while len(xs) < 256:
        xs.append(math.sqrt(-2 * math.log(v / xs[-1] + math.exp(-xs[-1] ** 2 / 2))))
    xs.append(0.0)
    fs = [math.exp(-x * x / 2) for x in xs]

    def normal() -> float:
        while True:
            w = word()
            i, sign = w & 255, -1.0 if w >> 8 & 1 else 1.0
            x = (w >> 11) * 2.0**-53 * xs[i]
            if x < xs[i + 1]:
                return sign * x
            if i == 0:
                while True:
                    xx, yy = -math.log(uniform()) / r, -math.log(uniform())
                    if 2 * yy > xx * xx:
                        return sign * (r + xx)
            if fs[i + 1] + uniform() * (fs[i] - fs[i + 1]) < math.exp(-x * x / 2):
                return sign * x

    N, S = np.zeros(A), np.zeros(A)
    for t in range(200 + 1):
        if t > 0:
            a, r = acts[t - 1], _rewards(acts[t - 1], t - 1)
            N, S = disc * N, disc * S
            N[a] += 1.0
            S[a] += r
        z = [normal() for _ in range(A)]
        sample = S / (N + 1) + s * np.array(z) / np.sqrt(N + 1)
        assert acts[t] == int(np.argmax(sample)), t
        uniform()  # the grid draw of the parameter
    assert np.bincount(acts[100:150], minlength=A).argmax() == 2


def test_ziggurat_normal_is_standard_normal():
    """10^6 draws of rng.zig_normal: the KS distance to N(0, 1), the moments, the mass of
    each part of the ziggurat (layers, wedges, the tail beyond R) as the normal's."""
    import numba
    from scipy import stats

    from engagerl.kernels.rng import ZIG_R, zig_normal

    @numba.njit
    def draws(n, key):
        out = np.empty(n)
        for k in range(n):
            out[k], key = zig_normal(key)
        return out

    n = 10**6
    z = draws(n, np.uint64(20261215))
    # Sampling sd: mean 1/sqrt(n) = 1e-3; variance sqrt(2/n) = 1.4e-3; kurtosis sqrt(24/n).
    assert abs(z.mean()) < 5e-3
    assert abs(z.var() - 1.0) < 7e-3
    assert abs(stats.kurtosis(z)) < 0.025
    assert stats.kstest(z, "norm").pvalue > 1e-4
    tail = float(np.mean(np.abs(z) > ZIG_R))  # 2.6e-4 expected: 258 +- 16 of 10^6
    assert abs(tail - 2 * stats.norm.sf(ZIG_R)) < 5 * math.sqrt(2.6e-4 / n)
    assert np.abs(z).max() > ZIG_R  # the tail branch ran
    # Symmetric, and each sign's quantiles those of the normal.
    for q in (0.01, 0.1, 0.5, 0.9, 0.99):
        assert abs(np.quantile(z, q) - stats.norm.ppf(q)) < 0.02


def test_epsilon_schedule_and_greedy_choice():
    eps0, d, eps_min = 0.8, 0.97, 0.05
    task = TaskConfig(blocks=1, block_length=400)
    res = simulate("eps-greedy", {"eps0": eps0, "eps_decay": d, "eps_min": eps_min}, runs=200,
                   seed=1, task=task, trace=True)
    assert res.trace is not None
    t = np.arange(task.steps + 1)
    expected = np.maximum(eps_min, eps0 * d ** t)
    np.testing.assert_allclose(res.trace["beta"][0], expected, rtol=1e-12)
    np.testing.assert_array_equal(res.trace["sigma"], 0.0)  # no Gaussian
    # The first decision explores with probability 0.8, uniformly over six actions; a greedy
    # one takes the first maximum of Q (all 0): action 1.
    first = res.trace["action"][:, 0]
    share1 = np.mean(first == 1)
    assert abs(share1 - (0.2 + 0.8 / 6)) < 0.1
    # Exploring steps draw the parameter uniformly on the grid; greedy steps take the grid
    # point nearest the actor's mean (0 before any learning).
    th0 = res.trace["param"][:, 0]
    assert np.all(np.isin(th0, TaskConfig().grid()))
    assert np.mean(th0 == 0.0) > 0.2 and np.unique(th0).size > 15
    # With eps = 0 always greedy: no exploration at all, so the actor never moves from 0.
    greedy = simulate("eps-greedy", {"eps0": 0.0, "eps_min": 0.0}, runs=3, seed=1, task=task,
                      trace=True)
    assert greedy.trace is not None
    np.testing.assert_array_equal(greedy.trace["param"], 0.0)
    # Continuous sampling: exploratory parameters uniform on [-100, 100].
    cont = simulate("eps-greedy", {"eps0": 1.0, "eps_decay": 1.0, "eps_min": 1.0}, runs=50,
                    seed=2, task=TaskConfig(blocks=1, block_length=200, sampling="continuous"),
                    trace=True)
    assert cont.trace is not None
    th = cont.trace["param"].ravel()
    assert th.min() >= -100 and th.max() <= 100
    assert abs(th.mean()) < 3 and abs(th.std() - 200 / math.sqrt(12)) < 2
    assert abs(np.mean(cont.trace["action"] == 1) - 1 / 6) < 0.02


@pytest.mark.parametrize("model", BASELINES)
def test_online_agent_in_env_equals_batched_run(model):
    # Grid sampling: the environment's float32 action holds every grid value exactly.
    task = TaskConfig(blocks=2, block_length=300)
    env = gym.make("engagerl/TCDS-v0", task=task)
    agent = OnlineAgent(model, preset="tuned", seed=5)
    es = run_episode(env, agent, seed=0)
    batch = simulate(model, preset_params(model, "tuned"), runs=1, seed=5, task=task,
                     trace=True)
    assert batch.trace is not None
    np.testing.assert_array_equal(es, batch.trace["engagement"][0])


@pytest.mark.parametrize("model", BASELINES)
@pytest.mark.parametrize("sampling", ["grid", "continuous"])
def test_online_agent_decisions_equal_batched_run(model, sampling):
    # Fed the batch's own rewards, the online agent takes the batch's decisions exactly.
    task = TaskConfig(blocks=1, block_length=600, sampling=sampling)
    batch = simulate(model, preset_params(model, "tuned"), runs=1, seed=8, task=task,
                     trace=True)
    assert batch.trace is not None
    tr = {k: v[0] for k, v in batch.trace.items()}
    agent = OnlineAgent(model, preset="tuned", seed=8, sampling=sampling)
    d = agent.act()
    for t in range(task.steps + 1):
        if t > 0:
            d = agent.learn(tr["reward"][t])
        assert (d.action, d.param) == (tr["action"][t], tr["param"][t]), t
        assert (agent.beta, agent.sigma) == (tr["beta"][t], tr["sigma"][t]), t


@pytest.mark.parametrize("model", BASELINES)
def test_runs_do_not_depend_on_the_batch(model):
    task = TaskConfig(blocks=1, block_length=500)
    params = dict(preset_params(model, "tuned"))
    if model.startswith("sw-"):
        params["window"] = np.array([5.0, 50.0, 300.0, 17.0, 1.0])  # a window per run
    whole = simulate(model, params, runs=5, seed=3, task=task, trace=True)
    assert whole.trace is not None
    for i in (0, 3):
        one = {k: (v[i] if isinstance(v, np.ndarray) else v) for k, v in params.items()}
        alone = simulate(model, one, runs=1, seed=3, task=task, run_ids=np.array([i]),
                         trace=True)
        assert alone.trace is not None
        for k in ("engagement", "param", "action"):
            np.testing.assert_array_equal(alone.trace[k][0], whole.trace[k][i])


def test_sw_ucb_window_of_one_step_and_the_state_check():
    # tau = 1: only the last step counts, so every other arm has N = 0 and comes first:
    # the agent cycles through the arms it has not just played.
    acts, _, _ = _drive(OnlineAgent("sw-ucb", {"window": 1.0}, seed=0), 20)
    assert acts[:7] == [0, 1, 0, 1, 0, 1, 0]  # arm 0's N is 0 again after arm 1 is played
    p = np.zeros(len(PARAM_INDEX))
    p[PARAM_INDEX["window"]] = 10.0
    opts = np.zeros(layout.N_OPTS, dtype=np.int64)
    opts[layout.O_SELECT] = MODELS["sw-ucb"].select_rule
    assert scalar.window_slots(p, opts) == 10
    with pytest.raises(ValueError, match="window"):
        W, vec, sc = scalar.new_state(5, 6, 41, 1.0, 0)  # no room for the window
        scalar.agent_run(p, opts, TaskConfig().vector(), np.array([1]), np.array([1.0]),
                         np.array([1]), np.array([1.0]), np.zeros(1, np.int64), np.zeros(1),
                         W, vec, sc, np.zeros(2, np.uint64), TaskConfig().vector(),
                         np.uint64(0), 0, True, True, False, np.zeros(1, np.int64),
                         np.zeros(1), np.zeros(2), np.empty((layout.N_TRACE, 0, 0)), 0,
                         np.empty((0, layout.N_REPLAY)))


@pytest.mark.parametrize("model", BASELINES)
def test_replay_gives_probabilities_and_finite_values(model):
    rng = np.random.default_rng(0)
    a = rng.integers(1, 7, 80)
    th = 5.0 * rng.integers(-20, 21, 80)
    r = rng.uniform(-1, 1, 80)
    tr = replay_log(model, preset_params(model, "tuned"), a, th, r)
    pa = np.stack([tr[f"pa{j}"] for j in range(1, 7)], axis=1)
    np.testing.assert_allclose(pa.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(pa >= 0) and np.all(np.isfinite(tr["ll_action"][:-1]))


def test_presets_and_rows():
    assert set(BASELINES) == {"eps-greedy", "d-ucb", "d-ucb-var", "sw-ucb", "sw-ucb-var", "d-ts"}
    rows = {(m.values_rule, m.beta_rule, m.sigma_rule, m.select_rule) for m in MODELS.values()}
    assert len(rows) == len(MODELS)
    tuned = tuned_presets()
    assert set(tuned) == set(MODELS)  # every kernel agent was tuned with the same budget
    for m in MODELS:
        assert set(tuned[m]) <= set(MODELS[m].uses)  # only what the model reads
        assert preset_params(m, "tuned") == {**preset_params(m), **tuned[m]}
    for m in BASELINES:
        assert best_preset(m) == "tuned"
        with pytest.raises(UsageError, match="tcds-best"):
            preset_params(m, "tcds-best")
    assert [best_preset(m) for m in ORIGINAL_MODELS] == ["tcds-best"] * 7
