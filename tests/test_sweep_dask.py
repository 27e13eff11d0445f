"""Sweeps on a real Dask distributed cluster on loopback: equal to local, bit for bit, and
surviving a worker killed in the middle of the run."""

from __future__ import annotations

import os
import signal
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
