"""The command line: outputs, files and one-line errors."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest

from engagerl.cli import main

DATA = "tests/data/tcds2018"


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_run_json_and_csv(capsys, tmp_path):
    out_csv = tmp_path / "runs.csv"
    code, out, _ = run(capsys, "run", "--model", "meta", "--preset", "tcds-best", "--runs",
                       "5", "--seed", "3", "--json", "--out", str(out_csv),
                       "--task", "blocks=1,block_length=200")
    assert code == 0
    s = json.loads(out)
    for key in ("model", "runs", "steps", "mean_engagement", "std_engagement", "mean_reward",
                "std_reward", "seconds", "agent_steps_per_second"):
        assert key in s
    assert s["runs"] == 5 and s["steps"] == 200
    rows = list(csv.DictReader(out_csv.open()))
    assert len(rows) == 5 and set(rows[0]) == {"run", "mean_engagement", "mean_reward"}
    mean = sum(float(r["mean_engagement"]) for r in rows) / 5
    assert mean == pytest.approx(s["mean_engagement"])


@pytest.mark.parametrize("argv,msg", [
    (["run", "--model", "nope"], "valid models"),
    (["run", "--model", "meta", "--params", "gama=1"], "valid parameters"),
    (["run", "--model", "meta", "--params", "gamma=abc"], "not a number"),
    (["run", "--model", "meta", "--params", "gamma=inf"], "finite"),
    (["run", "--model", "meta", "--task", "blox=3"], "valid"),
    (["run", "--model", "meta", "--runs", "0"], "runs"),
    (["run", "--model", "fixed", "--sigma-trend"], "meta and meta-2 only"),
    (["replay", "--model", "meta", "--log", "missing.csv", "--out", "x.csv"], "does not exist"),
])
def test_user_errors_are_one_line(capsys, argv, msg):
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert msg in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_replay_writes_trace(capsys, tmp_path):
    out = tmp_path / "trace.csv"
    code, text, _ = run(capsys, "replay", "--model", "fixed", "--params",
                        "sigma=20,beta=4,gamma=0.95", "--log", f"{DATA}/experiment31.csv",
                        "--out", str(out))
    assert code == 0 and "log-likelihood" in text
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 601
    for col in ("q1", "act6", "V", "delta", "pa3", "sigma", "r_short", "r_mid", "meta",
                "kalman_v1", "kalman_cov6", "ll_action", "ll_param"):
        assert col in rows[0]


def test_replay_log_missing_columns(capsys, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("prev_action,reward\n1,0\n")
    code, _, err = run(capsys, "replay", "--model", "meta", "--log", str(bad), "--out",
                       str(tmp_path / "o.csv"))
    assert code == 2 and "prev_param" in err
    assert not (tmp_path / "o.csv").exists()


def test_console_script_entry_point():
    proc = subprocess.run([sys.executable, "-m", "engagerl.cli", "run", "--model", "meta",
                           "--runs", "2", "--task", "blocks=1,block_length=50"],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "engagement" in proc.stdout


def test_bench_small(capsys):
    code, out, _ = run(capsys, "bench", "--models", "meta", "--sizes", "1,10", "--steps",
                       "200", "--json")
    assert code == 0
    rows = json.loads(out)
    assert {r["runs"] for r in rows} == {1, 10}
    assert all(r["agent_steps_per_second"] > 0 for r in rows)
