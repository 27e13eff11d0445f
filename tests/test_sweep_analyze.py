"""The statistics of engagerl analyze, against values worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from engagerl.errors import UsageError
from engagerl.sweep.analyze import best_table, bootstrap_interval, t_interval, welch_interval

MANIFEST = {"sweep": {"swept": ["mu"], "model": "meta", "runs": 4, "n_settings": 3}}


def test_t_interval_by_hand():
    # t_{0.975, 3} = 3.182446305; half width = t * s / sqrt(n) = 3.182446305 * 2 / 2
    lo, hi = t_interval(np.array([1.0]), np.array([2.0]), np.array([4]), 0.95)
    assert lo[0] == pytest.approx(1 - 3.182446305) and hi[0] == pytest.approx(1 + 3.182446305)
    lo, hi = t_interval(np.array([1.0]), np.array([np.nan]), np.array([1]), 0.95)
    assert math.isnan(lo[0]) and math.isnan(hi[0])


def test_welch_interval_equal_groups_is_the_pooled_t():
    # equal n and s: se = s sqrt(2/n), dof = 2n - 2 = 198, t_{0.975,198} = 1.972017478
    lo, hi = welch_interval(8.5, 0.8, 100, 8.4, 0.8, 100, 0.95)
    half = 1.972017478 * 0.8 * math.sqrt(2 / 100)
    assert lo == pytest.approx(0.1 - half) and hi == pytest.approx(0.1 + half)


def test_bootstrap_interval_brackets_the_mean():
    x = np.random.default_rng(0).normal(5.0, 1.0, 200)
    lo, hi = bootstrap_interval(x, 0.95)
    assert lo < x.mean() < hi
    assert hi - lo == pytest.approx(2 * 1.96 / math.sqrt(200), rel=0.2)
    assert bootstrap_interval(np.array([3.0, 3.0]), 0.95) == (3.0, 3.0)


def test_best_table_orders_by_mean_then_setting():
    df = pd.DataFrame({"setting": [0, 1, 2], "mu": [0.1, 0.2, 0.3], "runs": [4, 4, 4],
                       "engagement_mean": [5.0, 7.0, 7.0], "engagement_std": [1.0, 1.0, 2.0],
                       "reward_mean": [0.0, 0.0, 0.1], "reward_std": [0.1, 0.1, 0.1]})
    t = best_table(df, MANIFEST, top=2)
    assert list(t["setting"]) == [1, 2] and list(t["rank"]) == [1, 2]
    assert list(best_table(df, MANIFEST, metric="reward", top=1)["setting"]) == [2]
    with pytest.raises(UsageError, match="needs the per-run values"):
        best_table(df, MANIFEST, ci="bootstrap")
    with pytest.raises(UsageError, match="unknown metric"):
        best_table(df, MANIFEST, metric="fun")
