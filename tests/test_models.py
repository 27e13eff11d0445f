"""Models as rule triples, presets, and the stored results of the original (bestModels100)."""

from __future__ import annotations

import numpy as np
import pytest

from engagerl.engine import simulate
from engagerl.errors import UsageError
from engagerl.models import MODELS, get_model, param_matrix, preset_params, stored_results

# The two models whose stored means this implementation does not reach (see README,
# "Known deviations"): every logged quantity of the fixed model replays exactly, so the gap
# lies in something the published code does not show (its sampling helpers are not part of
# it). Strict: if they start to pass, the marks must go.
KNOWN_GAPS = {"fixed", "sigma2q"}


def test_seven_models_are_distinct_rule_triples():
    triples = {(m.values_rule, m.beta_rule, m.sigma_rule) for m in MODELS.values()}
    assert len(MODELS) == 7 and len(triples) == 7
    assert [m.number for m in MODELS.values()] == list(range(1, 8))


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
    with pytest.raises(UsageError, match="non-finite"):
        param_matrix({"gamma": float("nan")}, 2)
    with pytest.raises(UsageError, match="tau1"):
        param_matrix({"tau1": 0.0}, 1)
    with pytest.raises(UsageError, match="shape"):
        param_matrix({"beta": np.ones(4)}, 3)


@pytest.mark.slow
@pytest.mark.parametrize("model", [
    pytest.param(m, marks=pytest.mark.xfail(strict=True, reason="known gap, see README"))
    if m in KNOWN_GAPS else m for m in MODELS])
def test_stored_results_within_three_standard_errors(model):
    ref = stored_results()[model]
    res = simulate(model, preset_params(model, "tcds-best"), runs=100, seed=0)
    s = res.summary()
    se = np.hypot(s["std_engagement"], ref["std_engagement"]) / np.sqrt(100)
    assert abs(s["mean_engagement"] - ref["mean_engagement"]) < 3 * se, (
        s["mean_engagement"], ref["mean_engagement"], se)
