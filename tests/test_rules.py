"""Each rule of the model against values worked out by hand (rlax style).

The expected numbers below are written out from the equations (docs/model.md, "Models" and
"Task"), step by step, with the inputs chosen so the arithmetic is exact or nearly so; none of
them is obtained by running the kernel a second time. The rules are read through
:func:`engagerl.engine.replay_log` (recorded decisions and rewards in, the learner's state out)
and through the jitted scalar functions the kernel inlines.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from engagerl.engine import AgentOptions, replay_log
from engagerl.headpose.estimator import EngagementEstimator
from engagerl.kernels.headpose import headpose_respond, implied_h, sample_msd2
from engagerl.kernels.rng import HUMAN_STREAM, new_state, normal
from engagerl.task import TaskConfig, engagement_step, reengagement, reward

# Action 1 every step, its parameter 0; tau1 = 2, tau2 = 4, mu = 0.5: the reward averages
# then move by halves and quarters, which keeps the hand arithmetic exact.
META = dict(gamma=0.5, alpha_c=0.5, alpha_a=0.2, alpha_q=0.4, tau1=2.0, tau2=4.0, mu=0.5,
            gain=2.0)
REWARDS = np.array([0.0, 1.0, 1.0, -1.0])  # element 0: before the first step (unused)
# By hand, r_short += (r - r_short) / 2; r_long += (r_short - r_long) / 4;
# m1 += 0.5 (r_short - r_long):
#   step 1 (r = 1):  r_short 0.5,    r_long 0.125,     m1 0.1875
#   step 2 (r = 1):  r_short 0.75,   r_long 0.28125,   m1 0.421875
#   step 3 (r = -1): r_short -0.125, r_long 0.1796875, m1 0.26953125
R_SHORT = [0.5, 0.75, -0.125]
R_LONG = [0.125, 0.28125, 0.1796875]
M1 = [0.1875, 0.421875, 0.26953125]


def _replay(rewards=REWARDS, params=META, sigma_trend=False):
    # one more recorded step, so that every row of interest has its next decision's sigma
    rewards = np.r_[rewards, 0.0]
    n = rewards.size
    return replay_log("meta", params, np.full(n, 1), np.zeros(n), rewards,
                      agent=AgentOptions(sigma_trend=sigma_trend))


def test_reward_averages_and_meta_parameter():
    tr = _replay()
    for t in range(3):
        assert tr["r_short"][t + 1] == pytest.approx(R_SHORT[t], abs=1e-15)
        assert tr["r_mid"][t + 1] == pytest.approx(R_LONG[t], abs=1e-15)
        assert tr["meta"][t + 1] == pytest.approx(M1[t], abs=1e-15)


def test_beta_rule_and_its_rectification():
    tr = _replay()
    # beta = max(0, m1 + 2) (Eq. 8)
    assert tr["beta"][1:4].tolist() == pytest.approx([2.1875, 2.421875, 2.26953125], abs=1e-15)
    # A strong negative drive: mu = 10, r = -1: r_short -0.5, r_long -0.125,
    # m1 = 10 (-0.5 + 0.125) = -3.75, so beta = max(0, -1.75) = 0.
    neg = _replay(np.array([0.0, -1.0]), {**META, "mu": 10.0})
    assert neg["meta"][1] == pytest.approx(-3.75, abs=1e-15)
    assert neg["beta"][1] == 0.0


def test_softmax_over_q_with_beta():
    # Two actions: action 1 chosen, r = 1: delta_Q = 1 (all Q at 0), Q1 = 0.4 * 1 * |s|^2
    # = 0.8 (two features at 1); beta after step 1 = 2.1875 (as above).
    # P(1) = exp(2.1875 * 0.8) / (exp(2.1875 * 0.8) + 1).
    tr = replay_log("meta", META, np.array([1, 1]), np.zeros(2), np.array([0.0, 1.0]),
                    task=TaskConfig(n_actions=2, schedule=((1, 0.0),)))
    assert tr["q1"][1] == pytest.approx(0.8, abs=1e-15)
    x = math.exp(2.1875 * 0.8)
    assert tr["pa1"][1] == pytest.approx(x / (x + 1.0), abs=1e-15)
    assert tr["pa2"][1] == pytest.approx(1.0 / (x + 1.0), abs=1e-15)


def test_sigma_level_rule():
    # TCDS code: sigma = 20 / (1 + 19 exp(gain m1)), the parameter range 200 gives sigma_max 20.
    tr = _replay()
    for t in range(3):
        expected = 20.0 / (1.0 + 19.0 * math.exp(2.0 * M1[t]))
        assert tr["sigma"][t + 1] == pytest.approx(expected, rel=1e-14)
    # step 1: 20 / (1 + 19 e^0.375) = 20 / 28.645 = 0.6982
    assert tr["sigma"][1] == pytest.approx(0.69821, abs=1e-5)


def test_sigma_eq8_rule():
    # Seed paper's Eq. 8 as printed: sigma = 20 / (1 + 19 exp(gain mu (r_short - r_long))).
    tr = _replay(sigma_trend=True)
    xs = [2.0 * 0.5 * (s - lo) for s, lo in zip(R_SHORT, R_LONG, strict=True)]
    # = 0.375, 0.46875, -0.3046875: the trend turns negative at step 3, sigma rises above 1
    assert xs == [0.375, 0.46875, -0.3046875]
    for t in range(3):
        assert tr["sigma"][t + 1] == pytest.approx(20.0 / (1.0 + 19.0 * math.exp(xs[t])),
                                                   rel=1e-14)
    assert tr["sigma"][3] == pytest.approx(1.3325, abs=1e-4)  # 20 / 15.009
    assert tr["sigma"][3] > 1.0 > tr["sigma"][2]
    # beta is the same under both rules
    np.testing.assert_array_equal(tr["beta"], _replay()["beta"])


def test_sigma_floor():
    # gain 1000: exp(1000 * 0.1875) saturates the sigmoid; sigma is floored at 0.1.
    tr = _replay(params={**META, "gain": 1000.0})
    assert tr["sigma"][1] == 0.1


def test_critic_and_actor_updates():
    # One action, theta 3 executed, r = 1; V(s) = 0 and ACT = 0 before: delta = 1,
    # V = alpha_c delta |s|^2 = 0.5 * 2 = 1; ACT += alpha_a delta (theta - ACT) |s|^2 = 1.2.
    tr = replay_log("meta", META, np.array([1, 1, 1]), np.array([3.0, 3.0, 3.0]),
                    np.array([0.0, 1.0, 0.0]))
    assert tr["delta"][1] == pytest.approx(1.0, abs=1e-15)
    assert tr["V"][1] == pytest.approx(1.0, abs=1e-15)
    assert tr["act1"][1] == pytest.approx(1.2, abs=1e-15)
    # a negative delta pushes the actor away from the executed parameter
    neg = replay_log("meta", META, np.array([1, 1]), np.array([3.0, 3.0]),
                     np.array([0.0, -1.0]))
    assert neg["act1"][1] == pytest.approx(-1.2, abs=1e-15)


def test_engagement_dynamics_by_hand():
    # e = 6, eta1 = 0.1, eta2 = 0.05, e in [0, 10]
    assert engagement_step(6.0, True, 0.5, 0.1, 0.05, 0.0, 10.0) == pytest.approx(6.2)
    assert engagement_step(6.0, True, -0.5, 0.1, 0.05, 0.0, 10.0) == pytest.approx(5.85)
    assert engagement_step(6.0, False, 0.9, 0.1, 0.05, 0.0, 10.0) == pytest.approx(5.7)
    # H(mu*) = 1; H(mu* +- w) = 2 (e^-0.5 - 0.5); H far away -> -1
    assert reengagement(5.0, 5.0, 2.0) == 1.0
    assert reengagement(7.0, 5.0, 2.0) == pytest.approx(2.0 * (math.exp(-0.5) - 0.5))
    assert reengagement(3.0, 5.0, 2.0) == pytest.approx(0.2130613194252668)
    assert reengagement(100.0, 5.0, 2.0) == pytest.approx(-1.0)


def test_reward_by_hand():
    # r = (1 - lam) (e - 5) / 5 + lam * 2 (e - e_prev): 0.3 * 0.24 + 0.7 * 0.4 = 0.352
    assert reward(6.2, 6.0, 0.7, 0.0, 10.0) == pytest.approx(0.352)
    assert reward(5.0, 5.0, 0.7, 0.0, 10.0) == 0.0
    assert reward(10.0, 10.0, 0.7, 0.0, 10.0) == pytest.approx(0.3)
    assert reward(4.0, 5.0, 0.0, 0.0, 10.0) == pytest.approx(-0.2)  # lam = 0: level only
    assert reward(4.0, 5.0, 1.0, 0.0, 10.0) == pytest.approx(-2.0)  # lam = 1: change only


def _normals(seed: int, run: int, count: int) -> list[float]:
    """The next ``count`` standard normals of a run's person stream (a copy of its state)."""
    st = new_state(seed, run)
    return [normal(st, HUMAN_STREAM) for _ in range(count)]


def test_observation_model_from_its_draws():
    # Sample i is spread * z_2i + sigma_n * z_2i+1 (person, then tracker noise).
    spread, sigma_n, n = 2.5, 0.7, 5
    z = _normals(4, 9, 2 * n)
    y = np.array([spread * z[2 * i] + sigma_n * z[2 * i + 1] for i in range(n)])
    st = new_state(4, 9)
    assert sample_msd2(st, spread, sigma_n, n) == pytest.approx(np.mean(y * y), rel=1e-13)
    st = new_state(4, 9)
    assert sample_msd2(st, spread, sigma_n, n, True) == pytest.approx(np.var(y, ddof=1),
                                                                      rel=1e-12)
    assert sample_msd2(new_state(4, 9), 0.0, 0.0, n) == 0.0


def test_headpose_trial_by_hand():
    # One trial: k = 2, the robot executes theta = 6.5 against mu* = 5: spread 2 * 1.5 = 3
    # degrees; no measurement noise; estimator width 1.5, dynamics map, e_hat 6.
    task = TaskConfig(sigma_n=0.0, hp_k=2.0, hp_width=1.5, hp_n_obs=5, n_actions=1,
                      cube_yaws=(0.0,), schedule=((1, 5.0),))
    tv = task.vector()
    z = _normals(1, 2, 10)
    msd2 = np.mean([(3.0 * z[2 * i]) ** 2 for i in range(5)])
    d2 = msd2 / 4.0  # MSD / k, squared
    h = 2.0 * (math.exp(-d2 / (2 * 1.5**2)) - 0.5)
    e_new = 6.0 + 0.1 * h * 4.0 if h >= 0 else 6.0 - 0.05 * h * (0.0 - 6.0)
    r = 0.3 * (e_new - 5.0) / 5.0 + 0.7 * 2.0 * (e_new - 6.0)
    got_e, got_r = headpose_respond(new_state(1, 2), tv, 0, 6.5, 0, 5.0, 6.0)
    assert got_e == pytest.approx(e_new, rel=1e-13)
    assert got_r == pytest.approx(r, rel=1e-12, abs=1e-15)
    # a wrong cube: spread k * hp_wrong_spread = 200 degrees: H_hat ~ -1, e_hat falls by 5 %
    task6 = TaskConfig(sigma_n=0.0, hp_k=2.0, hp_width=1.5)
    e_wrong, _ = headpose_respond(new_state(1, 2), task6.vector(), 3, 5.0, 1, 5.0, 6.0)
    assert e_wrong == pytest.approx(6.0 - 0.05 * 6.0, abs=1e-6)


def test_implied_h_by_hand():
    # MSD^2 = 8, k = 2: d^2 = 2; width 1: H = 2 (e^-1 - 0.5) = -0.2642411176...
    assert implied_h(8.0, 2.0, 1.0, 0.0, False) == pytest.approx(-0.26424111765711533)
    # noise correction: 9 - 1^2 = 8, the same H
    assert implied_h(9.0, 2.0, 1.0, 1.0, True) == pytest.approx(-0.26424111765711533)
    # ... never below 0: MSD^2 = 0.5 < sigma_n^2 = 1 reads as no spread, H = 1
    assert implied_h(0.5, 2.0, 1.0, 1.0, True) == 1.0


def test_estimator_update_by_hand():
    # yaws 31, 29, 31, 29 about a cube at 30: deviations +-1, MSD^2 = 1 (cube) or 4/3 (mean).
    yaws = [31.0, 29.0, 31.0, 29.0]
    est = EngagementEstimator(k=1.0, width=1.0, sigma_n=0.0, e0=5.0)
    e = est.update(yaws, target_yaw=30.0)
    h = 2.0 * (math.exp(-0.5) - 0.5)  # 0.2130613...
    assert est.msd == pytest.approx(1.0)
    assert est.h_hat == pytest.approx(h)
    assert e == pytest.approx(5.0 + 0.1 * h * 5.0)  # 5.10653...
    mean = EngagementEstimator(k=1.0, width=1.0, sigma_n=0.0, e0=5.0, msd_reference="mean")
    mean.update(yaws, target_yaw=30.0)
    assert mean.msd == pytest.approx(math.sqrt(4.0 / 3.0))
    # instant map: e_hat = 10 (H + 1) / 2
    inst = EngagementEstimator(k=1.0, width=1.0, sigma_n=0.0, mapping="instant")
    assert inst.update(yaws, target_yaw=30.0) == pytest.approx(5.0 * (h + 1.0))
    # a larger error lowers it: deviations +-3 with k = 1, width 1: H = 2 (e^-4.5 - 0.5) < 0
    low = EngagementEstimator(k=1.0, width=1.0, sigma_n=0.0, e0=8.0)
    h3 = 2.0 * (math.exp(-4.5) - 0.5)
    assert low.update([33.0, 27.0], target_yaw=30.0) == pytest.approx(8.0 + 0.05 * h3 * 8.0)
