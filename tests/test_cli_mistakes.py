"""Mistakes a user makes on the command line and in the files given to it (issue 26): each is
answered by one line and exit status 2, before work, in bounded memory, never a traceback or
argparse's whole usage text."""

from __future__ import annotations

import csv
import importlib.util
import socket
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import pytest

from _cli import cli, one_line_error
from engagerl.cli import main

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "docs" / "examples"
YAW_CSV = EXAMPLES / "yaw.csv"
LOG31 = REPO / "tests" / "data" / "tcds2018" / "experiment31.csv"
HAS_MUJOCO = importlib.util.find_spec("mujoco") is not None




# -- argparse's mistakes: one line naming --help, not the whole usage --------------------------

@pytest.mark.parametrize("argv,fragments", [
    (["run", "--model", "meta", "--runs", "abc"],
     ["engagerl run: error: argument --runs: invalid int value: 'abc'", "engagerl run --help"]),
    (["nope"], ["engagerl: error:", "invalid choice: 'nope'", "engagerl --help"]),
    (["run"], ["--model", "required"]),
    (["estimate", "x.csv", "--out", "e.csv", "--format", "xml"], ["invalid choice: 'xml'"]),
    (["sweep", "smoke", "--workers", "two"], ["--workers", "invalid int value"]),
    (["run", "--model", "meta", "--frobnicate"], ["unrecognized arguments: --frobnicate"]),
])
def test_argparse_mistakes_are_one_line(capsys, argv, fragments):
    code, _, err = cli(capsys, *argv)
    one_line_error(code, err, *fragments)


def test_help_and_version_still_exit_zero(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert "engagerl" in capsys.readouterr().out


# -- the Dask scheduler: its address checked, an unreachable one reported at once ---------------

@pytest.mark.parametrize("address", ["garbage", "tcp://host", "tcp://127.0.0.1:99999",
                                     "inproc://x", "tcp://127.0.0.1:80/x"])
def test_sweep_scheduler_malformed(capsys, tmp_path, address):
    for extra in ([], ["--dry-run"]):
        code, _, err = cli(capsys, "sweep", "smoke", "--scheduler", address, "--out",
                           tmp_path / "sw", *extra)
        one_line_error(code, err, "--scheduler", "tcp://HOST:PORT" if "://" not in address
                       or address.startswith("tcp") else "scheme")
    assert not (tmp_path / "sw").exists()


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # closed when the socket is: nothing listens there


def test_unreachable_scheduler_reported_in_seconds(capsys, tmp_path):
    pytest.importorskip("distributed")
    t0 = time.perf_counter()
    code, _, err = cli(capsys, "sweep", "smoke", "--scheduler",
                       f"tcp://127.0.0.1:{_closed_port()}", "--out", tmp_path / "sw",
                       "--no-progress")
    assert time.perf_counter() - t0 < 5
    one_line_error(code, err, "cannot reach the Dask scheduler", "refused")


# -- sizes by arithmetic before memory is taken: estimate and scene -----------------------------

@pytest.mark.parametrize("seconds", ["1e-9", "1e-6", "5e-324"])
def test_estimate_tiny_windows_refused_by_arithmetic(capsys, tmp_path, monkeypatch, seconds):
    monkeypatch.setenv("ENGAGERL_MAX_MEMORY", "1G")
    t0 = time.perf_counter()
    code, _, err = cli(capsys, "estimate", YAW_CSV, "--trial-seconds", seconds,
                       "--target-yaw", "0", "--out", tmp_path / "e.csv")
    assert time.perf_counter() - t0 < 5
    one_line_error(code, err, "--trial-seconds", "windows", "longer windows")
    assert not (tmp_path / "e.csv").exists()


def test_scene_huge_trials_refused_before_mujoco(tmp_path):
    # MuJoCo blocked: the refusal comes from arithmetic on the arguments, before the scene's
    # packages are even looked for (let alone a renderer started).
    code = ("import sys; sys.modules['mujoco'] = None\n"
            "from engagerl.cli import main\n"
            f"sys.exit(main(['scene', '--trials', '1000000000000', '--out', "
            f"{str(tmp_path / 'o')!r}]))")
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                       timeout=120)
    assert time.perf_counter() - t0 < 60
    one_line_error(r.returncode, r.stderr, "--trials 1000000000000 needs", "TiB of memory")
    assert not (tmp_path / "o").exists()


# -- inputs that are not what they claim: bounded memory, one line -------------------------------

def _bad_inputs(d: Path) -> dict[str, tuple[Path, str]]:
    sparse = d / "sparse.csv"
    with sparse.open("wb") as fh:  # truncate -s 1G: a gigabyte of NULs that takes no disk
        fh.truncate(2**30)
    header = "timestamp,yaw_deg,step,prev_action,prev_param,reward\n"  # valid for each role
    one_line = d / "oneline.csv"
    with one_line.open("w") as fh:  # 50 MB on one line under a valid header
        fh.write(header)
        fh.write("1.0," * (50 * 2**20 // 4) + "\n")
    long_line = d / "long.csv"
    long_line.write_text(header + "1.0," + "2" * (128 * 1024 + 10) + "\n")
    deep = d / "deep.jsonl"  # nested 100 000 deep (200 KB: over the line limit)
    deep.write_text('{"timestamp": ' + "[" * 100_000 + "]" * 100_000 + "}\n")
    deep_short = d / "deep-short.jsonl"  # 40 000 deep within the line limit: the parser's
    deep_short.write_text('{"timestamp": ' + "[" * 40_000 + "]" * 40_000 + "}\n")
    return {"sparse": (sparse, "binary file"), "one-line": (one_line, "line 2 is longer"),
            "long-line": (long_line, "line 2 is longer than 128 KiB"),
            "deep": (deep, "line 1 is longer"), "deep-short": (deep_short, "nested too deeply")}


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory):
    return _bad_inputs(tmp_path_factory.mktemp("bad"))


@pytest.mark.parametrize("case", ["sparse", "one-line", "long-line", "deep", "deep-short"])
@pytest.mark.parametrize("role", ["tracker", "session-log", "replay-log"])
def test_damaged_inputs_one_line_bounded_memory(capsys, tmp_path, bad_inputs, case, role):
    path, fragment = bad_inputs[case]
    if role != "tracker" and case == "deep-short":
        pytest.skip("JSON lines are tracker files only")
    if role != "tracker" and case == "deep":
        fragment = "line 1 is longer"
    argv = {"tracker": ["estimate", path, "--trial-seconds", "1", "--target-yaw", "0"],
            "session-log": ["estimate", YAW_CSV, "--log", path],
            "replay-log": ["replay", "--model", "meta", "--log", path]}[role]
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        code, _, err = cli(capsys, *argv, "--out", tmp_path / "out.csv")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - t0 < 10
    one_line_error(code, err, fragment)
    assert peak < 16 * 2**20, f"{peak / 2**20:.0f} MiB"
    assert not (tmp_path / "out.csv").exists()


def test_bom_tracker_csv_is_read(capsys, tmp_path):
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + YAW_CSV.read_bytes())
    args = ("--trial-seconds", "2", "--target-yaw", "10")
    code, _, err = cli(capsys, "estimate", bom, *args, "--out", tmp_path / "a.csv")
    assert code == 0, err
    code, _, err = cli(capsys, "estimate", YAW_CSV, *args, "--out", tmp_path / "b.csv")
    assert code == 0, err
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()


def test_bom_openface_and_jsonl_are_read(tmp_path):
    from engagerl.headpose.trackers import read_tracker

    for name in ("openface.csv", "yaw.jsonl"):
        p = tmp_path / name
        p.write_bytes(b"\xef\xbb\xbf" + (EXAMPLES / name).read_bytes())
        a, b = read_tracker(p), read_tracker(EXAMPLES / name)
        assert (a.time == b.time).all() and (a.yaw == b.yaw).all()


# -- values outside their meaning --------------------------------------------------------------

@pytest.mark.parametrize("argv,fragment", [
    (["--trial-seconds", "2", "--target-yaw", "1e308"], "--target-yaw 1e+308 is not a yaw"),
    (["--trial-seconds", "2", "--target-yaw", "-181"], "--target-yaw -181 is not a yaw"),
    (["--trial-seconds", "2", "--target-yaw", "0", "--min-confidence", "2"],
     "--min-confidence 2 is outside [0, 1]"),
    (["--trial-seconds", "2", "--target-yaw", "0", "--min-confidence", "-0.5"],
     "--min-confidence -0.5 is outside [0, 1]"),
])
def test_estimate_values_checked(capsys, tmp_path, argv, fragment):
    code, _, err = cli(capsys, "estimate", YAW_CSV, *argv, "--out", tmp_path / "e.csv")
    one_line_error(code, err, fragment)


def test_tracker_yaw_outside_degrees(capsys, tmp_path):
    bad = tmp_path / "y.csv"
    bad.write_text("timestamp,yaw_deg\n0,10\n0.1,1e308\n")
    code, _, err = cli(capsys, "estimate", bad, "--trial-seconds", "1", "--target-yaw", "0",
                       "--out", tmp_path / "e.csv")
    one_line_error(code, err, "line 3", "yaw_deg=1e+308 is not a yaw")


@pytest.mark.parametrize("argv,fragment", [
    (["calibrate", "--samples", "0"], "argument --samples: 0 must be >= 1"),
    (["readings", "--samples", "0"], "argument --samples: 0 must be >= 1"),
    (["calibrate", "--seed", "-1"], "--seed=-1 is outside"),
    (["readings", "--seed", "-1"], "--seed=-1 is outside"),
    (["reproduce", "--quick", "--seed", "-1"], "--seed=-1 is outside"),
    (["compare", "--quick", "--seed", "-1"], "--seed=-1 is outside"),
    (["tune", "--seed", "-1"], "--seed=-1 is outside"),
])
def test_counts_and_seeds_checked_before_work(capsys, tmp_path, argv, fragment):
    t0 = time.perf_counter()
    code, _, err = cli(capsys, *argv, "--out", tmp_path / "o")
    assert time.perf_counter() - t0 < 5
    one_line_error(code, err, fragment)


def test_tune_preset_file_named_in_its_messages(capsys, tmp_path):
    code, _, err = cli(capsys, "tune", "--models", "meta", "--out", tmp_path / "t",
                       "--preset-file", tmp_path)
    line = one_line_error(code, err, "--preset-file", "is a directory")
    assert "--out" not in line
    for text in ("[1, 2]", '"x"', "[" * 100_000):
        bad = tmp_path / "bad.json"
        bad.write_text(text)
        code, _, err = cli(capsys, "tune", "--models", "meta", "--out", tmp_path / "t",
                           "--preset-file", bad)
        one_line_error(code, err, "not a tuned-preset file", "--preset-file")


def test_analyze_plot_must_be_a_png_name(capsys, tmp_path):
    for name in ("x.txt", "plot", "x.png.bak"):
        code, _, err = cli(capsys, "analyze", tmp_path, "--plot", tmp_path / name)
        one_line_error(code, err, "--plot", "ending in .png")
        assert not (tmp_path / name).exists()


def test_scene_snapshot_must_be_a_png_name(capsys, tmp_path):
    code, _, err = cli(capsys, "scene", "--out", tmp_path / "o", "--snapshot",
                       tmp_path / "s.jpg")
    one_line_error(code, err, "--snapshot", "ending in .png")


# -- replay: a log whose numbers the rules cannot follow --------------------------------------

def _log_with_rewards(path: Path, value: str, every: int = 1) -> Path:
    rows = list(csv.reader(LOG31.open()))
    col = rows[0].index("reward")
    for k in range(2, len(rows), every):
        rows[k][col] = value if k % 2 else f"-{value}"
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    return path


def test_replay_reward_beyond_limit_refused(capsys, tmp_path):
    log = _log_with_rewards(tmp_path / "big.csv", "1e308", every=10**6)  # one reward: row 2
    code, _, err = cli(capsys, "replay", "--model", "meta", "--log", log, "--out",
                       tmp_path / "t.csv")
    one_line_error(code, err, "line 3: reward=-1e308 is outside [-1,000,000, 1,000,000]")
    assert not (tmp_path / "t.csv").exists()


def test_replay_trace_that_overflows_refused(capsys, tmp_path):
    # Within the limit but far outside the task's scale: the actor's preferences overflow.
    log = _log_with_rewards(tmp_path / "e5.csv", "1e5", every=3)
    code, _, err = cli(capsys, "replay", "--model", "meta", "--log", log, "--out",
                       tmp_path / "t.csv")
    one_line_error(code, err, "overflows at step", "rescale the rewards")
    assert not (tmp_path / "t.csv").exists()


def test_replay_param_outside_task_range(capsys, tmp_path):
    log = tmp_path / "p.csv"
    log.write_text("prev_action,prev_param,reward\n6,0,0\n6,1e308,0\n")
    code, _, err = cli(capsys, "replay", "--model", "meta", "--log", log, "--out",
                       tmp_path / "t.csv")
    one_line_error(code, err, "line 3: prev_param=1e+308 is outside the task's parameter range")


def test_reward_limit_is_the_servers():
    pytest.importorskip("starlette")
    from engagerl.limits import REWARD_LIMIT, YAW_LIMIT
    from engagerl.serve import app

    assert app.REWARD_LIMIT == REWARD_LIMIT and app.YAW_LIMIT == YAW_LIMIT


def test_read_text_refuses_a_huge_file(capsys, tmp_path):
    big = tmp_path / "big.toml"
    with big.open("wb") as fh:
        fh.truncate(2**30)
    code, _, err = cli(capsys, "sweep", big, "--dry-run")
    one_line_error(code, err, "1 GiB, more than the 16 MiB")



# -- found by trying wrong invocations across the subcommands -----------------------------------

@pytest.mark.parametrize("argv,fragment", [
    (["reproduce", "--seeds", "0-100000000000"], "at most 1000 seeds"),  # a MemoryError
    (["readings", "--seeds", "0-100000000000"], "at most 1000 seeds"),
    (["reproduce", "--seeds", "5-1"], "range 5-1 runs backwards"),  # was a generic message
    (["tune", "--models", "meta", "--top", "1000000000000"],
     "--top 1000000000000 is more than the 10000 settings of stage 1"),  # ran on
])
def test_sizes_found_by_the_hunt(capsys, tmp_path, argv, fragment):
    t0 = time.perf_counter()
    code, _, err = cli(capsys, *argv, "--out", tmp_path / "o")
    assert time.perf_counter() - t0 < 5
    one_line_error(code, err, fragment)


@pytest.mark.skipif(not HAS_MUJOCO, reason="needs the scene extra")
def test_scene_tables_huge_runs_refused(capsys, tmp_path):
    t0 = time.perf_counter()
    code, _, err = cli(capsys, "scene", "--tables", "--runs", "1000000000000", "--out",
                       tmp_path / "o", "--no-progress")
    assert time.perf_counter() - t0 < 10
    one_line_error(code, err, "--tables with --runs 1000000000000 needs")


def test_memory_error_is_one_line(capsys, tmp_path, monkeypatch):
    # A size no check foresaw (calibrate --runs 10^12 asked numpy for 7.28 TiB): one line.
    from engagerl.experiments import calibration

    def too_big(*args, **kwargs):
        raise MemoryError("Unable to allocate 7.28 TiB for an array with shape "
                          "(1000000000000,) and data type float64")

    monkeypatch.setattr(calibration, "calibrate", too_big)
    code, _, err = cli(capsys, "calibrate", "--no-progress", "--out", tmp_path / "c")
    one_line_error(code, err, "engagerl calibrate: error: out of memory (Unable to allocate "
                   "7.28 TiB")


def test_a_scheduler_that_starts_with_the_sweep_is_waited_for():
    # A port that starts listening 1 s after the sweep asks is reached, not refused; one
    # that never listens is refused within REFUSED_RETRY.
    import threading

    from engagerl.errors import UsageError
    from engagerl.sweep.executors import REFUSED_RETRY, reach_scheduler

    port = _closed_port()
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)

    def listen_later():
        time.sleep(1.0)
        server.bind(("127.0.0.1", port))
        server.listen()

    threading.Thread(target=listen_later, daemon=True).start()
    t0 = time.perf_counter()
    try:
        reach_scheduler(f"tcp://127.0.0.1:{port}")
    finally:
        server.close()
    assert 0.9 <= time.perf_counter() - t0 < REFUSED_RETRY
    t0 = time.perf_counter()
    with pytest.raises(UsageError, match="connection refused"):
        reach_scheduler(f"tcp://127.0.0.1:{_closed_port()}")
    assert REFUSED_RETRY - 0.2 <= time.perf_counter() - t0 < REFUSED_RETRY + 2
