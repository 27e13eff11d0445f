"""The learners on hand-worked values, the draws, and run independence."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engagerl.engine import AgentOptions, replay_log, simulate
from engagerl.kernels import grid
from engagerl.models import ORIGINAL_MODELS, preset_params
from engagerl.task import TaskConfig

META = dict(gamma=0.95, alpha_c=0.5, alpha_a=0.2, alpha_q=0.4, tau1=10, tau2=10, mu=0.4,
            gain=20)


def test_first_update_hand_values():
    # One step: decision (action 5, theta 10) earned r = -0.365; state [0, 1, 1, 0, 0].
    r = -0.365
    tr = replay_log("meta", META, np.array([5, 5, 1]), np.array([10.0, 10.0, 0.0]),
                    np.array([0.0, r, 0.0]))
    ss = 2.0  # |s|^2: two features at 1, so each output moves by twice its nominal rate
    assert tr["q5"][1] == pytest.approx(0.4 * r * ss)  # delta_Q = r (all Q at 0)
    assert tr["V"][1] == pytest.approx(0.5 * r * ss)  # delta = r
    assert tr["delta"][1] == pytest.approx(r)
    assert tr["act5"][1] == pytest.approx(0.2 * r * (10.0 - 0.0) * ss)  # Eq. 6, every delta
    r_short = r / 10
    r_long = r_short / 10
    m1 = 0.4 * (r_short - r_long)
    assert (tr["r_short"][1], tr["r_mid"][1], tr["meta"][1]) == pytest.approx(
        (r_short, r_long, m1))
    beta = m1 + 2
    assert tr["beta"][1] == pytest.approx(beta)
    w = np.exp(beta * np.array([0, 0, 0, 0, 0.4 * r * ss, 0]))
    for j in range(6):
        assert tr[f"pa{j + 1}"][1] == pytest.approx(w[j] / w.sum())
    assert tr["sigma"][1] == pytest.approx(20 / (1 + 19 * math.exp(20 * m1)))
    # initial policy: uniform, sigma_0 = 20 / 20 = 1
    assert tr["pa1"][0] == pytest.approx(1 / 6) and tr["sigma"][0] == pytest.approx(1.0)


def test_cacla_option_learns_only_on_positive_delta():
    a, th = np.array([5, 5, 5]), np.array([10.0, 10.0, 10.0])
    neg = replay_log("meta", META, a, th, np.array([0.0, -0.3, 0.0]),
                     agent=AgentOptions(cacla=True))
    pos = replay_log("meta", META, a, th, np.array([0.0, 0.3, 0.0]),
                     agent=AgentOptions(cacla=True))
    assert neg["act5"][1] == 0.0
    assert pos["act5"][1] == pytest.approx(0.2 * 10.0 * 2.0)  # alpha_A (theta - ACT) |s|^2


def test_sigma2q_starts_at_published_value():
    tr = replay_log("sigma2q", {}, np.array([1, 1]), np.array([0.0, 0.0]),
                    np.array([0.0, 0.5]))
    assert tr["sigma2q2"][1] == 1.0  # untouched action keeps its initial value
    assert tr["sigma2q1"][1] == pytest.approx(0.6 * 1.0 + 0.4 * tr["rpe_q"][1] ** 2)


def test_grid_draw_matches_direct_inverse_cdf():
    points = np.arange(-100.0, 101.0, 5.0)
    vec = np.zeros(41)
    u = (np.arange(4000) + 0.5) / 4000
    for center, sigma in [(0.0, 1.0), (3.2, 4.0), (-47.0, 19.0), (120.0, 10.0), (-1.0, 200.0),
                          (12.5, 0.1)]:
        w = np.exp(-((points - center) ** 2) / (2 * sigma**2))
        expected = np.searchsorted(np.cumsum(w / w.sum()), u)
        got = np.array([grid.draw_grid(vec, 0, center, sigma, x, -100.0, 5.0, 41) for x in u])
        # measured: none of the 4000 draws differs in any case (the draw is exact)
        assert np.count_nonzero(got != expected) == 0, (center, sigma)
    # every weight underflows: the original's draw is the last grid point (+100)
    assert grid.draw_grid(vec, 0, 1e6, 0.1, 0.3, -100.0, 5.0, 41) == 40


def test_run_independent_of_batch_size_and_threads():
    p = preset_params("meta", "tcds-best")
    task = TaskConfig(blocks=2, block_length=300)
    big = simulate("meta", p, runs=64, seed=11, task=task)
    for i in (0, 7, 63):
        alone = simulate("meta", p, runs=1, seed=11, task=task, run_ids=np.array([i]))
        assert alone.mean_engagement[0] == big.mean_engagement[i]
        assert alone.mean_reward[0] == big.mean_reward[i]
    sub = simulate("meta", p, runs=10, seed=11, task=task, run_ids=np.arange(20, 30))
    np.testing.assert_array_equal(sub.mean_engagement, big.mean_engagement[20:30])
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = simulate("meta", p, runs=64, seed=11, task=task)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(one.mean_engagement, big.mean_engagement)
    other = simulate("meta", p, runs=64, seed=12, task=task)
    assert not np.array_equal(other.mean_engagement, big.mean_engagement)


def test_trace_matches_summary():
    res = simulate("meta", preset_params("meta", "tcds-best"), runs=3, seed=2, trace=True,
                   task=TaskConfig(blocks=1, block_length=200))
    assert res.trace is not None
    np.testing.assert_allclose(res.trace["engagement"].mean(axis=1), res.mean_engagement,
                               rtol=1e-12)
    np.testing.assert_allclose(res.trace["reward"].mean(axis=1), res.mean_reward, rtol=1e-12,
                               atol=1e-15)


def test_continuous_sampling_stays_in_range():
    res = simulate("fixed", {"sigma": 60.0}, runs=4, trace=True,
                   task=TaskConfig(sampling="continuous", blocks=1, block_length=300))
    assert res.trace is not None
    th = res.trace["param"]
    assert th.min() >= -100 and th.max() <= 100
    assert np.unique(th).size > 100  # not on the grid


@settings(max_examples=25, deadline=None)
@given(model=st.sampled_from(list(ORIGINAL_MODELS)),
       steps=st.lists(st.tuples(st.integers(1, 6), st.integers(-20, 20),
                                st.floats(-1.5, 1.5)), min_size=1, max_size=60))
def test_replay_invariants(model, steps):
    a = np.array([1] + [s[0] for s in steps])
    th = np.array([0.0] + [5.0 * s[1] for s in steps])
    r = np.array([0.0] + [s[2] for s in steps])
    tr = replay_log(model, preset_params(model, "tcds-best"), a, th, r)
    pa = np.stack([tr[f"pa{j}"] for j in range(1, 7)], axis=1)
    np.testing.assert_allclose(pa.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(pa >= 0)
    sig = tr["sigma"][:-1]
    if model != "fixed":
        assert np.all((sig >= 0.1) & (sig <= 40.0))
