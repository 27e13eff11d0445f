"""The clients of docs/robot.md against a real `engagerl serve`: engagerl.serve.client (Python 3,
and copied alone under the oldest Python it claims), and the NAOqi program run by a real
Python 2.7 and by Python 3 on a stand-in `naoqi` module, each giving the decisions of
OnlineAgent fed the same input."""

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


FAKE_NAOQI = '''# A stand-in for NAOqi's Python SDK: ALMemory plays back head angles, trial by
# trial (a trial starts with each pointing gesture; an empty trial: no one visible), ALMotion
# records its calls; all written to calls.json at exit.
import atexit, json, os
_D = os.environ["FAKE_NAOQI"]
_TRIALS = json.load(open(os.path.join(_D, "trials.json")))
_REST = [1.4, -0.2, 0.4]
_S = {"trial": -1, "k": 0, "calls": []}
atexit.register(lambda: json.dump(_S["calls"], open(os.path.join(_D, "calls.json"), "w")))


class _Memory(object):
    def getData(self, key):
        samples = _TRIALS[_S["trial"]]
        if key == "PeoplePerception/VisiblePeopleList":
            return [4] if samples else []
        if key == "PeoplePerception/Person/4/HeadAngles":
            yaw = samples[_S["k"]]
            _S["k"] += 1
            return [yaw, 0.05, 0.0]
        raise RuntimeError("ALMemory: no key " + key)


class _Motion(object):
    def wakeUp(self):
        _S["calls"].append(["wakeUp"])

    def rest(self):
        _S["calls"].append(["rest"])

    def angleInterpolationWithSpeed(self, names, angles, speed):
        if list(angles) != _REST:
            _S["trial"] += 1
            _S["k"] = 0
        _S["calls"].append(["move", list(names), list(angles), speed])


def ALProxy(name, ip, port):
    return {"ALMemory": _Memory, "ALMotion": _Motion}[name]()
'''
CUBE_YAW = {1: -50.0, 2: -30.0, 3: -10.0, 4: 10.0, 5: 30.0, 6: 50.0}  # the program's


def run_naoqi_program(exe: str, tmp_path: Path, url: str, trials: list[list[float]],
                      **env_extra: str) -> subprocess.CompletedProcess:
    (tmp_path / "naoqi.py").write_text(FAKE_NAOQI)
    (tmp_path / "robot.py").write_text(naoqi_snippet())
    (tmp_path / "trials.json").write_text(json.dumps(trials))
    env = {**os.environ, "ENGAGERL_SERVER": url, "FAKE_NAOQI": str(tmp_path),
           "PYTHONPATH": str(tmp_path), "SAMPLE_PERIOD": "0", **env_extra}
    return subprocess.run([exe, str(tmp_path / "robot.py")], capture_output=True, text=True,
                          env=env, timeout=60, cwd=tmp_path)


@pytest.mark.parametrize("version", ["2.7", "3"])
def test_naoqi_program_runs(server, version, tmp_path):
    """The whole NAOqi program of docs/robot.md on a stand-in NAOqi: its decisions are the
    agent's fed the yaws it read from HeadAngles, its gesture speeds the mapped parameter
    within the limits, a trial without a face done again and not learned."""
    import math

    exe = sys.executable if version == "3" else find_python(version)
    if exe is None:
        pytest.skip(f"no Python {version} interpreter here")
    rng = np.random.default_rng(4)
    degrees = [np.round(rng.normal(5.0, 8.0, 5), 3).tolist() for _ in range(8)]
    radians = [[math.radians(y) for y in t] for t in degrees]
    played = radians[:3] + [[]] + radians[3:]  # the 4th trial: nobody visible
    label = f"naoqi-{version}"
    out = run_naoqi_program(exe, tmp_path, server.url, played, N_TRIALS="8", SAMPLES="5",
                            PARTICIPANT=label)
    assert out.returncode == 0, out.stderr
    sid = next(x["id"] for x in server.call("GET", "/sessions")[1]["sessions"]
               if x["label"] == label)
    rows = server.call("GET", f"/sessions/{sid}/trials")[1]["trials"]
    assert [r["step"] for r in rows] == list(range(9))
    # the reference: the agent and estimator fed the yaws the program read
    est = EngagementEstimator.from_task(TaskConfig())
    agent = OnlineAgent("meta", preset="tcds-best", seed=7)
    d = agent.act()
    want = [(d.action, d.param)]
    for t in radians:
        e_prev = est.e_hat
        e = est.update([math.degrees(y) for y in t], CUBE_YAW[d.action])
        d = agent.learn(float(task_reward(e, e_prev, 0.7, 0.0, 10.0)))
        want.append((d.action, d.param))
    assert [(r["action"], r["param"]) for r in rows] == want
    calls = json.loads((tmp_path / "calls.json").read_text())
    points = [c for c in calls if c[0] == "move" and c[2] != [1.4, -0.2, 0.4]]
    assert len(points) == 9  # 8 learned trials and the one without a face, done again
    executed = want[:3] + [want[3]] + want[3:8]
    for (_, names, angles, speed), (action, param) in zip(points, executed, strict=True):
        assert names == ["RShoulderPitch", "RShoulderRoll", "RElbowRoll"]
        assert angles == pytest.approx([0.2, 0.6 - 0.3 * action, 0.1])  # its cube's pose
        expected = min(0.5, max(0.05, 0.05 + (param + 100.0) / 200.0 * 0.45))
        assert speed == pytest.approx(expected, abs=1e-12) and 0.05 <= speed <= 0.5


@pytest.mark.parametrize("version", ["2.7", "3"])
def test_naoqi_program_without_a_server_stops_the_robot(version, tmp_path):
    """No server: URLError retried with backoff, then the robot at rest, exit 3, one line."""
    import socket
    import time

    exe = sys.executable if version == "3" else find_python(version)
    if exe is None:
        pytest.skip(f"no Python {version} interpreter here")
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    t0 = time.monotonic()
    out = run_naoqi_program(exe, tmp_path, f"http://127.0.0.1:{port}", [[]],
                            ENGAGERL_TRIES="2")
    assert out.returncode == 3, out.stderr
    assert "no answer after 1 tries" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert time.monotonic() - t0 < 30
    assert json.loads((tmp_path / "calls.json").read_text())[-1] == ["rest"]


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
