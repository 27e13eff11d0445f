"""Cold start: `auto` keeps small batches off a lockstep kernel that would first compile."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import engagerl.engine as engine
from engagerl.engine import simulate
from engagerl.kernels import scalar
from engagerl.kernels.lockstep import softmax as lockstep_softmax
from engagerl.task import TaskConfig

SHORT = TaskConfig(blocks=2, block_length=25)


def test_kernel_ready_reads_the_cache_and_the_process(tmp_path):
    # An empty cache and a fresh process: nothing is ready (and asking compiles nothing).
    probe = ("from engagerl.engine import kernel_ready\n"
             "from engagerl.kernels import scalar\n"
             "from engagerl.kernels.lockstep import softmax\n"
             "print(kernel_ready(softmax._block_loop), kernel_ready(scalar.simulate_batch),"
             " bool(softmax._block_loop.signatures))\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False", "False"]
    # Here, once a kernel has run (or loaded), it is ready, for its precision only.
    simulate("meta", {}, runs=8, task=SHORT, backend="lockstep")
    assert engine.kernel_ready(lockstep_softmax._block_loop)
    assert not engine.kernel_ready(lockstep_softmax._block_loop, "float16")


def _spy(monkeypatch):
    calls: list[int] = []
    real = lockstep_softmax.simulate_lockstep

    def spy(params, *args, **kwargs):
        calls.append(params.shape[0])
        return real(params, *args, **kwargs)

    monkeypatch.setattr(lockstep_softmax, "simulate_lockstep", spy)
    return calls


def test_cold_lockstep_sends_small_batches_to_the_scalar_path(monkeypatch):
    monkeypatch.setattr(engine, "kernel_ready", lambda *a, **k: False)
    monkeypatch.setattr(engine, "_cold_steps", [0])
    monkeypatch.setattr(engine, "COLD_SCALAR_STEPS", 3 * 40 * SHORT.steps)
    calls = _spy(monkeypatch)
    got = [simulate("meta", {}, runs=40, seed=5, task=SHORT, trace=True) for _ in range(4)]
    # Three batches fit in the budget and run on the scalar path; the fourth compiles.
    assert calls == [40]
    assert engine._cold_steps[0] == 3 * 40 * SHORT.steps
    want = simulate("meta", {}, runs=40, seed=5, task=SHORT, trace=True, backend="lockstep")
    for res in got:  # the same bits whichever path ran
        np.testing.assert_array_equal(res.mean_engagement, want.mean_engagement)
        for name in want.trace:
            np.testing.assert_array_equal(res.trace[name], want.trace[name], err_msg=name)


@pytest.mark.parametrize("asked", [{"backend": "lockstep"}, {"precision": "float32"}])
def test_cold_rule_leaves_an_explicit_path_alone(monkeypatch, asked):
    monkeypatch.setattr(engine, "kernel_ready", lambda *a, **k: False)
    monkeypatch.setattr(engine, "_cold_steps", [0])
    calls = _spy(monkeypatch)
    simulate("meta", {}, runs=20, seed=1, task=SHORT, **asked)
    assert calls == [20]
    assert engine._cold_steps[0] == 0


def test_warm_up_compiles_both_paths(monkeypatch):
    seen: list[str] = []
    real_batch = scalar.simulate_batch
    monkeypatch.setattr(scalar, "simulate_batch",
                        lambda *a: (seen.append("scalar"), real_batch(*a))[1])
    calls = _spy(monkeypatch)
    engine.warm_up("meta")
    assert seen == ["scalar"] and calls == [engine.SCALAR_BELOW]


def test_cold_rule_covers_the_kalman_models(monkeypatch):
    from engagerl.kernels.lockstep import ktd as lockstep_ktd

    monkeypatch.setattr(engine, "kernel_ready", lambda *a, **k: False)
    monkeypatch.setattr(engine, "_cold_steps", [0])
    calls: list[int] = []
    real = lockstep_ktd.simulate_lockstep_ktd

    def spy(params, *args):
        calls.append(params.shape[0])
        return real(params, *args)

    monkeypatch.setattr(lockstep_ktd, "simulate_lockstep_ktd", spy)
    cold = simulate("kalman-ql", {}, runs=12, seed=2, task=SHORT)
    assert calls == [] and engine._cold_steps[0] == 12 * SHORT.steps
    warm = simulate("kalman-ql", {}, runs=12, seed=2, task=SHORT, backend="lockstep")
    assert calls == [12]
    np.testing.assert_array_equal(cold.mean_engagement, warm.mean_engagement)
