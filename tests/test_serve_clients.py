"""The clients of docs/robot.md against a real `engagerl serve`: engagerl.serve.client (Python 3,
and copied alone under the oldest Python it claims), and the NAOqi snippet run by a real
Python 2.7 and by Python 3, each giving the decisions of OnlineAgent fed the same input."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("starlette", reason="needs the 'serve' extra")

from engagerl.agent import OnlineAgent  # noqa: E402
from engagerl.headpose.estimator import EngagementEstimator  # noqa: E402
from engagerl.task import TaskConfig  # noqa: E402
from engagerl.task import reward as task_reward  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "robot.md"


def find_python(version: str) -> str | None:
    """An interpreter of this version: on PATH, or in pyenv's versions folder."""
    exe = shutil.which(f"python{version}")
    if exe:
        probe = subprocess.run([exe, "-c", "print(1)"], capture_output=True, text=True)
        if probe.returncode == 0:
            return exe
    root = Path(os.environ.get("PYENV_ROOT", Path.home() / ".pyenv")) / "versions"
    for d in sorted(root.glob(f"{version}.*"), reverse=True):
        exe_path = d / "bin" / f"python{version}"
        if exe_path.exists():
            return str(exe_path)
    return None


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from test_serve_faults import Server

    srv = Server(tmp_path_factory.mktemp("clients") / "state")
    yield srv
    srv.stop()


def headpose_reference(seed: int, trials: list[tuple[list[float], float]]) -> list[dict]:
    """What a meta/tcds-best agent with the default estimator decides on these trials."""
    est = EngagementEstimator.from_task(TaskConfig())
    agent = OnlineAgent("meta", preset="tcds-best", seed=seed)
    d = agent.act()
    out = [{"action": d.action, "param": d.param}]
    for yaws, target in trials:
        e_prev = est.e_hat
        e = est.update(yaws, target)
        d = agent.learn(float(task_reward(e, e_prev, 0.7, 0.0, 10.0)))
        out.append({"action": d.action, "param": d.param})
    return out


def test_python3_client(server):
    from engagerl.serve.client import Client, ServerError

    c = Client(server.url)
    s = c.create(model="meta", preset="tcds-best", seed=5, label="client")
    ref = OnlineAgent("meta", preset="tcds-best", seed=5)
    d = ref.act()
    assert s.decision == {"action": d.action, "param": d.param}
    for r in np.random.default_rng(1).normal(0, 0.5, 20):
        d = ref.learn(float(r))
        assert s.learn(float(r)) == {"action": d.action, "param": d.param}
    assert s.step == 20 and s.state()["step"] == 20
    # a retry with a stale step is refused and changes nothing
    stale = c.session(s.id)
    stale.step = 19
    with pytest.raises(ServerError) as e:
        stale.learn(0.3)
    assert e.value.status == 409 and s.act() == {"action": d.action, "param": d.param}
    with pytest.raises(ServerError) as e:
        c.create(model="nope")
    assert e.value.status == 422 and "unknown model" in e.value.message
    assert [t["step"] for t in s.trials(since=18)] == [19, 20]
    assert s.checkpoint() == 20
    s.delete()
    assert all(x["id"] != s.id for x in c.sessions())


def test_client_module_alone_on_python_3_8(server, tmp_path):
    exe = find_python("3.8")
    if exe is None:
        pytest.skip("no Python 3.8 interpreter here")
    shutil.copy(ROOT / "src" / "engagerl" / "serve" / "client.py", tmp_path / "client.py")
    script = ("import json, sys; from client import Client\n"
              "s = Client(sys.argv[1]).create(model='fixed', seed=3)\n"
              "ds = [s.decision] + [s.learn(r) for r in (0.1, -0.2, 0.3)]\n"
              "print(json.dumps(ds))\n")
    out = subprocess.run([exe, "-c", script, server.url], cwd=tmp_path, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    ref = OnlineAgent("fixed", seed=3)
    ds = [ref.act()] + [ref.learn(r) for r in (0.1, -0.2, 0.3)]
    assert json.loads(out.stdout) == [{"action": d.action, "param": d.param} for d in ds]


def naoqi_snippet() -> str:
    text = DOC.read_text(encoding="utf-8")
    m = re.search(r"<!-- naoqi-snippet -->\s*```python\n(.*?)```", text, re.S)
    assert m, "docs/robot.md lost its NAOqi snippet"
    return m.group(1)


@pytest.mark.parametrize("version", ["2.7", "3"])
def test_naoqi_snippet_runs(server, version):
    exe = sys.executable if version == "3" else find_python(version)
    if exe is None:
        pytest.skip(f"no Python {version} interpreter here")
    rng = np.random.default_rng(4)
    trials = [(np.round(rng.normal(2.0, 3.0, 5), 3).tolist(), 0.0) for _ in range(8)]
    prelude = ("import json\n"
               f"TRIALS = {json.dumps([y for y, _ in trials])}\n"
               "N_TRIALS = len(TRIALS)\n"
               "CUBE_YAW = dict((a, 0.0) for a in range(1, 7))\n"
               "DECISIONS = []\n"
               "def run_trial(action, param):\n"
               "    DECISIONS.append({'action': action, 'param': param})\n"
               "    return TRIALS[len(DECISIONS) - 1]\n")
    epilogue = "\nDECISIONS.append(decision)\nprint(json.dumps(DECISIONS))\n"
    code = prelude + naoqi_snippet().replace("\"seed\": 7", "\"seed\": 9") + epilogue
    env = {**os.environ, "ENGAGERL_SERVER": server.url}
    env.pop("PYTHONPATH", None)
    out = subprocess.run([exe, "-c", code], capture_output=True, text=True, env=env,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == headpose_reference(9, trials)


def test_public_address_with_token_file(tmp_path):
    """Bound to every address with --token-file: the token opens it, nothing else does."""
    from engagerl.serve.client import Client, ServerError
    from test_serve_faults import Server

    token = "k7Qe0Zp1-bench-token-0123456789"
    f = tmp_path / "token"
    f.write_text(token + "\n")
    f.chmod(0o600)
    srv = Server(tmp_path / "state", "--host", "0.0.0.0", "--token-file", str(f))
    try:
        url = srv.url.replace("0.0.0.0", "127.0.0.1")
        s = Client(url, token=token).create(model="meta", seed=1)
        assert s.learn(0.2)["action"] >= 1
        for wrong in (None, token[:-1]):
            with pytest.raises(ServerError) as e:
                Client(url, token=wrong).sessions()
            assert e.value.status == 401 and "bearer token" in e.value.message
        assert Client(url, token=token).sessions()[0]["step"] == 1
    finally:
        srv.stop()
