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
    assert elapsed < 120  # a few seconds once the kernel is compiled


def test_reproduce_rejects_a_file_as_output(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["reproduce", "--quick", "--out", str(f), "--no-progress"]) == 2
    assert "not a directory" in capsys.readouterr().err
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
