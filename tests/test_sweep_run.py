"""Running sweeps locally: results, determinism, resume after interruption, analysis."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from _sweep_util import (
    LONG,
    SMALL,
    assert_same_results,
    chunk_files,
    reference,
    results,
    spec_of,
    temp_files,
)
from engagerl.cli import main
from engagerl.errors import UsageError
from engagerl.sweep import Plan, SweepStore, load_results, run_sweep
from engagerl.sweep.executors import InProcessExecutor, LocalExecutor
from engagerl.sweep.spec import load_spec


class Interrupt(Exception):
    pass


@pytest.fixture(scope="module")
def small():
    spec = spec_of(SMALL)
    return spec, reference(spec)


@pytest.fixture(scope="module")
def small_dir(tmp_path_factory, small):
    spec, _ = small
    out = tmp_path_factory.mktemp("small") / "ref"
    report = run_sweep(spec, out, chunk_size=5, progress=False)
    assert report.complete and report.new_chunks == 5 and report.new_settings == 24
    return out


def test_results_equal_a_direct_engine_call(small, small_dir):
    spec, (e, r) = small
    df = results(small_dir)
    plan = Plan(spec)
    assert list(df["setting"]) == list(range(24))
    np.testing.assert_array_equal(df[list(plan.names)].to_numpy(), plan.values(0, 24))
    np.testing.assert_array_equal(np.stack(df["engagement_runs"].to_numpy()), e)
    np.testing.assert_array_equal(np.stack(df["reward_runs"].to_numpy()), r)
    np.testing.assert_array_equal(df["engagement_mean"], e.mean(axis=1))
    np.testing.assert_allclose(df["engagement_std"], e.std(axis=1, ddof=1), rtol=0, atol=0)
    np.testing.assert_array_equal(df["reward_mean"], r.mean(axis=1))
    assert (df["runs"] == 3).all()
    assert len(chunk_files(small_dir)) == 5 and not temp_files(small_dir)


def test_manifest_records_the_sweep(small, small_dir):
    spec, _ = small
    m = json.loads((small_dir / "manifest.json").read_text())
    assert m["identity"] == spec.identity()
    assert m["sweep"]["model"] == "meta" and m["sweep"]["n_settings"] == 24
    assert m["sweep"]["swept"] == ["gamma", "alpha_a", "tau1", "mu"]
    assert m["seeds"]["seed"] == 11 and "setting * runs + r" in m["seeds"]["run_ids"]
    assert m["versions"]["engagerl"] and "git_revision" in m
    assert m["sessions"][0]["chunk_size"] == 5


@pytest.mark.parametrize("chunk_size", [1, 7, 24])
def test_chunk_size_does_not_change_results(tmp_path, small, small_dir, chunk_size):
    spec, _ = small
    run_sweep(spec, tmp_path / "o", chunk_size=chunk_size, progress=False)
    assert_same_results(results(tmp_path / "o"), results(small_dir))
    assert len(chunk_files(tmp_path / "o")) == -(-24 // chunk_size)


def test_two_local_worker_processes_give_the_same_results(tmp_path, small, small_dir):
    spec, _ = small
    report = run_sweep(spec, tmp_path / "o", executor=LocalExecutor(2), chunk_size=3,
                       progress=False)
    assert report.complete and "2 workers" in report.executor
    assert_same_results(results(tmp_path / "o"), results(small_dir))


def test_local_pool_survives_a_killed_worker_process(tmp_path):
    spec = spec_of(LONG)
    ex = LocalExecutor(2)
    killed = []

    def kill_one_worker(unit, res, path):
        if len(chunk_files(tmp_path / "o")) >= 3 and not killed and ex._pool is not None:
            pid = next(iter(ex._pool._processes))
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    report = run_sweep(spec, tmp_path / "o", executor=ex, progress=False,
                       on_chunk=kill_one_worker)
    assert killed and ex.restarts == 1
    assert report.complete and report.new_chunks == 40 and not temp_files(tmp_path / "o")
    df = results(tmp_path / "o")
    assert list(df["setting"]) == list(range(160))
    e, _ = reference(spec)
    np.testing.assert_array_equal(np.stack(df["engagement_runs"].to_numpy()), e)


def test_interrupted_sweep_resumes_without_loss_or_duplicates(tmp_path, small, small_dir,
                                                              capsys):
    spec, _ = small
    out = tmp_path / "o"
    seen = []

    def stop_after_two(unit, res, path):
        seen.append(path)
        if len(seen) == 2:
            raise Interrupt

    with pytest.raises(Interrupt):
        run_sweep(spec, out, chunk_size=5, progress=False, on_chunk=stop_after_two)
    assert chunk_files(out) == sorted(seen) and not temp_files(out)
    report = run_sweep(spec, out, chunk_size=5, progress=False)
    assert report.resumed_settings == 10 and report.new_settings == 14 and report.complete
    assert_same_results(results(out), results(small_dir))
    # a finished sweep runs nothing more; other code than the first session's is flagged
    m = json.loads((out / "manifest.json").read_text())
    m["git_revision"] = "0" * 40
    (out / "manifest.json").write_text(json.dumps(m))
    again = run_sweep(spec, out, chunk_size=5, progress=False)
    assert "resuming a sweep started with engagerl" in capsys.readouterr().err
    assert again.new_chunks == 0 and again.resumed_settings == 24
    assert len(json.loads((out / "manifest.json").read_text())["sessions"]) == 3


def test_resume_with_another_chunk_size_runs_only_the_missing_settings(tmp_path, small,
                                                                       small_dir):
    spec, _ = small
    out = tmp_path / "o"
    run_sweep(spec, out, chunk_size=5, progress=False, max_chunks=3)
    assert len(chunk_files(out)) == 3
    report = run_sweep(spec, out, chunk_size=7, progress=False)
    assert report.new_settings == 24 - 15 and report.complete
    assert_same_results(results(out), results(small_dir))
    names = [p.name for p in chunk_files(out)]
    assert any(n.startswith("chunk-000000015-000000021-") for n in names)


def test_failed_write_leaves_no_partial_file(tmp_path, small, monkeypatch):
    import pyarrow.parquet as pq

    spec, _ = small
    out = tmp_path / "o"
    real = pq.write_table
    calls = []

    def half_then_fail(table, where, **kw):
        calls.append(where)
        if len(calls) == 2:
            Path(where).write_bytes(b"PAR1 truncated")
            raise OSError("disk full")
        return real(table, where, **kw)

    monkeypatch.setattr(pq, "write_table", half_then_fail)
    with pytest.raises(UsageError, match=r"cannot write settings 5\.\.9: disk full "
                                         r"\(5/24 settings are saved"):
        run_sweep(spec, out, chunk_size=5, progress=False)
    assert len(chunk_files(out)) == 1 and not temp_files(out)
    monkeypatch.setattr(pq, "write_table", real)
    # a temporary file left by a writer killed mid-write is cleared on resume
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    (out / f".chunk-000000005-000000010-0000000000000000.parquet.{dead}-0badc0de.tmp"
     ).write_bytes(b"x")
    run_sweep(spec, out, chunk_size=5, progress=False)
    assert len(chunk_files(out)) == 5 and not temp_files(out)
    assert len(load_results(out)[1]) == 24


def test_a_directory_of_another_sweep_is_refused(tmp_path, small, small_dir):
    spec, _ = small
    other = spec_of(SMALL.replace("gain = 80", "gain = 90"))
    with pytest.raises(UsageError, match="holds the results of a different sweep"):
        run_sweep(other, small_dir, progress=False)
    # a stray chunk file of another sweep is refused too
    out = tmp_path / "o"
    run_sweep(spec, out, chunk_size=24, progress=False)
    name = chunk_files(out)[0].name
    bad = out / name.replace(name[-24:-8], "0123456789abcdef")
    chunk_files(out)[0].rename(bad)
    # ... moved aside (not deleted) and its settings run again
    notes = []
    report = run_sweep(spec, out, progress=False, note=notes.append)
    assert report.complete and report.rejected == 1 and report.new_settings == 24
    assert "has a name whose hash is not this sweep's" in notes[0]
    assert (out / "rejected" / bad.name).is_file() and not bad.exists()


def test_sigkill_mid_sweep_then_resume(tmp_path):
    """Kill the sweep process with SIGKILL at an arbitrary moment, then run it again."""
    sweep_file = tmp_path / "long.toml"
    sweep_file.write_text(LONG)
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "engagerl.cli", "sweep", str(sweep_file), "--out", str(out),
           "--workers", "1", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while len(chunk_files(out)) < 3 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = chunk_files(out)
    assert 3 <= len(partial) < 40, proc.stderr.read().decode() if proc.stderr else ""
    # every file under a final name is whole: all of them read, one row per setting
    covered = sum(c.stop - c.start for c in SweepStore(out).chunks())
    assert len(load_results(out)[1]) == covered
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "160/160 settings done" in done.stdout
    assert not temp_files(out) and len(chunk_files(out)) == 40
    df = results(out)
    assert list(df["setting"]) == list(range(160))
    spec = load_spec(sweep_file)
    e, r = reference(spec)
    np.testing.assert_array_equal(np.stack(df["engagement_runs"].to_numpy()), e)
    np.testing.assert_array_equal(np.stack(df["reward_runs"].to_numpy()), r)


def test_cli_sweep_and_analyze(tmp_path, capsys, small, small_dir):
    f = tmp_path / "s.toml"
    f.write_text(SMALL)
    out = tmp_path / "o"
    assert main(["sweep", str(f), "--out", str(out), "--workers", "1", "--chunk-size", "10",
                 "--max-chunks", "1"]) == 0
    assert "10/24 settings done" in capsys.readouterr().out
    assert main(["sweep", str(f), "--out", str(out), "--dry-run", "--chunk-size", "10"]) == 0
    assert "14 settings in 2 chunk(s) left" in capsys.readouterr().out
    assert main(["sweep", str(f), "--out", str(out), "--workers", "1"]) == 0
    assert "24/24 settings done (14 now, 10 before; complete)" in capsys.readouterr().out
    assert_same_results(results(out), results(small_dir))

    csv = tmp_path / "best.csv"
    export = tmp_path / "top.toml"
    assert main(["analyze", str(out), "--top", "3", "--csv", str(csv), "--ci", "bootstrap",
                 "--export", str(export), "--export-runs", "5"]) == 0
    text = capsys.readouterr().out
    df = load_results(out)[1]
    best = df.sort_values("engagement_mean", ascending=False).iloc[0]
    assert f"{best['engagement_mean']:.4f} ± " in text and "95% CI (bootstrap)" in text
    assert (out / "performance.png").stat().st_size > 1000
    import pandas as pd

    table = pd.read_csv(csv)
    assert list(table["setting"]) == list(df.sort_values("engagement_mean",
                                                         ascending=False)["setting"][:3])
    assert (table["ci_low"] <= table["engagement_mean"]).all()
    assert (table["ci_high"] >= table["engagement_mean"]).all()

    # the exported re-evaluation sweep holds exactly those settings
    top = load_spec(export)
    assert top.runs == 5 and top.seed == 12 and top.n_settings == 3
    assert top.params["gain"] == 80.0 and top.task.steps == 60
    assert top.agent_options() == spec_of(SMALL).agent_options()
    plan = Plan(top)
    np.testing.assert_array_equal(plan.values(0, 3),
                                  table[["gamma", "alpha_a", "tau1", "mu"]].to_numpy())
    assert main(["sweep", str(export), "--out", str(tmp_path / "top"), "--workers", "1"]) == 0
    capsys.readouterr()

    # two-parameter heat map, and a t interval table
    assert main(["analyze", str(out), "--x", "tau1", "--y", "mu",
                 "--plot", str(tmp_path / "h.png")]) == 0
    assert (tmp_path / "h.png").stat().st_size > 1000
    assert main(["analyze", str(out), "--x", "beta"]) == 2
    assert "'beta' is not a swept parameter" in capsys.readouterr().err


def test_stored_comparison_line_on_the_tcds_task(tmp_path, capsys):
    f = tmp_path / "one.toml"
    f.write_text('[sweep]\nmodel = "meta"\nbase = "tcds-best"\nruns = 4\n'
                 "[list]\nmu = [0.05]\n")
    out = tmp_path / "o"
    assert main(["sweep", str(f), "--out", str(out), "--workers", "1"]) == 0
    assert main(["analyze", str(out)]) == 0
    text = capsys.readouterr().out
    assert "bestModels100.csv, model meta: 8.4008 ± 0.7559 (100 runs)" in text
    assert "Welch 95% CI" in text


def test_in_process_executor_restores_numba_threads(small):
    import numba

    spec, _ = small
    before = numba.get_num_threads()
    units = [Plan(spec).unit(0, 2)]
    list(InProcessExecutor().run(units))
    assert numba.get_num_threads() == before


def test_store_lists_chunks(small_dir):
    found = SweepStore(small_dir).chunks()
    assert [(c.start, c.stop) for c in found] == [(0, 5), (5, 10), (10, 15), (15, 20), (20, 24)]
