"""Sweeps on a real Dask distributed cluster on loopback: equal to local, bit for bit, and
surviving a worker killed in the middle of the run."""

from __future__ import annotations

import os
import signal
import socket
import time

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from _sweep_util import (  # noqa: E402
    LONG,
    SMALL,
    assert_same_results,
    chunk_files,
    reference,
    results,
    spec_of,
    temp_files,
)
from engagerl.sweep import run_sweep  # noqa: E402
from engagerl.sweep.executors import DaskExecutor  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    """A scheduler and two single-threaded worker processes (with nannies) on 127.0.0.1."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None,
                                  silence_logs=40) as c:
        yield c


def _worker_pids(address):
    with distributed.Client(address, timeout=30) as client:
        return client.run(os.getpid)


def test_dask_results_equal_local_bit_for_bit(tmp_path, cluster):
    spec = spec_of(SMALL)
    run_sweep(spec, tmp_path / "local", chunk_size=5, progress=False)
    ex = DaskExecutor(cluster.scheduler_address, min_workers=2)
    assert ex.workers == 2
    report = run_sweep(spec, tmp_path / "dask", executor=ex, chunk_size=3, progress=False)
    assert report.complete and "Dask at tcp://127.0.0.1:" in report.executor
    assert_same_results(results(tmp_path / "dask"), results(tmp_path / "local"))


def test_sweep_survives_a_worker_killed_mid_run(tmp_path, cluster):
    spec = spec_of(LONG)  # 40 chunks of 4 settings x 10 runs x 1000 steps
    address = cluster.scheduler_address
    killed = []

    # one client per process (two sync clients in one process confuse distributed's futures)
    ex = DaskExecutor(address, min_workers=2)
    pids = ex.client.run(os.getpid)

    def kill_one_worker(unit, res, path):
        if len(chunk_files(tmp_path / "o")) >= 3 and not killed:
            # SIGKILL a worker that is running a chunk of ours right now
            busy = [w for w, keys in ex.client.processing().items()
                    if any(str(k).startswith("engagerl-chunk-") for k in keys)]
            if busy:
                victim = pids[busy[0]]
                os.kill(victim, signal.SIGKILL)
                killed.append(victim)

    report = run_sweep(spec, tmp_path / "o", executor=ex, progress=False,
                       on_chunk=kill_one_worker)
    assert killed, "the worker was not killed"
    assert report.complete and report.new_chunks == 40 and report.new_settings == 160
    # nothing lost, nothing twice, nothing partial
    assert len(chunk_files(tmp_path / "o")) == 40 and not temp_files(tmp_path / "o")
    df = results(tmp_path / "o")
    assert list(df["setting"]) == list(range(160))
    e, r = reference(spec)
    np.testing.assert_array_equal(np.stack(df["engagement_runs"].to_numpy()), e)
    np.testing.assert_array_equal(np.stack(df["reward_runs"].to_numpy()), r)
    # the nanny replaced the killed worker
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        after = _worker_pids(address)
        if len(after) == 2 and killed[0] not in after.values():
            break
        time.sleep(0.2)
    assert killed[0] not in _worker_pids(address).values()


def test_unreachable_scheduler_is_a_usage_error():
    from engagerl.errors import UsageError

    with pytest.raises(UsageError, match="cannot reach the Dask scheduler"):
        DaskExecutor("tcp://127.0.0.1:1", timeout=2)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_losing_the_scheduler_ends_the_sweep_in_one_line_and_it_resumes(tmp_path):
    """SIGKILL the Dask scheduler in the middle of a sweep: one line, exit status 2, the
    finished chunks kept; a new cluster finishes it, equal to the direct computation."""
    import subprocess
    import sys

    f = tmp_path / "long.toml"
    f.write_text(LONG)
    out = tmp_path / "o"
    bin_dir = os.path.dirname(sys.executable)

    def cluster_procs():
        port = _free_port()
        address = f"tcp://127.0.0.1:{port}"
        sched = subprocess.Popen([os.path.join(bin_dir, "dask"), "scheduler", "--host",
                                  "127.0.0.1", "--port", str(port), "--no-dashboard"],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        listening = time.monotonic() + 60  # the worker and the sweep find it up
        while time.monotonic() < listening and sched.poll() is None:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.1)
        worker = subprocess.Popen([os.path.join(bin_dir, "dask"), "worker", address,
                                   "--nthreads", "1", "--nworkers", "1", "--no-dashboard"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return address, sched, worker

    address, sched, worker = cluster_procs()
    cmd = [sys.executable, "-m", "engagerl.cli", "sweep", str(f), "--out", str(out),
           "--scheduler", address, "--no-progress"]
    try:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        deadline = time.monotonic() + 120
        while len(chunk_files(out)) < 3 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        sched.kill()
        _, err = proc.communicate(timeout=120)
    finally:
        sched.kill()
        worker.terminate()
        worker.wait(30)
    lines = err.decode().strip().splitlines()
    assert proc.returncode == 2, err.decode()
    assert len(lines) == 1 and "lost the Dask scheduler at" in lines[0], err.decode()
    kept = len(chunk_files(out))
    assert 3 <= kept < 40 and not temp_files(out)

    address, sched, worker = cluster_procs()
    try:
        done = subprocess.run(cmd[:-2] + [address, "--no-progress"], capture_output=True,
                              text=True, timeout=300)
    finally:
        sched.kill()
        worker.terminate()
        worker.wait(30)
    assert done.returncode == 0, done.stderr
    assert "160/160 settings done" in done.stdout
    e, _ = reference(spec_of(LONG))
    np.testing.assert_array_equal(np.stack(results(out)["engagement_runs"].to_numpy()), e)
