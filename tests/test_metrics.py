"""Metrics of Tables I-IV on hand-made series (values worked out by hand)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engagerl.metrics import (
    PerturbationWindow,
    block_means,
    bootstrap_mean_ci,
    engagement_mad,
    first_at_or_above,
    max_deviation,
    param_mad,
    perturbation_metrics,
    spearman,
    summarize,
    trials_to_recover,
)


def test_engagement_mad_from_ten():
    assert engagement_mad(np.array([10.0, 9.0, 8.0])) == pytest.approx(1.0)
    assert engagement_mad(np.array([[10.0, 10.0], [6.0, 8.0]])).tolist() == [0.0, 3.0]


def test_param_mad_from_the_optimum():
    assert param_mad(np.array([5.0, 6.0, 3.0]), 5.0) == pytest.approx(1.0)
    assert param_mad(np.array([10.0, 10.0]), 5.0) == pytest.approx(5.0)


def test_max_deviation():
    assert max_deviation(np.array([10.0, 7.5, 9.0])) == pytest.approx(2.5)
    assert max_deviation(np.array([10.0, 10.0])) == 0.0


def test_trials_to_recover_cases():
    # already at 9 after the perturbation's last trial: 0
    t, c = trials_to_recover(np.array([9.2, 8.0, 9.5]))
    assert (t, c) == (0.0, False)
    # back at 9 on the second trial after the perturbation
    t, c = trials_to_recover(np.array([8.0, 8.5, 9.0, 9.5]))
    assert (t, c) == (2.0, False)
    # never back: censored at the number of values
    t, c = trials_to_recover(np.array([8.0, 8.5, 8.9]))
    assert (t, c) == (3.0, True)
    # several runs at once
    t, c = trials_to_recover(np.array([[9.0, 9.0], [8.0, 9.1]]))
    assert t.tolist() == [0.0, 1.0] and c.tolist() == [False, False]


def test_perturbation_metrics_alignment():
    # 6 trials; perturbation of 2 trials after trial 2 (trials 3-4), window of 4 trials (3..6).
    e = np.array([[5.0, 10.0, 10.0, 9.0, 8.0, 8.5, 9.5]])  # e after trial t, t = 0..6
    theta = np.array([[5.0, 5.0, 7.0, 9.0, 4.0, 5.0, 0.0]])  # theta[t]: executed at trial t+1
    m = perturbation_metrics(e, theta, PerturbationWindow(onset=2, duration=2, window=4), 5.0)
    # window: e after trials 3..6 = 9, 8, 8.5, 9.5; theta executed at 3..6 = 7, 9, 4, 5
    assert m["engagement_mad"][0] == pytest.approx((1 + 2 + 1.5 + 0.5) / 4)
    assert m["param_mad"][0] == pytest.approx((2 + 4 + 1 + 0) / 4)
    assert m["max_deviation"][0] == pytest.approx(2.0)
    # after trial 4 (e = 8): trial 5 -> 8.5, trial 6 -> 9.5: 2 trials
    assert m["trials_to_90"][0] == 2.0 and not m["censored"][0]


def test_perturbation_window_checks():
    with pytest.raises(ValueError):
        PerturbationWindow(onset=10, duration=5, window=3)
    with pytest.raises(ValueError):
        perturbation_metrics(np.zeros((1, 5)), np.zeros((1, 5)),
                             PerturbationWindow(3, 1, 5), 5.0)


def test_summarize_matches_matlab_conventions():
    s = summarize(np.array([1.0, 2.0, 3.0, 4.0]), n_resamples=500)
    assert s.mean == pytest.approx(2.5)
    assert s.std == pytest.approx(np.std([1, 2, 3, 4], ddof=1))
    # MATLAB prctile: sorted values sit at 12.5, 37.5, 62.5, 87.5 %
    assert s.q25 == pytest.approx(1.5) and s.q75 == pytest.approx(3.5)
    assert s.ci_low <= s.mean <= s.ci_high
    assert s.n == 4


def test_bootstrap_ci_degenerate_and_width():
    assert bootstrap_mean_ci(np.zeros(50)) == (0.0, 0.0)
    rng = np.random.default_rng(1)
    x = rng.normal(3.0, 1.0, 200)
    lo, hi = bootstrap_mean_ci(x, n_resamples=1000)
    assert lo < x.mean() < hi
    # about 2 x 1.96 / sqrt(200) wide
    assert 0.15 < hi - lo < 0.4
    # reproducible
    assert bootstrap_mean_ci(x, n_resamples=1000) == (lo, hi)


def test_block_means_and_helpers():
    x = np.array([5.0, 1, 1, 3, 3, 7, 7])  # column 0 is the initial value
    assert block_means(x, 2).tolist() == [1.0, 3.0, 7.0]
    assert first_at_or_above(np.array([1.0, 9.0, 9.5]), 9.0) == 1
    assert first_at_or_above(np.array([1.0]), 9.0) is None
    assert spearman(np.arange(5), np.arange(5) ** 2) == pytest.approx(1.0)
    assert math.isnan(spearman(np.arange(3), np.ones(3)))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 10.0), min_size=2, max_size=40))
def test_metric_invariants(values):
    e = np.array(values)
    mad = engagement_mad(e)
    dev = max_deviation(e)
    assert 0.0 <= mad <= dev + 1e-12 <= 10.0 + 1e-12
    t, censored = trials_to_recover(e)
    assert 0 <= t <= e.size
    assert censored == (not np.any(e >= 9.0))
