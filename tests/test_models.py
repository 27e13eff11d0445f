"""Models as rule triples, presets, and the stored results of the original (bestModels100)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from engagerl.engine import simulate
from engagerl.errors import UsageError
from engagerl.models import (
    MODELS,
    ORIGINAL_MODELS,
    get_model,
    param_matrix,
    parse_results,
    preset_params,
    stored_results,
)
from engagerl.replay import ll_optimal_action

# The two models whose stored rows of bestModels100.csv this implementation does not reproduce
# (README, "Known deviations"; benchmarks/audit_stored_results.py prints the evidence). Neither
# row is a 100-run estimate at its own parameters: the fixed row's statistics are copied from
# bestModels.csv row 1 (other parameters, 10 runs), and both rows match the best of many 10-run
# groups, as a grid search that keeps its best 10-run mean produces. Strict: if they start to
# pass, the marks must go.
KNOWN_GAPS = {"fixed", "sigma2q"}
GAP_REASON = ("stored row is not a 100-run estimate at its parameters (fixed: statistics of "
              "bestModels.csv row 1; both match a best-of-many 10-run selection); see README")


def test_seven_models_are_distinct_rule_triples():
    originals = [MODELS[m] for m in ORIGINAL_MODELS]  # the baselines are tests/test_baselines.py's
    triples = {(m.values_rule, m.beta_rule, m.sigma_rule) for m in originals}
    assert len(originals) == 7 and len(triples) == 7
    assert [m.number for m in originals] == list(range(1, 8))


def test_presets():
    p = preset_params("meta", "tcds-best")
    assert (p["gamma"], p["alpha_c"], p["alpha_a"], p["tau1"], p["tau2"], p["mu"]) == (
        0.95, 0.4, 0.3, 10.0, 10.0, 0.05)
    assert p["gain"] == 100.0  # g stays at its default for models 5 and 6
    assert preset_params("fixed", "tcds-best")["sigma"] == 19.0
    k = preset_params("kalman-ql", "tcds-best")
    assert (k["gain"], k["bonus"], k["eta"], k["kappa"], k["var_obs"]) == (850, 5, 0.005,
                                                                           0.01, 0.01)
    assert preset_params("meta")["tau2"] == 1000.0
    with pytest.raises(UsageError, match="valid presets"):
        preset_params("meta", "best")
    with pytest.raises(UsageError, match="valid models"):
        get_model("metaa")


def test_param_matrix_validation():
    assert param_matrix({"beta": np.arange(3.0)}, 3)[:, 0].tolist() == [0.0, 1.0, 2.0]
    with pytest.raises(UsageError, match="gamma must be finite"):
        param_matrix({"gamma": float("nan")}, 2)
    with pytest.raises(UsageError, match="tau1"):
        param_matrix({"tau1": 0.0}, 1)
    with pytest.raises(UsageError, match="shape"):
        param_matrix({"beta": np.ones(4)}, 3)


@pytest.mark.slow
@pytest.mark.parametrize("model", [
    pytest.param(m, marks=pytest.mark.xfail(strict=True, reason=GAP_REASON))
    if m in KNOWN_GAPS else m for m in ORIGINAL_MODELS])
def test_stored_results_within_three_standard_errors(model):
    ref = stored_results()[model]
    res = simulate(model, preset_params(model, "tcds-best"), runs=100, seed=0)
    s = res.summary()
    se = np.hypot(s["std_engagement"], ref["std_engagement"]) / np.sqrt(100)
    assert abs(s["mean_engagement"] - ref["mean_engagement"]) < 3 * se, (
        s["mean_engagement"], ref["mean_engagement"], se)


def _read_rows(path):
    with path.open(newline="") as fh:
        return {row["model"]: row for row in csv.DictReader(fh)}


def test_fixed_row_statistics_are_copied_from_bestmodels_row1(data_dir):
    """bestModels100.csv's fixed row carries bestModels.csv row 1's statistics, not its own."""
    new, old = _read_rows(data_dir / "bestModels100.csv"), _read_rows(data_dir / "bestModels.csv")
    stats = [k for k in new["1"] if k != "model" and not k.startswith("p")]
    assert len(stats) == 8
    assert [new["1"][k] for k in stats] == [old["1"][k] for k in stats]  # the same characters
    params = [f"p{i}" for i in range(1, 11)]
    assert [float(new["1"][k]) for k in params] != [float(old["1"][k]) for k in params]
    assert (float(old["1"]["p1"]), float(old["1"]["p5"])) == (49.40244911, 15.0)
    assert (float(new["1"]["p1"]), float(new["1"]["p5"])) == (35.0, 19.0)
    # No other model shares its statistics between the two tables.
    assert all(new[m][k] != old[m][k] for m in "234567" for k in ("mean_engagement",
                                                                   "ll_action_mean"))
    assert parse_results((data_dir / "bestModels.csv").read_text()).keys() == set(ORIGINAL_MODELS)


@pytest.mark.parametrize("model", [
    pytest.param(m, marks=pytest.mark.xfail(strict=True, reason=GAP_REASON))
    if m in KNOWN_GAPS else m for m in ORIGINAL_MODELS])
def test_stored_ll_action_within_three_standard_errors(model):
    """ll_action of bestModels100.csv: the mean over runs of sum_t log max(P(a*), 1e-100).

    It scores the probability of the task's optimal action at each decision, not of the
    decision taken (BBrobotDecides.m, BBrunTask.m). The probabilities come from replaying each
    simulated run's own decisions and rewards; the decision made after trial t is scored
    against the optimum of trial t, the trial just completed (ll_optimal_action).
    """
    ref = stored_results()[model]
    params = preset_params(model, "tcds-best")
    res = simulate(model, params, runs=100, seed=0, trace=True)
    assert res.trace is not None
    ll = ll_optimal_action(model, params, res.trace)
    assert ll.shape == (100,) and np.all(np.isfinite(ll))
    se = np.hypot(ll.std(ddof=1), ref["ll_action_std"]) / np.sqrt(100)
    assert abs(ll.mean() - ref["ll_action_mean"]) < 3 * se, (
        ll.mean(), ref["ll_action_mean"], se)
