"""``engagerl reproduce`` and ``engagerl calibrate``: files, report structure, protocols."""

from __future__ import annotations

import csv
import json
import re
import time
from pathlib import Path

import numpy as np
import pytest

from engagerl.cli import main
from engagerl.experiments.configs import CONFIGS, DEFAULT_CONFIG, get_config
from engagerl.experiments.paper import CLAIMS, TABLE_FILES, TABLES
from engagerl.experiments.protocols import impulse_schedule, protocol_seed, step_schedule
from engagerl.experiments.report import REPORT_SECTIONS
from engagerl.experiments.tables import score_means

FIGURES = ("fig1_tcds.png", "fig2_estimate_vs_real.png", "fig3_step_changes.png",
           "fig4_impulses.png", "fig5_mad_vs_duration.png", "fig6_mad_vs_noise.png")


def test_paper_tables_are_complete():
    assert [t.number for t in TABLES] == ["I", "II", "III", "IV"]
    for t in TABLES:
        assert t.durations == tuple(range(1, 11))
        for d in t.durations:
            assert t.cell(d, "q25") <= t.cell(d, "q75")
            assert t.cell(d, "std") > 0
    assert TABLES[0].cell(1, "mean") == 0.34939  # Table I, duration 1
    assert TABLES[3].cell(10, "q75") == 16.0  # Table IV, duration 10


def test_score_of_the_paper_itself():
    # The paper's own means: inside its IQR except where the distribution is skewed
    # (Table IV, duration 1: mean 1.4 above q75 = 0).
    means = {t.key: [t.cell(d, "mean") for d in t.durations] for t in TABLES}
    s = score_means(means, list(range(1, 11)))
    assert s.cells == 40
    assert s.distance == 0.0
    assert s.hits == 39 and not s.inside["trials_to_90"][0]


def test_schedules():
    mu = impulse_schedule(10, 4, 3, 5.0, 10.0)
    assert mu.tolist() == [5, 5, 5, 5, 10, 10, 10, 5, 5, 5]
    assert step_schedule(2, 3, 5.0, 10.0).tolist() == [5, 5, 10, 10, 5, 5]
    with pytest.raises(ValueError):
        impulse_schedule(10, 8, 3, 5.0, 10.0)
    assert protocol_seed(0, "a") != protocol_seed(0, "b")
    assert protocol_seed(1, "a") != protocol_seed(0, "a")


def test_configs_are_valid_and_documented():
    assert DEFAULT_CONFIG in CONFIGS
    for exp in CONFIGS.values():
        assert exp.description
        task = exp.task(np.full(3, exp.mu_base))
        assert task.reward_source == "headpose"
        if exp.fitted:
            assert "engagerl calibrate" in exp.provenance
    with pytest.raises(Exception, match="unknown experiment configuration"):
        get_config("nope")


def _check_outputs(out: Path) -> str:
    for name in FIGURES:
        p = out / "figures" / name
        assert p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    for table in TABLES:
        path = out / "tables" / TABLE_FILES[table.key]
        with path.open() as fh:
            rows = list(csv.reader(fh))
        assert rows[0][:5] == ["duration", "mean", "std", "q25", "q75"]
        assert [int(r[0]) for r in rows[1:]] == list(range(1, 11))
        for r in rows[1:]:
            mean, std, q25, q75 = map(float, r[1:5])
            assert std >= 0 and q25 <= q75
    report = (out / "report.md").read_text()
    pos = [report.index(s) for s in REPORT_SECTIONS]
    assert pos == sorted(pos)
    for table in TABLES:
        assert f"### Table {table.number} -" in report
    # each table: 10 rows set beside the paper, each cell marked
    rows = re.findall(r"^\| (\d+) \| [-\d.]+ \[.*\| (yes|no) \|$", report, flags=re.M)
    assert len(rows) == 40
    for cid in CLAIMS:
        assert re.search(rf"^\| {cid} \|.*\| (PASS|FAIL) \|$", report, flags=re.M), cid
    return report


def test_reproduce_quick(tmp_path, capsys):
    out = tmp_path / "repro"
    t0 = time.perf_counter()
    assert main(["reproduce", "--quick", "--out", str(out), "--seed", "3",
                 "--no-progress"]) == 0
    elapsed = time.perf_counter() - t0
    text = capsys.readouterr().out
    assert "Tables I-IV:" in text and "claims:" in text
    report = _check_outputs(out)
    assert "--quick" in report
    assert "the calibration's targets" in report and "C3 and the published code" in report
    assert "none reaches Table IV >= 7/10" in report  # the readings' verdict, in one sentence
    # every figure has a one-line caption saying how many runs it shows
    for label in ("Fig. 1", "Fig. 3", "Fig. 4", "Fig. 5", "Fig. 6"):
        caption = report.split(f"### {label}\n", 1)[1].split("\n\n")[1]
        assert "runs" in caption, label
    assert elapsed < 120  # a few seconds once the kernel is compiled


def test_reproduce_rejects_a_file_as_output(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["reproduce", "--quick", "--out", str(f), "--no-progress"]) == 2
    assert "is an existing file" in capsys.readouterr().err
    assert main(["reproduce", "--quick", "--config", "nope", "--out", str(tmp_path / "o"),
                 "--no-progress"]) == 2


def test_calibrate_quick(tmp_path, capsys):
    out = tmp_path / "cal"
    assert main(["calibrate", "--quick", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "table means inside the paper's IQR" in text
    best = json.loads((out / "best.json").read_text())
    assert set(best["score"]) >= {"hits", "loss", "distance", "per_table"}
    assert best["experiment"]["person"]
    with (out / "candidates.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) >= 5 and "hits" in rows[0] and "person.width" in rows[0]


@pytest.mark.slow
def test_reproduce_full_under_a_minute(tmp_path):
    main(["reproduce", "--quick", "--out", str(tmp_path / "warm"), "--no-progress"])
    out = tmp_path / "full"
    t0 = time.perf_counter()
    assert main(["reproduce", "--out", str(out), "--no-progress"]) == 0
    assert time.perf_counter() - t0 < 60
    _check_outputs(out)


def test_search_keeps_meta_learning_active():
    from engagerl.experiments import calibration as cal

    ratio = cal.find_dimension(cal.SEARCH_SPACE, "agent.tau_ratio")
    assert ratio.low >= 2.0 and ratio.high <= 100.0
    names = {d.name for d in cal.SEARCH_SPACE}
    assert "agent.tau2" not in names and "agent.mu" not in names and "agent.gain" not in names
    cand = {"agent.tau1": 4.0, "agent.tau_ratio": 10.0, "agent.meta_drive": 2.0,
            "agent.sigma_drive": 8.0, "agent.gamma": 0.7}
    p = cal.agent_params(cand)
    assert p["tau2"] == pytest.approx(40.0)
    assert p["mu"] * p["tau2"] == pytest.approx(2.0)
    assert p["gain"] * p["mu"] * p["tau2"] == pytest.approx(8.0)
    assert p["gamma"] == 0.7
    base = get_config("spec-first-try")  # tau2 = 5 < tau1 = 10: projected into the space
    start = cal.candidate_of(base, cal.SEARCH_SPACE)
    assert start["agent.tau_ratio"] == 2.0
    exp = cal.apply(base, start)
    assert exp.params()["tau2"] == pytest.approx(2.0 * exp.params()["tau1"])
    # every draw of the space keeps tau2 >= 2 tau1
    rng = np.random.default_rng(0)
    for _ in range(50):
        draw = {d.name: d.draw(rng) for d in cal.SEARCH_SPACE if d.group == "agent"}
        q = cal.agent_params(draw)
        assert q["tau2"] >= 2.0 * q["tau1"] - 1e-9


def test_claim_c9h_reads_beta_and_sigma_at_step_changes():
    from engagerl.experiments.claims import c9h_meta_exploration_headpose
    from engagerl.experiments.protocols import TRACE_KEYS, StepResult

    period, n = 100, 400
    mu = step_schedule(period, 4, 5.0, 10.0)

    def result(active: bool) -> StepResult:
        tr = {k: np.full((3, n + 1), 1.0) for k in TRACE_KEYS}
        tr["beta"][:] = 2.2
        tr["sigma"][:] = 0.5
        tr["engagement"][:] = 9.5
        if active:
            for s in range(period, n, period):
                tr["beta"][:, s + 1: s + 21] = 1.9
                tr["sigma"][:, s + 1: s + 21] = 2.0
        return StepResult(mu, tr)

    assert c9h_meta_exploration_headpose(result(True), period).passed
    off = c9h_meta_exploration_headpose(result(False), period)
    assert not off.passed and off.shortfall > 0


def test_meta_sigma_rule_is_a_named_setting():
    from engagerl.experiments.protocols import run_steps

    with pytest.raises(Exception, match="meta_sigma"):
        get_config("spec-first-try").with_changes(meta_sigma="nope")
    base = get_config("spec-first-try").with_changes(agent={"tau2": 50.0, "gain": 5.0})
    level = run_steps(base, runs=4, seed=1)
    eq8 = run_steps(base.with_changes(meta_sigma="eq8"), runs=4, seed=1)
    # both start at sigma_0 = 1; the level rule then follows m1, the trend rule r_short - r_long
    assert level.trace["sigma"][:, 0] == pytest.approx(1.0)
    assert eq8.trace["sigma"][:, 0] == pytest.approx(1.0)
    assert not np.allclose(level.trace["sigma"], eq8.trace["sigma"])
    assert base.agent_options().sigma_trend is False
    assert base.with_changes(meta_sigma="eq8").agent_options().sigma_trend is True


def test_parse_seeds():
    from engagerl.errors import UsageError
    from engagerl.experiments.seeds import parse_seeds

    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("5,1, 9") == [5, 1, 9]
    assert parse_seeds("0-2,7") == [0, 1, 2, 7]
    for bad in ("3-1", "a", "", "1,1", "-2", "0-"):
        with pytest.raises(UsageError, match="--seeds"):
            parse_seeds(bad)


def test_iqr_overlap_by_hand():
    from engagerl.experiments.seeds import iqr_overlap

    assert iqr_overlap(0.0, 2.0, 1.0, 3.0) == pytest.approx(1.0 / 3.0)  # [1, 2] of [0, 3]
    assert iqr_overlap(0.0, 1.0, 2.0, 3.0) == 0.0
    assert iqr_overlap(1.0, 2.0, 1.0, 2.0) == 1.0
    assert iqr_overlap(0.0, 0.0, 0.0, 0.0) == 1.0  # Table IV, D = 1: both quartiles 0
    assert iqr_overlap(0.0, 1.0, 0.0, 0.0) == 1.0  # the paper's point inside our range
    assert iqr_overlap(1.0, 3.0, 0.0, 0.0) == 0.0


def test_expected_spread_of_identical_runs_is_a_point():
    from engagerl.experiments.seeds import expected_spread

    # every run has the paper's own means: each resample scores the paper's 39/40
    row = np.array([t.cell(d, "mean") for t in TABLES for d in t.durations])
    sp = expected_spread(np.tile(row, (30, 1)), list(range(1, 11)), runs=10, draws=50)
    assert sp.pooled_hits == 39 and set(sp.hits.tolist()) == {39}


def test_reproduce_seeds_reports_the_distribution(tmp_path, capsys):
    out = tmp_path / "seeds"
    assert main(["reproduce", "--quick", "--seeds", "2-3", "--out", str(out),
                 "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "over 2 seeds" in text and "10-run sampling alone" in text
    with (out / "tables" / "seed_scores.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["seed"] for r in rows] == ["2", "3"]
    report = (out / "report.md").read_text()
    assert "## Scores over seeds" in report and "(seed 2)" in report
    # seed 2's row equals a plain reproduction at seed 2
    assert main(["reproduce", "--quick", "--seed", "2", "--out", str(tmp_path / "one"),
                 "--no-progress"]) == 0
    hits = re.search(r"Tables I-IV: (\d+)/40", capsys.readouterr().out)
    assert hits is not None and rows[0]["hits"] == hits.group(1)
    assert main(["reproduce", "--quick", "--seed", "1", "--seeds", "0-1", "--out",
                 str(tmp_path / "x"), "--no-progress"]) == 2
    assert "not both" in capsys.readouterr().err
    assert main(["reproduce", "--quick", "--seeds", "4-2", "--out", str(tmp_path / "y"),
                 "--no-progress"]) == 2


def test_recovery_readings_by_hand():
    from engagerl.experiments.protocols import recovery_reading
    from engagerl.metrics import PerturbationWindow

    # onset 2, a 1-trial impulse (trial 3), window 5 (trials 3..7)
    win = PerturbationWindow(onset=2, duration=1, window=5)
    e = np.array([[5.0, 8.0, 8.0, 6.0, 7.0, 7.5, 8.5, 9.5]])
    e_hat = np.array([[5.0, 9.0, 9.5, 8.0, 9.1, 8.0, 8.0, 8.0]])
    # pre-level: 90 % of e after trial 2 (8.0) is 7.2; after trial 3: 6.0, 7.0, 7.5: 2 trials
    t, c = recovery_reading("pre-level", e, e_hat, win)
    assert (t[0], c[0]) == (2.0, False)
    # estimate: e_hat after trial 3 is 8.0, then 9.1: 1 trial
    t, c = recovery_reading("estimate", e, e_hat, win)
    assert (t[0], c[0]) == (1.0, False)
    with pytest.raises(ValueError):
        recovery_reading("nine", e, e_hat, win)
    with pytest.raises(Exception, match="recovery"):
        get_config("calibrated").with_changes(recovery="ten")


def test_readings_are_named_settings_of_the_search():
    from engagerl.experiments import calibration as cal
    from engagerl.experiments.readings import READINGS, get_reading

    names = [r.name for r in READINGS]
    assert len(set(names)) == len(names)
    eta = get_reading("eta-free").space()
    assert {"person.eta1", "person.eta2"} <= {d.name for d in eta}
    assert len(eta) == len(cal.SEARCH_SPACE) + 2
    wide = get_reading("protocol-wide").space()
    assert len(wide) == len(cal.SEARCH_SPACE)
    assert 1000 in cal.find_dimension(wide, "protocol.onset").choices
    base = get_config("calibrated")
    assert get_reading("six-actions").base(base).task([5.0]).n_actions == 6
    assert get_reading("t90-estimate").base(base).recovery == "estimate"
    assert get_reading("instant-estimate").base(base).task([5.0]).hp_map == "instant"
    with pytest.raises(Exception, match="unknown reading"):
        get_reading("nope")


def test_readings_command_writes_its_table(tmp_path, capsys):
    out = tmp_path / "readings"
    assert main(["readings", "--only", "as-calibrated,t90-estimate", "--samples", "1",
                 "--agents", "1", "--generations", "0", "--elite", "1", "--validate", "1",
                 "--runs", "5", "--refine-runs", "5", "--validate-runs", "5", "--seeds", "0",
                 "--out", str(out), "--no-progress"]) == 0
    md = (out / "readings.md").read_text()
    assert "`t90-estimate`" in md and "engagerl readings" in md
    with (out / "readings.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["reading"] for r in rows] == ["as-calibrated", "t90-estimate"]
    assert (out / "tradeoff_table3_table4.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["calibrate", "--quick", "--reading", "nope", "--out", str(tmp_path / "c"),
                 "--no-progress"]) == 2
    assert "unknown reading" in capsys.readouterr().err
