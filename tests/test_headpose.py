"""The head-pose observation model and the engagement estimator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engagerl.engine import simulate
from engagerl.errors import UsageError
from engagerl.headpose.estimator import EngagementEstimator
from engagerl.kernels.headpose import estimate_step, headpose_respond, implied_h, sample_msd2
from engagerl.kernels.rng import new_state
from engagerl.task import T_HP_MAP, T_HP_MSD_REF, TaskConfig

W = math.sqrt(10.0)


def _trial_yaws(rng: np.random.Generator, spread: float, sigma_n: float, n: int = 5,
                target: float = 30.0) -> np.ndarray:
    return target + spread * rng.normal(size=n) + sigma_n * rng.normal(size=n)


def test_more_noise_gives_larger_msd_and_a_less_certain_estimate():
    rng = np.random.default_rng(0)
    rows = {}
    for sigma_n in (0.5, 1.0, 3.0):
        est = EngagementEstimator(k=1.0, width=W, sigma_n=sigma_n, noise_correction=True)
        msd, width, finals = [], [], []
        for _ in range(400):
            est.reset()
            for _ in range(30):
                est.update(_trial_yaws(rng, spread=1.0, sigma_n=sigma_n), target_yaw=30.0)
                msd.append(est.msd)
                width.append(est.interval[1] - est.interval[0])
            finals.append(est.e_hat)
        rows[sigma_n] = (np.mean(msd), np.mean(width), np.std(finals))
    (m1, w1, s1), (m2, w2, _), (m3, w3, s3) = rows[0.5], rows[1.0], rows[3.0]
    assert m1 < m2 < m3  # larger MSD
    assert w1 < w2 < w3  # wider interval of the estimate
    assert s1 < s3  # the estimate varies more from run to run


def test_perfect_parameter_gives_engagement_near_its_maximum():
    rng = np.random.default_rng(1)
    for correction in (False, True):
        est = EngagementEstimator(k=1.0, width=W, sigma_n=1.0, noise_correction=correction)
        for _ in range(80):
            est.update(_trial_yaws(rng, spread=0.0, sigma_n=1.0), target_yaw=30.0)
        assert est.e_hat > 9.5
        assert est.h_hat > 0.5


def test_a_large_error_lowers_the_estimate():
    rng = np.random.default_rng(2)
    est = EngagementEstimator(k=1.0, width=W, sigma_n=1.0, e0=9.0)
    for _ in range(20):
        est.update(_trial_yaws(rng, spread=20.0, sigma_n=1.0), target_yaw=-10.0)
    assert est.e_hat < 4.0
    assert est.interval[0] <= est.e_hat <= est.interval[1]


def test_estimator_reads_deviation_from_the_pointed_cube_or_the_mean():
    yaws = np.array([12.0, 12.0, 12.0, 12.0])
    cube = EngagementEstimator(msd_reference="cube", sigma_n=0.0)
    mean = EngagementEstimator(msd_reference="mean", sigma_n=0.0)
    cube.implied_h(yaws, target_yaw=10.0)
    mean.implied_h(yaws, target_yaw=10.0)
    assert cube.msd == pytest.approx(2.0)
    assert mean.msd == pytest.approx(0.0)


def test_instant_map_reads_h_directly():
    est = EngagementEstimator(mapping="instant", sigma_n=0.0, width=W)
    e = est.update([0.0, 0.0, 0.0], target_yaw=0.0)
    assert e == pytest.approx(10.0)  # H_hat = 1
    assert estimate_step(3.0, -1.0, True, 0.1, 0.05, 0.0, 10.0) == pytest.approx(0.0)


def test_implied_h_and_noise_correction():
    assert implied_h(0.0, 1.0, W, 1.0, False) == pytest.approx(1.0)
    assert implied_h(1.0, 1.0, W, 1.0, True) == pytest.approx(1.0)
    d2 = 25.0  # a 5-unit error with w = sqrt(10): H < 0
    assert implied_h(d2, 1.0, W, 0.0, False) == pytest.approx(2 * (math.exp(-25 / 20) - 0.5))
    # k scales the implied error: 10 degrees at k = 2 is a 5-unit error
    assert implied_h(100.0, 2.0, W, 0.0, False) == pytest.approx(implied_h(25.0, 1.0, W, 0.0,
                                                                          False))


def test_estimator_input_checks():
    est = EngagementEstimator()
    with pytest.raises(UsageError):
        est.update([], target_yaw=0.0)
    with pytest.raises(UsageError):
        est.update([1.0, float("nan")], target_yaw=0.0)
    with pytest.raises(UsageError):
        EngagementEstimator(msd_reference="median")
    with pytest.raises(UsageError):
        EngagementEstimator(mapping="linear")
    with pytest.raises(UsageError):
        EngagementEstimator(msd_reference="mean").update([1.0], target_yaw=0.0)


def test_from_task_copies_the_estimator_settings():
    task = TaskConfig(hp_k=2.0, hp_width=1.5, sigma_n=0.7, hp_noise_correction=True,
                      hp_msd_reference="mean", hp_map="instant")
    est = EngagementEstimator.from_task(task)
    assert (est.k, est.width, est.sigma_n, est.noise_correction, est.msd_reference,
            est.mapping) == (2.0, 1.5, 0.7, True, "mean", "instant")


def test_task_settings_of_the_channel_are_checked():
    with pytest.raises(UsageError):
        TaskConfig(hp_map="fast")
    with pytest.raises(UsageError):
        TaskConfig(hp_msd_reference="mean", hp_n_obs=1)
    v = TaskConfig(hp_msd_reference="mean", hp_map="instant").vector()
    assert v[T_HP_MSD_REF] == 1.0 and v[T_HP_MAP] == 1.0


def test_sample_msd2_statistics():
    rng = new_state(3, 0)
    vals = np.array([sample_msd2(rng, 2.0, 1.0, 5) for _ in range(20000)])
    assert vals.mean() == pytest.approx(2.0**2 + 1.0**2, rel=0.03)
    about_mean = np.array([sample_msd2(rng, 2.0, 1.0, 5, True) for _ in range(20000)])
    assert about_mean.mean() == pytest.approx(5.0, rel=0.03)  # unbiased (n - 1)


def test_headpose_respond_moves_the_estimate_the_right_way():
    task = TaskConfig(sigma_n=0.0, hp_k=1.0, hp_width=W, width=W)
    tv = task.vector()
    rng = new_state(0, 0)
    # perfect parameter, no noise: H_hat = 1, e_hat += 0.1 (10 - e_hat)
    e, r = headpose_respond(rng, tv, 2, 5.0, 2, 5.0, 6.0)
    assert e == pytest.approx(6.4)
    assert r == pytest.approx(0.3 * (6.4 - 5) / 5 + 1.4 * 0.4)
    # wrong cube: the person looks around, e_hat falls
    e, _ = headpose_respond(rng, tv, 1, 5.0, 2, 5.0, 6.0)
    assert e < 6.0


def test_estimate_tracks_engagement_in_the_engine():
    # Estimator = person, no measurement noise and many samples: e_hat follows e closely.
    n = 200
    mu = tuple([5.0] * 100 + [10.0] * 100)
    base = dict(n_actions=1, cube_yaws=(0.0,), schedule=((1, 5.0),), width=W, hp_width=W,
                sampling="continuous", reward_source="headpose", a_star=(1,) * n, mu_star=mu,
                sigma_n=0.0)
    params = {"gamma": 0.7, "alpha_c": 0.1, "alpha_a": 0.5, "tau1": 10.0, "tau2": 5.0,
              "mu": 0.1, "gain": 20.0}
    close = simulate("meta", params, runs=4, seed=1, trace=True,
                     task=TaskConfig(hp_n_obs=400, **base))
    noisy = simulate("meta", params, runs=4, seed=1, trace=True,
                     task=TaskConfig(hp_n_obs=2, **{**base, "sigma_n": 3.0}))
    assert close.trace is not None and noisy.trace is not None
    gap_close = np.abs(close.trace["e_hat"] - close.trace["engagement"]).mean()
    gap_noisy = np.abs(noisy.trace["e_hat"] - noisy.trace["engagement"]).mean()
    assert gap_close < 0.3
    assert gap_close < gap_noisy
