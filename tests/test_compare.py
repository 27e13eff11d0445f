"""engagerl compare and engagerl tune: statistics by hand, the CLI end to end, bad input."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

pytest.importorskip("scipy")
pytest.importorskip("matplotlib")

from engagerl.cli import main  # noqa: E402
from engagerl.compare.run import (  # noqa: E402
    iqm,
    iqm_interval,
    kernel_params,
    prob_improvement,
    prob_improvement_interval,
    stratified_iqm_interval,
)
from engagerl.experiments.configs import get_config  # noqa: E402
from engagerl.models import DEFAULTS, MODELS, preset_params  # noqa: E402


def test_iqm_by_hand():
    # 8 values: the middle 50 % are the 3rd..6th smallest.
    x = np.array([100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, -50.0])
    assert float(iqm(x)) == pytest.approx((2 + 3 + 4 + 5) / 4)
    lo, hi = iqm_interval(np.arange(40.0), seed=1)
    assert lo < float(iqm(np.arange(40.0))) < hi and hi - lo < 15


def test_probability_of_improvement_by_hand():
    x = np.array([1.0, 2.0, 3.0])
    y = np.array([2.0, 2.0])
    # pairs (x, y): 1<2 (0, 0), 2=2 (1/2, 1/2), 3>2 (1, 1): 3 / 6
    assert prob_improvement(x, y) == pytest.approx(0.5)
    assert prob_improvement(np.array([5.0, 6.0]), np.array([1.0, 2.0])) == 1.0
    assert prob_improvement(np.array([1.0]), np.array([5.0, 6.0])) == 0.0
    rng = np.random.default_rng(0)
    a, b = rng.normal(1, 1, 200), rng.normal(0, 1, 200)
    p = prob_improvement(a, b)
    assert abs(p - 0.76) < 0.05  # Phi(1 / sqrt 2)
    lo, hi = prob_improvement_interval(a, b, seed=3)
    assert lo < p < hi and lo > 0.6
    # the stratified interval of two identical groups brackets their IQM
    lo, hi = stratified_iqm_interval([np.arange(20.0), np.arange(20.0)], seed=0)
    assert lo < 9.5 < hi


def test_headpose_presets_hold_the_experiment_learners():
    exp = get_config("calibrated")
    learn = exp.params()
    for agent, m in MODELS.items():
        p = kernel_params(agent, "headpose-step")
        for k in ("gamma", "alpha_c", "alpha_a", "alpha_q"):
            if k in m.uses:
                assert p[k] == learn[k], (agent, k)
        assert kernel_params(agent, "tcds") == preset_params(agent, "tuned")
    assert kernel_params("d-ucb", "headpose-noise")["tau1"] == DEFAULTS["tau1"]


@pytest.mark.parametrize("model", ["meta", "d-ucb"])
def test_headpose_tuning_task_is_the_step_protocol(model):
    from engagerl.experiments.protocols import step_schedule
    from engagerl.sweep import load_spec

    exp = get_config("calibrated")
    sweep = load_spec(f"{model}-headpose-tuned").task
    task = exp.task(step_schedule(exp.step_period, exp.step_count, exp.mu_base,
                                  exp.mu_perturbed))
    np.testing.assert_array_equal(sweep.vector(), task.vector())
    for a, b in zip(sweep.schedule_arrays(), task.schedule_arrays(), strict=True):
        np.testing.assert_array_equal(a, b)
    assert sweep.cube_yaws == task.cube_yaws and sweep.n_actions == task.n_actions == 1


def _run(capsys, *argv):
    code = main(list(argv))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_compare_quick_end_to_end(tmp_path, capsys):
    out = tmp_path / "cmp"
    agents = "meta,d-ucb,eps-greedy"
    code, text, err = _run(capsys, "compare", "--quick", "--runs", "6", "--agents", agents,
                           "--out", str(out), "--no-progress")
    assert code == 0, err
    rows = list(csv.DictReader((out / "compare.csv").open()))
    protocols = {"tcds", "headpose-step", "headpose-impulse", "headpose-noise", "all"}
    assert {r["protocol"] for r in rows} == protocols
    assert len(rows) == 5 * 3
    for r in rows:
        assert 0 <= float(r["mean"]) <= 10 and int(r["runs"]) in (6, 24)
        assert float(r["iqm_ci_low"]) <= float(r["iqm"]) <= float(r["iqm_ci_high"])
        if r["agent"] == "meta":
            assert r["p_meta_beats"] == "nan"
        else:
            assert 0 <= float(r["p_ci_low"]) <= float(r["p_meta_beats"]) <= float(r["p_ci_high"])
    # the same runs through the engine directly give the same TCDS mean
    from engagerl.engine import simulate
    from engagerl.experiments.protocols import protocol_seed
    from engagerl.task import TaskConfig

    res = simulate("d-ucb", preset_params("d-ucb", "tuned"), runs=6,
                   seed=protocol_seed(0, "compare-tcds"), task=TaskConfig(blocks=2))
    tcds = next(r for r in rows if r["protocol"] == "tcds" and r["agent"] == "d-ucb")
    assert float(tcds["mean"]) == pytest.approx(float(res.mean_engagement.mean()), rel=1e-12)
    tables = list(csv.DictReader((out / "compare_tables.csv").open()))
    assert {r["metric"] for r in tables} == {"engagement_mad", "param_mad", "max_deviation",
                                             "trials_to_90"}
    assert {int(r["duration"]) for r in tables} == {1, 5, 10}
    md = (out / "compare.md").read_text()
    assert "## headpose-impulse" in md and "Table IV" in md and "Where meta wins" in md
    man = json.loads((out / "manifest.json").read_text())
    assert man["settings"]["runs"] == 6 and man["settings"]["agents"] == agents.split(",")
    for fig in ("curves.png", "profiles.png"):
        assert (out / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*tmp"))  # no temporaries left
    # same seed, same numbers
    out2 = tmp_path / "cmp2"
    assert _run(capsys, "compare", "--quick", "--runs", "6", "--agents", agents,
                "--out", str(out2), "--no-progress")[0] == 0
    a = [r["iqm"] for r in rows]
    b = [r["iqm"] for r in csv.DictReader((out2 / "compare.csv").open())]
    assert a == b


def test_compare_quick_warns_on_the_terminal_and_in_the_first_line(tmp_path, capsys):
    argv = ("--agents", "meta,fixed", "--protocols", "tcds", "--runs", "2", "--no-progress")
    code, text, err = _run(capsys, "compare", "--quick", *argv, "--out", str(tmp_path / "q"))
    assert code == 0, err
    assert err.startswith("engagerl compare: warning: a quick comparison (--quick")
    assert "may differ from, even reverse, the full comparison's" in err
    first = (tmp_path / "q" / "compare.md").read_text().splitlines()[0]
    assert first.startswith("> **Warning: a quick comparison") and "reverse" in first
    assert "quick" in text
    code, _, err = _run(capsys, "compare", *argv, "--out", str(tmp_path / "full"))
    assert code == 0 and "warning" not in err
    assert (tmp_path / "full" / "compare.md").read_text().startswith("# Baselines beside meta")


@pytest.mark.parametrize("argv, message", [
    (["--agents", "meta,nope"], "unknown agent"),
    (["--agents", "meta,meta"], "twice"),
    (["--protocols", "tcds,moon"], "unknown --protocols"),
    (["--runs", "1"], "at least 2 runs"),
    (["--config", "nope"], "unknown experiment configuration"),
])
def test_compare_bad_input_is_one_line(tmp_path, capsys, argv, message):
    code, _, err = _run(capsys, "compare", "--quick", *argv, "--out", str(tmp_path / "o"),
                        "--no-progress")
    assert code == 2 and message in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_compare_refuses_a_file_as_out(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    code, _, err = _run(capsys, "compare", "--quick", "--out", str(f))
    assert code == 2 and "existing file" in err


def test_deep_agent_without_the_extra(tmp_path, capsys):
    from engagerl import deep

    if deep.available():
        pytest.skip("the deep extra is installed here")
    code, _, err = _run(capsys, "compare", "--quick", "--agents", f"meta,{deep.DEEP_AGENTS[0]}",
                        "--out", str(tmp_path / "o"))
    assert code == 2 and "pip install" in err


@pytest.mark.parametrize("name", ["tuned", "tuned-headpose"])
def test_tuned_preset_file_records_the_search(name):
    from importlib import resources

    data = json.loads(resources.files("engagerl").joinpath(f"data/{name}.json").read_text())
    assert data["format"] == 1 and set(data["models"]) == set(MODELS)
    budgets = {(e["search"]["samples"], e["search"]["runs"], e["stage2"]["top"],
                e["stage2"]["runs"]) for e in data["models"].values()}
    assert budgets == {(10000, 2, 20, 100)}  # the same budget for every kernel agent
    for model, e in data["models"].items():
        assert e["command"].startswith("engagerl tune")
        assert e["search"]["sweep"] == (f"{model}-tuned" if name == "tuned"
                                        else f"{model}-headpose-tuned")
        assert e["search"]["seed"] != 0 and e["stage2"]["seed"] != e["search"]["seed"]
        assert math.isfinite(e["stage2"]["engagement_mean"])


def test_tune_runs_and_resumes(tmp_path, capsys, monkeypatch):
    # A tiny budget through the real sweep engine: write the preset file, then keep the
    # entries of models not tuned in a second call.
    from engagerl.compare import tune as tune_mod
    from engagerl.sweep import load_spec

    real = load_spec

    def small(name):
        import dataclasses
        return dataclasses.replace(real(name), samples=6, runs=2)

    monkeypatch.setattr("engagerl.sweep.load_spec", small)
    preset = tmp_path / "tuned.json"
    tune_mod.tune(["fixed"], tmp_path / "r", preset, command="engagerl tune test", top=3,
                  runs=4, note=lambda s: None)
    tune_mod.tune(["d-ucb"], tmp_path / "r", preset, command="engagerl tune test", top=3,
                  runs=4, note=lambda s: None)
    data = json.loads(preset.read_text())
    assert list(data["models"]) == ["fixed", "d-ucb"]
    e = data["models"]["d-ucb"]
    assert set(e["params"]) == set(MODELS["d-ucb"].uses)
    assert e["search"]["samples"] == 6 and e["stage2"]["runs"] == 4
    assert 1 <= e["stage2"]["stage1_rank"] <= 3
    # the winner is the best stage-2 mean of the three re-run settings
    from engagerl.sweep import load_results
    _, df = load_results(tmp_path / "r" / "d-ucb" / "top")
    assert e["stage2"]["engagement_mean"] == pytest.approx(df["engagement_mean"].max())


@pytest.mark.slow
def test_compare_with_a_deep_agent(tmp_path, capsys):
    from engagerl import deep

    if not deep.available():
        pytest.skip(deep.missing() or "the deep extra is absent")
    out = tmp_path / "deep"
    code, _, err = _run(capsys, "compare", "--quick", "--agents", "meta,pdqn",
                        "--protocols", "tcds", "--deep-runs", "1", "--out", str(out),
                        "--no-progress")
    assert code == 0, err
    rows = {r["agent"]: r for r in csv.DictReader((out / "compare.csv").open())}
    assert rows["pdqn"]["runs"] == "1" and 0 <= float(rows["pdqn"]["mean"]) <= 10
    assert rows["pdqn"]["p_ci_low"] == "nan"  # one run: no interval, and none claimed
    assert "too few runs for an interval: pdqn" in (out / "compare.md").read_text()


def test_deep_agent_on_the_headpose_protocols(monkeypatch):
    """A deep agent runs every head-pose protocol: one learning run per condition (the step
    schedule; each impulse duration; each noise level, its sigma_n passed on), scored as the
    mean engagement after each trial averaged over the conditions."""
    from engagerl import deep
    from engagerl.compare import run as cr
    from engagerl.experiments.configs import get_config

    if not deep.available():
        pytest.skip(deep.missing() or "the deep extra is absent")
    calls: list[tuple[dict, np.ndarray]] = []
    real = deep.run_online

    def recording(agent, task_kwargs, **kw):
        e = real(agent, task_kwargs, **kw)
        calls.append((dict(task_kwargs), e))
        return e

    monkeypatch.setattr(deep, "run_online", recording)
    exp = get_config("calibrated").with_changes(onset=10, window=14, durations=(1, 4),
                                                noise_levels=(0.0, 5.0), noise_duration=4,
                                                step_period=8, step_count=2)
    settings = cr.CompareSettings(agents=("meta", "pdqn"), deep_runs=2)
    for protocol, n_cond, steps in (("headpose-step", 1, 16), ("headpose-impulse", 2, 24),
                                    ("headpose-noise", 2, 24)):
        calls.clear()
        r = cr.run_agent("pdqn", protocol, settings, exp)
        assert len(calls) == n_cond
        assert r.scores.shape == (2,) and np.all((0 <= r.scores) & (r.scores <= 10))
        expected = np.mean([e.mean(axis=1) for _, e in calls], axis=0)
        np.testing.assert_allclose(r.scores, expected, rtol=1e-12)
        assert r.curve.shape == (2, steps)
        for kw, _ in calls:
            assert kw["reward_source"] == "headpose" and len(kw["mu_star"]) == steps
        if protocol == "headpose-impulse":  # mu* moved for 1, then 4 trials from the onset
            moved = [sum(m != exp.mu_base for m in kw["mu_star"]) for kw, _ in calls]
            assert moved == [1, 4]
        if protocol == "headpose-noise":
            assert [kw.get("sigma_n") for kw, _ in calls] == [0.0, 5.0]
