"""Faults and user mistakes outside the sweep runner: each answered by one line and exit 2
(or the signal's status), never a traceback, never lost or half-written output.

The fault tests do the real thing: they send signals to a real process, mount a real
read-only file system (where the machine allows it), write real files with a real umask.
"""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from _cli import cli, one_line_error
from _fs import Tmpfs, fill
from conftest import load_log
from engagerl.errors import UsageError
from engagerl.io import (
    DirLock,
    atomic_open,
    check_output_dir,
    check_output_file,
    read_text,
    stale_temp_files,
    temp_name,
)

DATA = Path(__file__).parent / "data" / "tcds2018"
LOG41 = str(DATA / "experiment41.csv")
SHORT = ("--task", "blocks=1,block_length=100")


def engagerl_proc(*argv: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "engagerl.cli", *argv],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


# -- 1. an output that is an input, and output locations checked before work --------------

def test_replay_refuses_to_overwrite_its_log(capsys, tmp_path):
    log = tmp_path / "my.csv"
    log.write_bytes(Path(LOG41).read_bytes())
    before = log.read_bytes()
    code, _, err = cli(capsys, "replay", "--model", "meta", "--log", str(log), "--out",
                       str(log))
    one_line_error(code, err, "is the input file")
    assert log.read_bytes() == before
    # The same file by another name (a symlink, a relative path) is the same input.
    link = tmp_path / "link.csv"
    link.symlink_to(log)
    code, _, err = cli(capsys, "replay", "--model", "meta", "--log", str(log), "--out",
                       str(link))
    one_line_error(code, err, "is the input file")
    assert log.read_bytes() == before


@pytest.mark.parametrize("case", ["dir", "missing-parent", "parent-is-file"])
def test_run_out_location_checked_before_work(capsys, tmp_path, case):
    target = {"dir": tmp_path, "missing-parent": tmp_path / "no" / "runs.csv",
              "parent-is-file": tmp_path / "f.txt" / "runs.csv"}[case]
    (tmp_path / "f.txt").write_text("x")
    t0 = time.perf_counter()
    # 10^6 runs would take minutes: refused in well under that, before any work.
    code, _, err = cli(capsys, "run", "--model", "meta", "--runs", "1000000", "--out",
                       str(target), "--no-progress")
    assert time.perf_counter() - t0 < 30
    one_line_error(code, err, "--out")


def test_reproduce_out_that_is_a_file(capsys, tmp_path):
    f = tmp_path / "existing.csv"
    f.write_text("keep me")
    code, _, err = cli(capsys, "reproduce", "--quick", "--out", str(f), "--no-progress")
    one_line_error(code, err, "is an existing file")
    assert f.read_text() == "keep me"


def test_check_output_helpers(tmp_path):
    f = tmp_path / "a.csv"
    f.write_text("x")
    with pytest.raises(UsageError, match="is a directory"):
        check_output_file(tmp_path)
    with pytest.raises(UsageError, match="is the input file"):
        check_output_file(f, inputs=[f])
    with pytest.raises(UsageError, match="does not exist"):
        check_output_file(tmp_path / "x" / "y.csv")
    assert check_output_file(tmp_path / "x" / "y.csv", create_parents=True)
    with pytest.raises(UsageError, match="existing file"):
        check_output_dir(f)
    with pytest.raises(UsageError, match="is a file, not a directory"):
        check_output_dir(f / "sub")
    assert check_output_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # checking creates nothing


# -- a read-only and a full file system, for real -------------------------------------------

@pytest.fixture
def readonly_dir(tmp_path):
    with Tmpfs(tmp_path / "ro", "1m", "ro") as d:
        yield d


@pytest.fixture
def full_dir(tmp_path):
    with Tmpfs(tmp_path / "full", "64k") as d:
        fill(d)
        yield d


def test_readonly_out_is_one_line_before_work(capsys, readonly_dir, tmp_path):
    for argv in (("run", "--model", "meta", "--runs", "3", *SHORT, "--out",
                  str(readonly_dir / "runs.csv")),
                 ("replay", "--model", "meta", "--log", LOG41, "--out",
                  str(readonly_dir / "trace.csv")),
                 ("reproduce", "--quick", "--no-progress", "--out", str(readonly_dir / "rep"))):
        code, _, err = cli(capsys, *argv)
        one_line_error(code, err, "read-only")


def test_full_disk_is_one_line_and_leaves_no_partial_file(capsys, full_dir):
    # The directory is writable (the probe's empty file fits), but the trace does not.
    code, _, err = cli(capsys, "replay", "--model", "meta", "--log", LOG41, "--out",
                       str(full_dir / "trace.csv"))
    one_line_error(code, err, "disk is full")
    assert sorted(p.name for p in full_dir.iterdir()) == ["filler"]


# -- 5/6. signals: Ctrl-C and SIGTERM stop `run` within about a second ----------------------

@pytest.mark.parametrize("sig,status,word", [(signal.SIGINT, 130, "interrupted"),
                                             (signal.SIGTERM, 143, "terminated")])
def test_run_stops_promptly_on_signal(tmp_path, sig, status, word):
    out = tmp_path / "runs.csv"
    # 400 000 runs x 5000 steps: minutes of work, sliced so that a signal is seen at once.
    p = engagerl_proc("run", "--model", "meta", "--runs", "400000", "--out", str(out),
                      "--no-progress")
    time.sleep(4.0)  # past start-up and the kernel's load (or compilation) into the batch
    assert p.poll() is None, p.communicate()
    t0 = time.perf_counter()
    p.send_signal(sig)
    _, err = p.communicate(timeout=30)
    waited = time.perf_counter() - t0
    assert p.returncode == status, err
    assert err.strip().splitlines() == [f"engagerl run: {word}"]
    assert waited < 5.0, f"took {waited:.1f} s to stop"
    assert not out.exists() and list(tmp_path.iterdir()) == []


# -- 8. sizes by arithmetic, before memory is taken -----------------------------------------

@pytest.mark.parametrize("argv,fragment", [
    (("--runs", "1000000000"), "of memory, more than the limit"),
    (("--task", "block_length=1000000000"), "of memory, more than the limit"),
    (("--task", "blocks=1000000000"), "of memory, more than the limit"),
    (("--task", "grid_step=1e-12"), "of memory, more than the limit"),
])
def test_huge_requests_refused_at_once(capsys, argv, fragment):
    t0 = time.perf_counter()
    code, _, err = cli(capsys, "run", "--model", "meta", "--no-progress", *argv)
    assert time.perf_counter() - t0 < 5
    one_line_error(code, err, fragment)


def test_memory_limit_is_configurable(capsys, monkeypatch):
    monkeypatch.setenv("ENGAGERL_MAX_MEMORY", "1M")
    code, _, err = cli(capsys, "run", "--model", "meta", "--runs", "20000", *SHORT,
                       "--no-progress")
    one_line_error(code, err, "limit of 1 MiB", "ENGAGERL_MAX_MEMORY")
    monkeypatch.setenv("ENGAGERL_MAX_MEMORY", "lots")
    code, _, err = cli(capsys, "run", "--model", "meta", "--runs", "2", *SHORT)
    one_line_error(code, err, "is not a size")


# -- 9. inputs a user can get wrong --------------------------------------------------------

def test_binary_log_directory_log_and_bom(capsys, tmp_path):
    binary = tmp_path / "x.csv"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00")
    code, _, err = cli(capsys, "replay", "--model", "meta", "--log", str(binary), "--out",
                       str(tmp_path / "t.csv"))
    one_line_error(code, err, "binary")
    code, _, err = cli(capsys, "replay", "--model", "meta", "--log", str(tmp_path), "--out",
                       str(tmp_path / "t.csv"))
    one_line_error(code, err, "is a directory")
    # A log saved by a spreadsheet program, with a UTF-8 byte-order mark, is read.
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + Path(LOG41).read_bytes())
    code, out, err = cli(capsys, "replay", "--model", "meta", "--log", str(bom), "--out",
                         str(tmp_path / "t.csv"))
    assert code == 0, err
    assert "replayed 5000 steps" in out
    with pytest.raises(UsageError, match="not UTF-8"):
        (tmp_path / "latin.csv").write_bytes(b"prev_action\n\xe9\n")
        read_text(tmp_path / "latin.csv")


def test_bench_sizes_malformed(capsys):
    code, _, err = cli(capsys, "bench", "--sizes", "abc")
    one_line_error(code, err, "--sizes", "whole numbers")
    code, _, err = cli(capsys, "bench", "--sizes", "0")
    one_line_error(code, err, "--sizes")


def test_broken_pipe_is_quiet():
    # `engagerl run ... | head -c 0`: the reader has gone before the output is written.
    r = subprocess.run(f"{sys.executable} -m engagerl.cli run --model meta --runs 2 "
                       "--task blocks=1,block_length=50 --no-progress | head -c 0",
                       shell=True, capture_output=True, text=True, timeout=120)
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr, r.stderr


# -- 10. values outside their meaning ------------------------------------------------------

@pytest.mark.parametrize("params,fragment", [
    ("gamma=2", "gamma=2 is outside its valid range [0, 1]"),
    ("alpha_q=5", "alpha_q=5 is outside its valid range [0, 1]"),
    ("tau1=0", "tau1=0 is outside its valid range (0, inf)"),
    ("mu=-1", "mu=-1 is outside"),
    ("gamma=0.9,gamma=0.5", "given twice"),
    ("gamma=nan", "must be finite"),
])
def test_parameter_values_checked(capsys, params, fragment):
    code, _, err = cli(capsys, "run", "--model", "meta", "--params", params, "--runs", "2",
                       *SHORT)
    one_line_error(code, err, fragment)


def test_beta_negative_and_unused_parameter(capsys):
    code, _, err = cli(capsys, "run", "--model", "fixed", "--params", "beta=-1", *SHORT)
    one_line_error(code, err, "beta=-1 is outside")
    code, _, err = cli(capsys, "run", "--model", "fixed", "--params", "tau1=3", *SHORT)
    one_line_error(code, err, "model fixed does not use parameter 'tau1'")


@pytest.mark.parametrize("seed", ["-1", str(2**64), str(2**70)])
def test_seed_range(capsys, seed):
    code, _, err = cli(capsys, "run", "--model", "meta", "--runs", "2", "--seed", seed, *SHORT)
    one_line_error(code, err, "[0, 2^64 - 1]")


def test_same_checks_in_python_api():
    from engagerl.agent import OnlineAgent
    from engagerl.engine import simulate

    with pytest.raises(UsageError, match="gamma=2"):
        simulate("meta", {"gamma": 2.0}, runs=2)
    with pytest.raises(UsageError, match="gamma=2"):
        simulate("meta", {"gamma": np.array([0.5, 2.0])}, runs=2)
    with pytest.raises(UsageError, match="unknown parameter"):
        simulate("meta", {"gama": 0.5}, runs=2)
    with pytest.raises(UsageError, match=r"2\^64"):
        simulate("meta", runs=2, seed=2**70)
    with pytest.raises(UsageError, match=r"2\^64"):
        simulate("meta", runs=2, seed=-3)
    with pytest.raises(UsageError, match="alpha_q=5"):
        OnlineAgent("meta", {"alpha_q": 5})
    with pytest.raises(UsageError, match="does not use"):
        OnlineAgent("fixed", {"tau1": 3})
    with pytest.raises(UsageError, match=r"2\^64"):
        OnlineAgent("meta", seed=2**64)
    # The bounds themselves are valid.
    simulate("meta", {"gamma": 1.0, "alpha_q": 0.0}, runs=1,
             task=__import__("engagerl.task", fromlist=["TaskConfig"]).TaskConfig(
                 blocks=1, block_length=10))


# -- 11. the estimator needs no SciPy --------------------------------------------------------

def test_estimator_without_scipy():
    code = ("import sys; sys.modules['scipy'] = None\n"
            "from engagerl.headpose.estimator import EngagementEstimator\n"
            "est = EngagementEstimator()\n"
            "e = est.update([1.0, -2.0, 0.5, 3.0, -1.0], 0.0)\n"
            "lo, hi = est.spread_interval(4.0, 5)\n"
            "assert 0 <= lo < hi, (lo, hi)\n"
            "print(e)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr


def test_chi2_quantiles_match_scipy():
    stats = pytest.importorskip("scipy.stats")
    from engagerl.headpose.estimator import chi2_cdf, chi2_ppf

    for dof in (1, 2, 3, 4, 5, 9, 10, 29, 30, 99, 100, 400):
        for q in (1e-3, 0.025, 0.5, 0.975, 0.999):
            assert chi2_ppf(q, dof) == pytest.approx(stats.chi2.ppf(q, dof), rel=1e-10)
        for x in (0.1, 1.0, float(dof), 3.0 * dof):
            assert chi2_cdf(x, dof) == pytest.approx(stats.chi2.cdf(x, dof), abs=1e-13)
    # Hand-worked: P(chi2_2 <= x) = 1 - exp(-x/2); the median of chi2_2 is 2 ln 2.
    assert chi2_cdf(2.0, 2) == pytest.approx(1 - np.exp(-1.0), abs=1e-15)
    assert chi2_ppf(0.5, 2) == pytest.approx(2 * np.log(2), rel=1e-11)


# -- 12. files get the umask's mode -----------------------------------------------------------

@pytest.mark.parametrize("mask,mode", [(0o022, 0o644), (0o027, 0o640), (0o002, 0o664)])
def test_output_mode_follows_umask(tmp_path, mask, mode):
    out = tmp_path / "runs.csv"
    r = subprocess.run([sys.executable, "-m", "engagerl.cli", "run", "--model", "meta",
                        "--runs", "2", "--task", "blocks=1,block_length=20", "--out", str(out),
                        "--no-progress"], capture_output=True, text=True, timeout=300,
                       preexec_fn=lambda: os.umask(mask))
    assert r.returncode == 0, r.stderr
    assert out.stat().st_mode & 0o777 == mode


def test_atomic_open_mode_and_cleanup(tmp_path):
    old = os.umask(0o022)
    try:
        with atomic_open(tmp_path / "a.txt") as fh:
            fh.write("x")
        assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o644
        with pytest.raises(RuntimeError), atomic_open(tmp_path / "b.txt") as fh:
            fh.write("half")
            raise RuntimeError
        assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
    finally:
        os.umask(old)


# -- the lock and the temporary files of dead writers ---------------------------------------

def test_dirlock_names_holder_and_dies_with_it(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time; from engagerl.io import DirLock\n"
         f"l = DirLock({str(tmp_path)!r}).acquire(); print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with pytest.raises(UsageError, match=f"in use by pid {holder.pid}"):
            DirLock(tmp_path).acquire()
    finally:
        holder.kill()
        holder.wait()
    with DirLock(tmp_path):  # the kernel released a killed holder's lock
        pass


def test_stale_temp_files_lists_only_dead_writers_own_files(tmp_path):
    live = temp_name(tmp_path / "x.parquet")
    live.write_text("mine, alive")
    dead = tmp_path / ".y.parquet.999999999-0123abcd.tmp"
    dead.write_text("dead writer")
    foreign = tmp_path / ".notes.tmp"
    foreign.write_text("a user's file")
    assert stale_temp_files(tmp_path) == [dead]


# -- 13. bench: a short default, rows as they come -------------------------------------------

def test_bench_prints_rows_as_they_come():
    p = engagerl_proc("bench", "--models", "meta,fixed", "--sizes", "1", "--steps", "200",
                      "--no-progress")
    assert p.stdout is not None
    lines = []
    first_row_at = None
    t0 = time.perf_counter()
    for line in p.stdout:
        lines.append(line)
        if line.startswith("meta") and first_row_at is None:
            first_row_at = time.perf_counter() - t0
    p.wait(timeout=300)
    assert p.returncode == 0
    rows = [ln for ln in lines if ln.split() and ln.split()[0] in ("meta", "fixed")]
    assert len(rows) == 4  # (R = 1, online) per model
    assert first_row_at is not None


def test_bench_default_sizes_are_short():
    from engagerl.bench import FULL_SIZES, QUICK_SIZES

    assert max(QUICK_SIZES) <= 1000 < max(FULL_SIZES)


def test_compile_notice_names_the_kernel_and_its_time():
    import io

    import numba
    import numba.core.event as ev

    from engagerl.progress import COMPILE_SECONDS, compile_listener

    def probe(x):
        return x + 1

    probe.__module__ = "engagerl.kernels.scalar"  # a project kernel, for the listener
    probe.__qualname__ = "run_agent"
    out = io.StringIO()
    listener = compile_listener(out)
    ev.register("numba:compile", listener)
    try:
        numba.njit(probe)(1)
        numba.njit(lambda x: x)(1)  # not the project's: no notice
    finally:
        ev.unregister("numba:compile", listener)
    lines = out.getvalue().splitlines()
    assert len(lines) == 2, lines
    assert lines[0].startswith("engagerl: compiling kernels.scalar.run_agent (about "
                               f"{COMPILE_SECONDS['engagerl.kernels.scalar.run_agent']} s")
    assert lines[1].startswith("engagerl: compiled kernels.scalar.run_agent in ")


# -- 14. Gymnasium ------------------------------------------------------------------------------

def test_gym_time_limit_follows_task_and_nan_refused():
    gym = pytest.importorskip("gymnasium")
    import engagerl.envs  # noqa: F401

    env = gym.make("engagerl/TCDS-v0", blocks=2, block_length=700)
    env.reset(seed=0)
    n = 0
    while True:
        *_, term, trunc, _ = env.step((5, np.array([-50.0], dtype=np.float32)))
        n += 1
        if term or trunc:
            break
    assert n == 1400
    with pytest.raises(ValueError, match="finite"):
        env.step((5, np.array([np.nan], dtype=np.float32)))
    with pytest.raises(ValueError, match="finite"):
        env.step((5, np.array([np.inf], dtype=np.float32)))


def test_gym_render_modes():
    gym = pytest.importorskip("gymnasium")
    pytest.importorskip("matplotlib")
    from gymnasium.utils.env_checker import check_env

    import engagerl.envs  # noqa: F401

    env = gym.make("engagerl/TCDS-v0", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(30):
        env.step((5, np.array([-50.0], dtype=np.float32)))
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 0  # something is drawn
    plain = gym.make("engagerl/TCDS-v0")
    plain.reset(seed=0)
    assert plain.render() is None
    check_env(gym.make("engagerl/TCDS-v0", render_mode="rgb_array").unwrapped,
              skip_render_check=False)
    from engagerl.envs.tcds import TCDSEnv

    with pytest.raises(UsageError, match="render_mode"):
        TCDSEnv(render_mode="ansi")


# -- 15. the replay trace's last sigma ---------------------------------------------------------

def test_replay_last_row_has_the_final_sigma(tmp_path, capsys):
    code, _, err = cli(capsys, "replay", "--model", "meta", "--params",
                       "gamma=0.95,tau1=10,tau2=10,mu=0.4,gain=20", "--log", LOG41,
                       "--out", str(tmp_path / "t.csv"))
    assert code == 0, err
    rows = list(csv.DictReader((tmp_path / "t.csv").open()))
    log = load_log("experiment41")
    last = float(rows[-1]["sigma"])
    assert np.isfinite(last)
    assert abs(last - log["sigma"][-1]) < 1e-12


def test_registered_environments_pass_the_checker():
    gym = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    from engagerl.envs import ENV_IDS

    for env_id in ENV_IDS:
        env = gym.make(env_id, blocks=1, block_length=50)
        check_env(env.unwrapped)
        env.reset(seed=0)
        n = 0
        while True:
            *_, term, trunc, _ = env.step(env.action_space.sample())
            n += 1
            if term or trunc:
                break
        assert n == 50, env_id
