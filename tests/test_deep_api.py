"""engagerl.deep without its extra: it imports, names its agents and says what is missing."""

from __future__ import annotations

import subprocess
import sys

import pytest

import engagerl.deep as deep
from engagerl.errors import UsageError


def test_deep_agents_are_named_without_importing_torch():
    code = ("import sys, engagerl.deep as d; print(','.join(d.DEEP_AGENTS)); "
            "print('torch' in sys.modules, 'stable_baselines3' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["ppo,sac,pdqn", "False", "False"]


def test_a_missing_package_is_one_clear_error(monkeypatch):
    monkeypatch.setattr(deep, "REQUIRES", ("numpy", "no_such_package_for_engagerl"))
    assert not deep.available()
    with pytest.raises(UsageError, match=r"no_such_package_for_engagerl.*\.\[deep\]"):
        deep.run_online("ppo", {}, steps=10, runs=1, seed=0)


def test_tuning_records_the_versions_it_ran_with(tmp_path, monkeypatch):
    # run_online stubbed: what is tested is best.json's record, not the learning (which needs
    # the extra); a deep agent's score moves with these versions.
    import json

    import numpy as np

    from engagerl.deep import tune

    monkeypatch.setattr(deep, "run_online", lambda *a, runs, steps, **k: np.ones((runs, steps)))
    monkeypatch.setitem(tune.GRIDS, "pdqn", [{"learning_rate_q": 1e-3}])
    assert tune.main(["--agents", "pdqn", "--runs", "1", "--steps", "10", "--out",
                      str(tmp_path), "--no-progress"]) == 0
    versions = json.loads((tmp_path / "best.json").read_text())["versions"]
    assert set(versions) == {"python", "platform", *tune.STACK}
    assert versions["numpy"] == np.__version__
    assert all(isinstance(v, str) and v for v in versions.values())
