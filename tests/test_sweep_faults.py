"""The sweep runner and analyze under real faults: corrupt and foreign chunk files, edited
manifests, a second sweep into a busy directory, huge plans, read-only and full disks, bad
input files. Every fault is real (bits flipped, files truncated, a tmpfs filled or remounted
read-only); tests that need root to mount skip with the reason."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from _sweep_util import (
    LONG,
    SMALL,
    Tmpfs,
    assert_same_results,
    bind_read_only,
    chunk_files,
    flip_bit,
    reference,
    results,
    spec_of,
    temp_files,
)
from engagerl.cli import main
from engagerl.errors import UsageError
from engagerl.io import DirLock
from engagerl.sweep import Plan, SweepStore, run_sweep


@pytest.fixture(scope="module")
def small_dir(tmp_path_factory):
    """SMALL, complete, in 5 chunks of 5 settings (the reference for bit-identity)."""
    out = tmp_path_factory.mktemp("faults") / "ref"
    run_sweep(spec_of(SMALL), out, chunk_size=5, progress=False)
    return out


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _one_line_error(capsys, code: int = 2) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# -- item 2: chunks are verified, not trusted by name ---------------------------------
def test_bad_chunks_refused_by_analyze_then_set_aside_and_recomputed(tmp_path, small_dir,
                                                                       capsys):
    from engagerl.sweep.store import check_chunk

    spec = spec_of(SMALL)
    out = _copy(small_dir, tmp_path / "o")
    files = chunk_files(out)
    files[0].write_bytes(files[0].read_bytes()[: files[0].stat().st_size // 2])  # truncated
    files[1].write_bytes(b"")                                                   # zero bytes
    plan = Plan(spec)
    c2 = SweepStore(out).chunks()[2]
    for byte in range(c2.path.stat().st_size // 3, c2.path.stat().st_size):  # one bit that
        flip_bit(c2.path, 8 * byte + 3)                                       # matters
        if check_chunk(plan, c2)[0] is not None:
            break
        flip_bit(c2.path, 8 * byte + 3)
    other = tmp_path / "other"  # another sweep's chunk under this sweep's name
    run_sweep(spec_of(SMALL.replace("gain = 80", "gain = 90")), other, chunk_size=5,
              progress=False)
    shutil.copyfile(chunk_files(other)[3], files[3])

    assert main(["analyze", str(out), "--no-plot"]) == 2
    line = _one_line_error(capsys)
    assert str(files[0]) in line and "cannot be read as Parquet" in line
    assert "resume the sweep" in line

    notes: list[str] = []
    report = run_sweep(spec, out, chunk_size=5, progress=False, note=notes.append)
    assert report.rejected == 4 and report.new_settings == 20 and report.complete
    reasons = " | ".join(notes)
    assert "is empty (0 bytes)" in reasons
    assert "was written by another sweep" in reasons
    assert "cannot be read as Parquet" in reasons or "does not match its content" in reasons
    assert sorted(p.name for p in (out / "rejected").iterdir()) == sorted(
        p.name for p in files[:4])  # moved aside, never deleted
    assert_same_results(results(out), results(small_dir))
    assert main(["analyze", str(out), "--no-plot"]) == 0
    assert "24/24 settings done" in capsys.readouterr().out


def test_no_single_bit_flip_changes_a_value_unnoticed(tmp_path, small_dir):
    """Flip 40 bits spread over a chunk file, one at a time: each is either refused or leaves
    every value as it was (e.g. a bit in the statistics that nothing reads)."""
    from engagerl.sweep.store import check_chunk

    plan = Plan(spec_of(SMALL))
    good = SweepStore(small_dir).chunks()[2]
    original = check_chunk(plan, good)[1]
    size = good.path.stat().st_size
    caught = 0
    for k in range(40):
        victim = tmp_path / good.path.name
        shutil.copyfile(good.path, victim)
        flip_bit(victim, (8 * size - 1) * k // 39)
        reason, table = check_chunk(plan, type(good)(good.start, good.stop, good.digest, victim))
        if reason is None:
            assert table.equals(original)
        else:
            caught += 1
    assert caught >= 10  # most bytes of the file matter (about 60 % of them)


def test_analyze_refuses_a_chunk_outside_the_sweep(tmp_path, small_dir, capsys):
    out = _copy(small_dir, tmp_path / "o")
    first = chunk_files(out)[0]
    first.rename(out / f"chunk-000000030-000000035-{first.name[-24:-8]}.parquet")
    assert main(["analyze", str(out), "--no-plot"]) == 2
    assert "outside this sweep's 24 settings" in _one_line_error(capsys)


# -- item 3: the manifest is checked against its identity ------------------------------
def test_an_edited_manifest_is_refused_then_restored_on_resume(tmp_path, small_dir, capsys):
    from engagerl.sweep.spec import identity_of

    out = _copy(small_dir, tmp_path / "o")
    path = out / "manifest.json"
    m = json.loads(path.read_text())
    m["sweep"]["model"] = "fixed"
    m["sweep"]["runs"] = 100
    path.write_text(json.dumps(m))
    assert main(["analyze", str(out), "--no-plot"]) == 2
    assert "was changed after it was written" in _one_line_error(capsys)

    # a consistent forgery (identity recomputed) disowns every chunk instead
    m["identity"] = identity_of(m["sweep"])
    path.write_text(json.dumps(m))
    assert main(["analyze", str(out), "--no-plot"]) == 2
    assert "(a file of another sweep)" in _one_line_error(capsys)

    # resuming with the sweep file rewrites the edited table from it
    m = json.loads((small_dir / "manifest.json").read_text())
    m["sweep"]["n_settings"] = 22000
    path.write_text(json.dumps(m))
    notes: list[str] = []
    report = run_sweep(spec_of(SMALL), out, chunk_size=5, progress=False, note=notes.append)
    assert report.new_chunks == 0 and "was missing or had been edited" in notes[0]
    assert main(["analyze", str(out), "--no-plot"]) == 0
    assert "24/24 settings done" in capsys.readouterr().out


def test_a_manifest_without_its_sweep_table(tmp_path, small_dir, capsys):
    out = _copy(small_dir, tmp_path / "o")
    m = json.loads((out / "manifest.json").read_text())
    del m["sweep"]
    (out / "manifest.json").write_text(json.dumps(m))
    assert main(["analyze", str(out)]) == 2
    assert "has no 'sweep' table" in _one_line_error(capsys)
    notes: list[str] = []
    run_sweep(spec_of(SMALL), out, chunk_size=5, progress=False, note=notes.append)
    assert "'sweep' table was missing" in notes[0]  # restored from the sweep file
    assert main(["analyze", str(out), "--no-plot"]) == 0
    capsys.readouterr()
    (out / "manifest.json").write_bytes(b"\x00\xff binary")
    assert main(["analyze", str(out)]) == 2
    assert "cannot read" in _one_line_error(capsys)


# -- item 4: one sweep per directory; clean-up touches only our own dead temporaries -------
def _sweep_cmd(sweep_file: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "engagerl.cli", "sweep", str(sweep_file), "--out", str(out),
            "--no-progress", *extra]


def _wait_for(cond, timeout: float = 120.0, proc=None) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the sweep ended early: {proc.stderr.read().decode()}")
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.02)


def _dead_pid() -> int:
    return int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                              capture_output=True, text=True, check=True).stdout)


def test_a_second_sweep_into_a_busy_directory_is_refused(tmp_path, capsys):
    f = tmp_path / "long.toml"
    f.write_text(LONG)
    out = tmp_path / "o"
    out.mkdir()
    notes = out / ".notes.txt.tmp"                               # not the runner's
    notes.write_text("mine")
    dead = out / f".chunk-000000000-000000004-{'0' * 16}.parquet.{_dead_pid()}-0badc0de.tmp"
    dead.write_bytes(b"x")                                       # the runner's, writer dead
    proc = subprocess.Popen(_sweep_cmd(f, out, "--workers", "1"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    _wait_for(lambda: len(chunk_files(out)) >= 2, proc=proc)
    assert main(["sweep", str(f), "--out", str(out), "--workers", "1"]) == 2
    line = _one_line_error(capsys)
    assert f"is in use by pid {proc.pid}" in line
    with pytest.raises(UsageError, match=f"in use by pid {proc.pid}"):
        DirLock(out).acquire()
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr.decode()
    assert b"160/160 settings done" in stdout       # the running sweep was not disturbed
    assert notes.read_text() == "mine" and not dead.exists()
    assert temp_files(out) == [notes]
    # a live writer's temporary file is not touched either (this process is alive)
    import os

    live = out / f".chunk-000000000-000000004-{'0' * 16}.parquet.{os.getpid()}-0badc0de.tmp"
    live.write_bytes(b"x")
    assert main(["sweep", str(f), "--out", str(out), "--workers", "1"]) == 0
    assert live.exists() and "160/160 settings done (0 now" in capsys.readouterr().out


# -- item 5: no worker outlives the sweep process --------------------------------------
@pytest.mark.parametrize(("sig", "code", "says"), [
    ("SIGTERM", 143, "terminated (SIGTERM): stopped at once"),
    pytest.param("SIGINT", 130, "interrupted (Ctrl-C): stopped at once",
                 marks=pytest.mark.slow),
])
def test_a_signal_to_the_sweep_stops_its_workers(tmp_path, sig, code, says):
    import os
    import signal

    from _sweep_util import alive, children

    f = tmp_path / "long.toml"
    f.write_text(LONG)
    out = tmp_path / "o"
    proc = subprocess.Popen(_sweep_cmd(f, out, "--workers", "2"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    _wait_for(lambda: len(chunk_files(out)) >= 2, proc=proc)
    workers = children(proc.pid)
    assert len(workers) >= 2
    os.kill(proc.pid, getattr(signal, sig))
    t0 = time.monotonic()
    _, stderr = proc.communicate(timeout=30)
    _wait_for(lambda: not alive(workers), timeout=5.0)
    assert time.monotonic() - t0 < 5.0
    assert proc.returncode == code
    lines = stderr.decode().strip().splitlines()
    assert len(lines) == 1 and says in lines[0], stderr.decode()
    assert "settings are saved" in lines[0]
    df = results(out)  # what was kept is whole
    assert len(df) == sum(c.stop - c.start for c in SweepStore(out).chunks())
    assert not temp_files(out)


def test_workers_exit_when_the_sweep_process_is_killed(tmp_path):
    import os
    import signal

    from _sweep_util import alive, children

    f = tmp_path / "long.toml"
    f.write_text(LONG)
    out = tmp_path / "o"
    proc = subprocess.Popen(_sweep_cmd(f, out, "--workers", "2"), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    _wait_for(lambda: len(chunk_files(out)) >= 2, proc=proc)
    workers = children(proc.pid)
    assert len(workers) >= 2
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    _wait_for(lambda: not alive(workers), timeout=10.0)


# -- item 7: the restart budget is per chunk, and each restart is told -----------------
def _killer(ex, stop, every: float):
    """SIGKILL each worker process of `ex` as soon as it appears, until `stop` is set."""
    import os
    import signal
    import threading

    def loop():
        while not stop.is_set():
            pool = ex._pool
            for pid in list(getattr(pool, "_processes", None) or {}):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            time.sleep(every)

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    return t


def test_a_worker_that_keeps_dying_stops_the_sweep_in_one_line(tmp_path):
    import threading

    from engagerl.sweep.executors import LocalExecutor, WorkerDeaths

    ex = LocalExecutor(1, max_restarts=2)
    notes: list[str] = []
    ex.note = notes.append
    stop = threading.Event()
    _killer(ex, stop, 0.05)
    try:
        with pytest.raises(WorkerDeaths) as err:
            run_sweep(spec_of(SMALL), tmp_path / "o", executor=ex, chunk_size=5, progress=False)
    finally:
        stop.set()
    msg = str(err.value)
    # The cause is read from the dead worker's exit status; when the broken pool has already
    # dropped that process object it reads "cause unknown" (a race seen once in five CI runs).
    causes = ("(killed by SIGKILL)", "(cause unknown)")
    assert "\n" not in msg and any(f"died {c} 3 times while settings" in msg for c in causes)
    assert len(notes) == 2 and all(any(f"a worker process died {c}" in n for c in causes)
                                   for n in notes)
    assert isinstance(err.value, UsageError)  # the command line prints it as one line


@pytest.mark.slow
def test_worker_deaths_spread_over_a_sweep_do_not_abort_it(tmp_path):
    """Four deaths, each of a different moment's chunks: more than the old whole-sweep budget
    of 3, within the per-chunk budget. A worker is killed once four chunks have finished
    since the last kill, the last death has been noticed and every chunk it sent back has
    finished (else a chunk run again by slow-starting workers can be in flight at every
    death, and the sweep rightly gives up on it)."""
    import os
    import signal

    from engagerl.sweep.executors import LocalExecutor

    spec = spec_of(LONG.replace("samples = 160", "samples = 400"))  # 100 chunks
    ex = LocalExecutor(2)
    notes: list[str] = []
    ex.note = notes.append
    done = []
    pending: set[tuple[int, int]] = set()  # chunks lost at the last death, not finished since
    state = {"kills": 0, "seen": 0, "at": 0}  # workers killed; restarts seen; done at last kill

    def kill_every_fourth(unit, res, path):
        done.append(unit)
        pending.discard((unit.start, unit.stop))
        if state["seen"] < len(notes):  # the pool restarted: the chunks it runs again are in
            state["seen"] = len(notes)  # flight now, submitted before any new one
            pending.update((u.start, u.stop) for u in ex._inflight.values())
        if (len(done) - state["at"] >= 4 and state["kills"] < 4 and len(notes) == state["kills"]
                and not pending and ex._pool is not None):
            for pid in list(ex._pool._processes):  # a live worker, if one has started
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    continue
                state["kills"] += 1
                state["at"] = len(done)
                break

    report = run_sweep(spec, tmp_path / "o", executor=ex, progress=False,
                       on_chunk=kill_every_fourth)
    assert ex.restarts == 4 and len(notes) == 4 and report.complete
    e, _ = reference(spec)
    np.testing.assert_array_equal(np.stack(results(tmp_path / "o")["engagement_runs"]), e)


# -- item 8: sizes by arithmetic, before any memory is taken ---------------------------
def _timed_main(argv):
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        code = main(argv)
    finally:
        seconds = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return code, seconds, peak


def test_dry_run_of_a_huge_plan_answers_at_once_in_flat_memory(tmp_path, capsys):
    f = tmp_path / "huge.toml"
    f.write_text('[sweep]\nmodel = "meta"\n[random]\nsamples = 100_000_000_000\nmu = [0, 1]\n')
    main(["sweep", str(f), "--dry-run", "--out", str(tmp_path / "o")])  # imports, warm-up
    capsys.readouterr()
    code, seconds, peak = _timed_main(["sweep", str(f), "--dry-run", "--out",
                                       str(tmp_path / "o"), "--workers", "2"])
    out = capsys.readouterr().out
    assert code == 0 and seconds < 1.0 and peak < 20 * 2**20, (seconds, peak)
    assert "100000000000 settings" in out and "50000000 in all" in out
    assert "memory: about" in out
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(("table", "needle"), [
    ("[grid]\nmu = {start = 0, stop = 1, num = 20_000_000}\n",
     "20000000 = 2e+07 grid points, more than the limit of 1e+07"),
    ("[grid]\nmu = {start = 0, stop = 1, num = 10_000}\n"
     "gamma = {start = 0, stop = 1, num = 10_000}\n", "= 1e+08 grid points"),
])
def test_oversized_grids_are_refused_at_once(tmp_path, capsys, table, needle):
    f = tmp_path / "big.toml"
    f.write_text('[sweep]\nmodel = "meta"\n' + table)
    code, seconds, peak = _timed_main(["sweep", str(f), "--dry-run"])
    assert code == 2 and seconds < 1.0 and peak < 20 * 2**20, (seconds, peak)
    assert needle in _one_line_error(capsys)


def test_runs_and_blocks_beyond_memory_are_refused_with_size_and_limit(tmp_path, capsys):
    f = tmp_path / "runs.toml"
    f.write_text('[sweep]\nmodel = "meta"\nruns = 1_000_000_000\n[list]\nmu = [0.1, 0.2]\n')
    assert main(["sweep", str(f), "--dry-run"]) == 0
    assert "memory: running would be refused" in capsys.readouterr().out
    code, seconds, _ = _timed_main(["sweep", str(f), "--out", str(tmp_path / "o"),
                                    "--workers", "1"])
    line = _one_line_error(capsys)
    assert code == 2 and seconds < 1.0
    assert "1000000000 run(s)" in line and "of memory, more than the limit of" in line
    assert "use fewer runs" in line and not (tmp_path / "o").exists()
    f.write_text('[sweep]\nmodel = "meta"\n[task]\nblocks = 1_000_000_000\n')
    code, seconds, _ = _timed_main(["sweep", str(f), "--dry-run"])
    assert code == 2 and seconds < 1.0
    assert "of memory, more than the limit" in _one_line_error(capsys)
    f.write_text('[sweep]\nmodel = "meta"\nruns = 1_000_000_000\n'
                 "[random]\nsamples = 100_000_000_000\nmu = [0, 1]\n")
    assert main(["sweep", str(f), "--dry-run"]) == 2
    assert "more than the 2^64 run ids" in _one_line_error(capsys)


def test_the_memory_cap_is_configurable(tmp_path, capsys, monkeypatch):
    f = tmp_path / "s.toml"
    f.write_text(SMALL)
    monkeypatch.setenv("ENGAGERL_MAX_MEMORY", "1K")
    assert main(["sweep", str(f), "--out", str(tmp_path / "o"), "--workers", "1"]) == 2
    line = _one_line_error(capsys)
    assert "more than the limit of 1.00 KiB (set by ENGAGERL_MAX_MEMORY)" in line \
        or "more than the limit of 1 KiB (set by ENGAGERL_MAX_MEMORY)" in line, line
    monkeypatch.setenv("ENGAGERL_MAX_MEMORY", "64M")
    assert main(["sweep", str(f), "--out", str(tmp_path / "o"), "--workers", "1",
                 "--no-progress"]) == 0


# -- item 9: read-only and full disks, wrong kinds of paths and files ------------------
@pytest.fixture
def tmpfs(tmp_path):
    mounts: list[Tmpfs] = []

    def make(size: str) -> Tmpfs:
        m = Tmpfs(tmp_path / f"mnt{len(mounts)}", size)
        mounts.append(m)
        return m

    yield make
    for m in mounts:
        m.unmount()


def test_a_read_only_out_is_refused_before_any_work(tmp_path, tmpfs, capsys):
    fs = tmpfs("1m")
    fs.remount("ro")
    f = tmp_path / "s.toml"
    f.write_text(SMALL)
    assert main(["sweep", str(f), "--out", str(fs.path / "o"), "--workers", "1"]) == 2
    line = _one_line_error(capsys)
    assert "read-only file system" in line and str(fs.path) in line


@pytest.mark.parametrize("fault", ["read-only", "full"])
def test_a_disk_turning_read_only_or_full_mid_sweep_then_resume(tmp_path, tmpfs, capsys,
                                                                  small_dir, fault):
    spec = spec_of(SMALL)
    fs = tmpfs("64k" if fault == "full" else "1m")
    out = fs.path / "o"

    undo = []

    def go_read_only(unit, res, path):
        if fault == "read-only" and len(chunk_files(out)) == 6:
            undo.append(bind_read_only(out))

    with pytest.raises(UsageError) as err:
        run_sweep(spec, out, chunk_size=1, progress=False, on_chunk=go_read_only)
    msg = str(err.value)
    assert "\n" not in msg and "settings are saved; the same command resumes" in msg
    assert ("the file system is read-only" if fault == "read-only" else "the disk is full") in msg
    kept = chunk_files(out)
    assert 0 < len(kept) < 24
    for u in undo:
        u()
    fs.remount("rw,size=4m")
    assert not temp_files(out)
    report = run_sweep(spec, out, chunk_size=1, progress=False)
    assert report.complete and report.rejected == 0
    assert report.resumed_settings == len(kept)
    assert_same_results(results(out), results(small_dir))


def test_wrong_kinds_of_paths_and_files(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text(SMALL)
    existing = tmp_path / "existing.csv"
    existing.write_text("a,b\n")
    assert main(["sweep", str(f), "--out", str(existing)]) == 2
    assert "is an existing file; give a directory" in _one_line_error(capsys)
    binary = tmp_path / "b.toml"
    binary.write_bytes(bytes(range(256)))
    assert main(["sweep", str(binary), "--dry-run"]) == 2
    assert "is a binary file" in _one_line_error(capsys)
    latin = tmp_path / "l.toml"
    latin.write_bytes('[sweep]\nmodel = "meta"\ndescription = "\xe9"\n'.encode("latin-1"))
    assert main(["sweep", str(latin), "--dry-run"]) == 2
    assert "is not UTF-8 text" in _one_line_error(capsys)
    assert main(["sweep", str(tmp_path), "--dry-run"]) == 2
    assert "is a directory" in _one_line_error(capsys)
    assert main(["sweep", "smo\x00ke", "--dry-run"]) == 2
    assert "contains a NUL byte" in _one_line_error(capsys)


@pytest.mark.parametrize(("name", "bad"), [("a\\u0000b", "'a\\x00b'"),
                                           ("two\\nlines", "'two\\nlines'")])
def test_control_characters_in_a_sweep_name_are_refused(tmp_path, capsys, name, bad):
    f = tmp_path / "s.toml"
    f.write_text(SMALL.replace("[sweep]\n", f'[sweep]\nname = "{name}"\n', 1))
    assert main(["sweep", str(f), "--dry-run"]) == 2
    line = _one_line_error(capsys)
    assert f"[sweep] name: {bad} must not contain control characters" in line


def test_analyze_into_a_broken_pipe_is_quiet(tmp_path):
    f = tmp_path / "many.toml"
    f.write_text('[sweep]\nmodel = "meta"\n[task]\nblock_length = 5\nblocks = 1\n'
                 "[random]\nsamples = 3000\nmu = [0, 1]\ntau1 = [1, 100]\n")
    out = tmp_path / "o"
    assert main(["sweep", str(f), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    res = subprocess.run(f"{sys.executable} -m engagerl.cli analyze {out} --top 3000 --no-plot"
                         " | head -n 2", shell=True, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and len(res.stdout.splitlines()) == 2
    assert res.stderr == "", res.stderr


def test_analyze_outputs_are_checked_before_work(tmp_path, small_dir, capsys, tmpfs):
    assert main(["analyze", str(small_dir), "--plot", str(tmp_path / "no" / "p.png")]) == 2
    assert "does not exist" in _one_line_error(capsys)
    assert capsys.readouterr().out == ""  # refused before the table
    assert main(["analyze", str(small_dir), "--csv", str(tmp_path)]) == 2
    assert "is a directory" in _one_line_error(capsys)
    fs = tmpfs("1m")
    out = _copy(small_dir, fs.path / "o")
    fs.remount("ro")
    assert main(["analyze", str(out)]) == 2  # the default plot DIR/performance.png
    line = _one_line_error(capsys)
    assert "--plot" in line and "read-only file system" in line
    assert main(["analyze", str(out), "--no-plot"]) == 0  # reading a read-only sweep is fine


# -- item 10: values checked as everywhere else ------------------------------------------
@pytest.mark.parametrize(("table", "needle"), [
    ("[params]\ngamma = 2\n", "[params] gamma: gamma=2 is outside its valid range"),
    ("[params]\nalpha_q = 5\n", "[params] alpha_q: alpha_q=5 is outside its valid range"),
    ("[grid]\nbeta = [-1, 2]\n", "beta=-1 is outside its valid range"),
    ("[params]\nbeta = 7\n", "does not use parameter 'beta'"),
    ("[list]\ntau1 = [10, 0]\n", "tau1=0 is outside its valid range"),
])
def test_parameter_values_outside_their_range_are_refused(tmp_path, capsys, table, needle):
    model = "fixed" if "beta = [" in table else "meta"
    f = tmp_path / "s.toml"
    f.write_text(f'[sweep]\nmodel = "{model}"\nseed = 1\n' + table)
    assert main(["sweep", str(f), "--dry-run"]) == 2
    assert needle in _one_line_error(capsys)


# -- item 17: the declared pyarrow excludes 14.0.0; the docs bind Dask to loopback --------
def test_pyarrow_floor_and_dask_security_note():
    from packaging.requirements import Requirement

    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib

    root = Path(__file__).resolve().parents[1]
    extras = tomllib.loads((root / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    reqs = [Requirement(r) for r in extras["sweep"]]
    pyarrow = next(r for r in reqs if r.name == "pyarrow")
    assert not pyarrow.specifier.contains("14.0.0") and pyarrow.specifier.contains("14.0.1")
    docs = (root / "docs" / "sweeps.md").read_text()
    commands = [line for line in docs.splitlines() if "dask scheduler" in line]
    assert commands and all("--host 127.0.0.1" in line for line in commands)
    prose = " ".join(docs.split())
    assert "runs whatever code any client that reaches it sends, without authentication" in prose
    assert "use TLS with client certificates" in prose


# -- item 6: an interrupt stops at once but keeps the results that have already arrived ----
def test_an_interrupt_keeps_the_results_that_already_arrived(tmp_path):
    from engagerl.sweep.executors import LocalExecutor

    spec = spec_of(LONG)
    out = tmp_path / "o"
    ex = LocalExecutor(2)

    def wait_then_interrupt(unit, res, path):
        time.sleep(3.0)  # the other chunks in flight finish meanwhile
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt) as err:
        run_sweep(spec, out, executor=ex, progress=False, on_chunk=wait_then_interrupt)
    report = err.value.sweep_report
    kept = chunk_files(out)
    assert len(kept) == report.new_chunks >= 2  # the first, and those drained on the interrupt
    assert report.done_settings == 4 * len(kept) and not temp_files(out)
    e, _ = reference(spec)
    df = results(out)
    np.testing.assert_array_equal(np.stack(df["engagement_runs"].to_numpy()),
                                  e[df["setting"].to_numpy()])
