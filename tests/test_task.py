"""The task's equations on hand-worked values, its settings, and its invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engagerl.engine import drive
from engagerl.errors import UsageError
from engagerl.task import TaskConfig, engagement_step, parse_schedule, reengagement, reward


def test_reengagement_hand_values():
    assert reengagement(-50.0, -50.0, 10.0) == 1.0
    assert reengagement(-40.0, -50.0, 10.0) == pytest.approx(2 * (math.exp(-0.5) - 0.5))
    assert reengagement(100.0, -50.0, 10.0) == pytest.approx(-1.0)


def test_engagement_step_hand_values():
    # optimal action, H >= 0: e += eta1 H (e_max - e)
    assert engagement_step(5.0, True, 1.0, 0.1, 0.05, 0.0, 10.0) == pytest.approx(5.5)
    # optimal action, H < 0: e -= eta2 H (e_min - e), which lowers e
    assert engagement_step(5.0, True, -0.5, 0.1, 0.05, 0.0, 10.0) == pytest.approx(4.875)
    # any other action: forgetting
    assert engagement_step(5.0, False, 1.0, 0.1, 0.05, 0.0, 10.0) == pytest.approx(4.75)


def test_reward_hand_values():
    # the first logged reward of experiment41: e 5 -> 4.75
    assert reward(4.75, 5.0, 0.7, 0.0, 10.0) == pytest.approx(-0.365, abs=1e-15)
    assert reward(10.0, 10.0, 0.7, 0.0, 10.0) == pytest.approx(0.3)


def test_default_schedule():
    a_star, mu_star = TaskConfig().schedule_arrays()
    assert a_star.size == 5000
    assert (a_star[0], mu_star[0]) == (5, -50.0)  # action 6 (1-based) at -50
    assert (a_star[1000], mu_star[1000]) == (1, 50.0)  # toggles with action 2 at +50
    assert (a_star[4999], mu_star[4999]) == (5, -50.0)
    assert TaskConfig().grid().tolist() == list(np.arange(-100.0, 101.0, 5.0))


def test_overrides_and_errors():
    t = TaskConfig().with_overrides({"blocks": "3", "width": "5", "schedule": "1:0/3:20",
                                     "sampling": "continuous"})
    assert (t.blocks, t.width, t.schedule, t.sampling) == (3, 5.0, ((1, 0.0), (3, 20.0)),
                                                           "continuous")
    assert parse_schedule("6:-50/2:50") == ((6, -50.0), (2, 50.0))
    for bad in ({"blocks": "x"}, {"nope": "1"}, {"width": "nan"}, {"width": "-1"},
                {"sampling": "dense"}, {"schedule": "9:0"}, {"e0": "11"}):
        with pytest.raises(UsageError):
            TaskConfig().with_overrides(bad)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 6), st.floats(-100, 100)), min_size=1, max_size=200))
def test_engagement_stays_in_bounds(decisions):
    a = np.array([1] + [d[0] for d in decisions])
    th = np.array([0.0] + [d[1] for d in decisions])
    e, r = drive(a, th)
    assert np.all((e >= 0.0) & (e <= 10.0))
    assert np.all(np.isfinite(r))
