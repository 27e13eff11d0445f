"""engagerl serve in-process (Starlette's test client): the API, validation, durability on
restart of the store, auth, the WebSocket feed. The real server process is killed in
test_serve_faults.py; the dashboard is opened in a browser in test_serve_browser.py."""

from __future__ import annotations

import json
import math
import os
import re
import stat
import sys
import warnings

import numpy as np
import pytest

pytest.importorskip("starlette", reason="needs the 'serve' extra")
pytest.importorskip("httpx", reason="needs the 'serve' extra (the test client uses httpx)")

with warnings.catch_warnings():  # newer Starlette suggests httpx2; httpx works on all
    warnings.filterwarnings("ignore", message="Using `httpx`")
    from starlette.testclient import TestClient  # noqa: E402

from engagerl.agent import OnlineAgent  # noqa: E402
from engagerl.headpose.estimator import EngagementEstimator  # noqa: E402
from engagerl.serve.app import create_app  # noqa: E402
from engagerl.serve.sessions import ID_RE, SessionStore  # noqa: E402
from engagerl.task import TaskConfig  # noqa: E402
from engagerl.task import reward as task_reward  # noqa: E402

JSON = {"Content-Type": "application/json"}


@pytest.fixture
def state_dir(tmp_path):
    return tmp_path / "state"


def open_client(state_dir, **app_kw):
    store = SessionStore(state_dir, snapshot_every=app_kw.pop("snapshot_every", 1000)).open()
    client = TestClient(create_app(store, **app_kw))
    client.__enter__()
    return store, client


def close_client(store, client):
    client.__exit__(None, None, None)
    store.close()


@pytest.fixture
def api(state_dir):
    store, client = open_client(state_dir)
    yield client
    close_client(store, client)


def create(client, **body):
    r = client.post("/sessions", json=body)
    assert r.status_code == 201, r.text
    return r.json()


def learn(client, sid, **body):
    r = client.post(f"/sessions/{sid}/learn", json=body)
    assert r.status_code == 200, r.text
    return r.json()


def rewards(n, seed=5):
    return np.random.default_rng(seed).normal(0.0, 0.6, n).tolist()


@pytest.mark.parametrize(("model", "extra"), [
    ("meta", {"preset": "tcds-best"}),
    ("meta", {"preset": "tcds-best", "sigma_trend": True}),
    ("fixed", {"params": {"sigma": 10.0, "beta": 4.0}}),
    ("kalman-ql", {}),
])
def test_session_equals_online_agent(api, model, extra):
    """A served session makes exactly the decisions of OnlineAgent fed the same rewards."""
    out = create(api, model=model, seed=11, **extra)
    kw = {k: v for k, v in extra.items() if k != "preset"}
    ref = OnlineAgent(model, preset=extra.get("preset", "default"), seed=11, **kw)
    d = ref.act()
    assert out["decision"] == {"action": d.action, "param": d.param}
    for i, r in enumerate(rewards(60)):
        got = learn(api, out["id"], reward=r)
        d = ref.learn(r)
        assert got["decision"] == {"action": d.action, "param": d.param}
        assert got["step"] == i + 1
        assert got["beta"] == ref.beta and got["sigma"] == ref.sigma
    state = api.get(f"/sessions/{out['id']}").json()
    assert state["q_values"] == ref.q_values.tolist()
    assert state["probabilities"] == ref.probabilities.tolist()


def test_yaws_become_e_hat_and_reward(api):
    """learn with yaw samples: e-hat from EngagementEstimator, the task's reward of e-hat."""
    out = create(api, model="meta", seed=2, headpose={"k": 1.5, "sigma_n": 0.5, "lam": 0.6})
    task = TaskConfig(lam=0.6, hp_k=1.5, sigma_n=0.5)
    est = EngagementEstimator.from_task(task)
    ref = OnlineAgent("meta", seed=2)
    ref.act()
    rng = np.random.default_rng(0)
    for _ in range(15):
        yaws = rng.normal(3.0, 2.0, 6).tolist()
        e_prev = est.e_hat
        e_hat = est.update(yaws, 1.0)
        r = float(task_reward(e_hat, e_prev, 0.6, 0.0, 10.0))
        got = learn(api, out["id"], yaws=yaws, target_yaw=1.0)
        d = ref.learn(r)
        assert got["e_hat"] == e_hat and got["reward"] == r
        assert got["e_interval"] == list(est.interval)
        assert got["decision"] == {"action": d.action, "param": d.param}
    # a reward-only step keeps the estimate where it was
    learn(api, out["id"], reward=0.1)
    assert api.get(f"/sessions/{out['id']}").json()["e_hat"] == est.e_hat


def test_experiment_configuration(api):
    from engagerl.experiments.configs import get_config
    from engagerl.models import get_model

    exp = get_config("calibrated")
    used = {k: v for k, v in exp.params().items() if k in get_model(exp.model).uses}
    out = create(api, experiment="calibrated", seed=4)
    task = exp.task([exp.mu_base])
    ref = OnlineAgent(exp.model, used, seed=4, n_actions=task.n_actions,
                      sampling=task.sampling, param_min=task.param_min,
                      param_max=task.param_max, grid_step=task.grid_step,
                      sigma_trend=exp.agent_options().sigma_trend)
    d = ref.act()
    assert out["decision"] == {"action": d.action, "param": d.param}
    for r in rewards(20):
        d = ref.learn(r)
        assert learn(api, out["id"], reward=r)["decision"] == {"action": d.action,
                                                               "param": d.param}


BAD_LEARN = [
    (b'{"reward": NaN}', "finite"),
    (b'{"reward": Infinity}', "finite"),
    (b'{"reward": -Infinity}', "finite"),
    (b'{"reward": 1e999}', "finite"),
    (b'{"reward": "0.5"}', "valid number"),
    (b'{"reward": true}', "valid number"),
    (b'{"reward": 2e6}', "less than or equal"),
    (b'{"reward": 0.5, "rewrd": 1}', "unknown field 'rewrd'"),
    (b'{"reward": 0.5, "yaws": [1.0], "target_yaw": 0}', "not both"),
    (b'{"yaws": [1.0, 2.0]}', "target_yaw"),
    (b'{"yaws": [], "target_yaw": 0}', "at least 1"),
    (b'{"yaws": [1.0, 200.0], "target_yaw": 0}', "less than or equal to 180"),
    (b'{"yaws": [1.0, NaN], "target_yaw": 0}', "finite"),
    (b'{"yaws": [1.0], "target_yaw": "left"}', "valid number"),
    (b'{"reward": 0.5, "step": 1.5}', "valid integer"),
    (b'{"reward": 0.5, "step": -1}', "greater than or equal"),
    (b'{}', "give 'reward'"),
    (b'[0.5]', "must be a JSON object"),
    (b'{"reward": 0.5', "not valid JSON"),
]


@pytest.mark.parametrize(("body", "needle"), BAD_LEARN)
def test_bad_learn_is_422_and_leaves_session_untouched(api, body, needle):
    out = create(api, model="meta", preset="tcds-best", seed=3)
    sid = out["id"]
    learn(api, sid, reward=0.2)
    before = api.get(f"/sessions/{sid}").json()
    r = api.post(f"/sessions/{sid}/learn", content=body, headers=JSON)
    assert r.status_code == 422, r.text
    msg = r.json()["error"]
    assert needle in msg and "\n" not in msg
    assert api.get(f"/sessions/{sid}").json() == before
    # and the next good step is the one the uninterrupted agent takes
    ref = OnlineAgent("meta", preset="tcds-best", seed=3)
    ref.act()
    ref.learn(0.2)
    d = ref.learn(-0.3)
    assert learn(api, sid, reward=-0.3)["decision"] == {"action": d.action, "param": d.param}


@pytest.mark.parametrize(("body", "needle"), [
    ({"model": "metta"}, "unknown model 'metta'"),
    ({"model": "meta", "preset": "best"}, "preset"),
    ({"model": "meta", "params": {"gama": 0.9}}, "unknown parameter 'gama'"),
    ({"model": "meta", "params": {"gamma": 1.5}}, "gamma=1.5"),
    ({"model": "meta", "seed": -1}, "greater than or equal to 0"),
    ({"model": "meta", "seed": 1.5}, "valid integer"),
    ({"model": "meta", "seed": "1"}, "valid integer"),
    ({"model": "meta", "n_actions": 0}, "n_actions"),
    ({"model": "meta", "sampling": "random"}, "sampling"),
    ({"model": "meta", "colour": "red"}, "unknown field 'colour'"),
    ({"model": "meta", "headpose": {"k": -1.0}}, "headpose.k"),
    ({"model": "meta", "headpose": {"kk": 1.0}}, "unknown field 'headpose.kk'"),
    ({"experiment": "calibrated", "model": "meta"}, "not both"),
    ({"experiment": "nope"}, "unknown experiment configuration"),
    ({"seed": 1}, "'model' is required"),
])
def test_bad_create_is_422(api, body, needle):
    r = api.post("/sessions", json=body)
    assert r.status_code == 422, r.text
    assert needle in r.json()["error"]
    assert api.get("/sessions").json()["sessions"] == []


def test_ids_unguessable_unknown_404(api, state_dir):
    ids = {create(api, model="meta", seed=0)["id"] for _ in range(5)}
    assert len(ids) == 5 and all(ID_RE.match(i) for i in ids)
    for bad in ("nope", "..", "%2e%2e%2fsessions", "A" * 22):
        r = api.post(f"/sessions/{bad}/learn", json={"reward": 0.1})
        assert r.status_code == 404, (bad, r.text)
    assert api.get("/sessions/" + "B" * 22).status_code == 404


def test_body_limit_and_content_type(state_dir):
    store, client = open_client(state_dir, max_body=1000)
    try:
        sid = create(client, model="meta")["id"]
        big = json.dumps({"yaws": [1.0] * 400, "target_yaw": 0.0})
        r = client.post(f"/sessions/{sid}/learn", content=big, headers=JSON)
        assert r.status_code == 413 and "limit of 1000" in r.json()["error"]
        r = client.post(f"/sessions/{sid}/learn", content=b'{"reward": 1}',
                        headers={"Content-Type": "text/plain"})
        assert r.status_code == 415

        def chunks():  # no Content-Length: the limit holds on the bytes read
            for _ in range(30):
                yield b" " * 50

        r = client.post(f"/sessions/{sid}/learn", content=chunks(), headers=JSON)
        assert r.status_code == 413 and "limit of 1000" in r.json()["error"]
        r = client.get(f"/sessions/{sid}/learn")
        assert r.status_code == 405 and r.headers["allow"] == "POST"
        r = client.post("/sessions/nosuchsession0000000000/learn", json={"reward": 1.0})
        assert r.status_code == 404 and "no session" in r.json()["error"]
        assert client.get(f"/sessions/{sid}").json()["step"] == 0
        # the answer is JSON with its length, as the other routes' are
        r = client.post(f"/sessions/{sid}/learn", json={"reward": 1.0})
        assert r.headers["content-type"] == "application/json"
        assert int(r.headers["content-length"]) == len(r.content)
        assert r.json()["step"] == 1
    finally:
        close_client(store, client)


def test_step_guard_refuses_a_retry(api):
    sid = create(api, model="meta", seed=9)["id"]
    assert learn(api, sid, reward=0.3, step=0)["step"] == 1
    r = api.post(f"/sessions/{sid}/learn", json={"reward": 0.3, "step": 0})
    assert r.status_code == 409 and "already applied" in r.json()["error"]
    assert api.get(f"/sessions/{sid}").json()["step"] == 1


def test_token_and_host_checks(state_dir):
    token = "t0k3n-abcdefghijklmnop"
    store, client = open_client(state_dir, token=token, allowed_hosts=["testserver"])
    try:
        assert client.get("/").status_code == 200  # the page itself is public
        assert client.get("/sessions").status_code == 401
        bad = {"Authorization": "Bearer " + token[:-1] + "x"}
        assert client.get("/sessions", headers=bad).status_code == 401
        good = {"Authorization": "Bearer " + token}
        assert client.get("/sessions", headers=good).status_code == 200
        r = client.post("/sessions", json={"model": "meta"}, headers=good)
        assert r.status_code == 201
        assert client.get("/sessions", headers={**good, "Host": "evil.example"}
                          ).status_code == 400
        with client.websocket_connect("/ws") as ws:
            ws.send_text(json.dumps({"token": "wrong"}))
            assert ws.receive_json()["type"] == "error"
        with client.websocket_connect("/ws") as ws:
            ws.send_text(json.dumps({"token": token}))
            assert ws.receive_json()["type"] == "sessions"
    finally:
        close_client(store, client)


@pytest.mark.parametrize("snapshot_every", [0, 1, 7, 1000])
def test_restart_continues_exactly(state_dir, snapshot_every):
    """Close the store (as a restart does) mid-session, reopen: the same decisions as one
    uninterrupted agent, whether the restart reads a snapshot, the log after it, or both."""
    rs = rewards(50, seed=8)
    ref = OnlineAgent("hybrid", preset="tcds-best", seed=21)
    ref.act()
    expected = [ref.learn(r) for r in rs]
    store, client = open_client(state_dir, snapshot_every=snapshot_every)
    sid = create(client, model="hybrid", preset="tcds-best", seed=21)["id"]
    got = [learn(client, sid, reward=r)["decision"] for r in rs[:23]]
    client.__exit__(None, None, None)
    store._lock.release()  # a crash: no shutdown snapshot, the lock released by the OS
    for s in store:
        s.close()
    store, client = open_client(state_dir, snapshot_every=snapshot_every)
    try:
        assert client.get(f"/sessions/{sid}").json()["step"] == 23
        # every learned value and the random streams' position, not only the decisions
        at23 = OnlineAgent("hybrid", preset="tcds-best", seed=21)
        at23.act()
        for r in rs[:23]:
            at23.learn(r)
        assert client.get(f"/sessions/{sid}/agent-state").json() == at23.state()
        got += [learn(client, sid, reward=r)["decision"] for r in rs[23:]]
        assert got == [{"action": d.action, "param": d.param} for d in expected]
        trials = client.get(f"/sessions/{sid}/trials").json()["trials"]
        assert [t["step"] for t in trials] == list(range(51))
        assert [t["reward"] for t in trials[1:]] == rs
    finally:
        close_client(store, client)


def test_restart_removes_a_snapshot_temporary_left_by_a_crash(state_dir):
    """A snapshot interrupted by ``kill -9`` leaves ``.agent.json.<pid>-<hex>.tmp``: the next
    start removes it (its writer is dead, it was never renamed), and keeps files not ours."""
    import subprocess

    store, client = open_client(state_dir)
    sid = create(client, model="meta", seed=3)["id"]
    learn(client, sid, reward=1.0)
    close_client(store, client)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    sdir = state_dir / "sessions" / sid
    crashed = sdir / f".agent.json.{dead.pid}-0badf00d.tmp"
    crashed.write_text('{"partial')
    alive = sdir / f".agent.json.{os.getpid()}-0badf00d.tmp"  # a live writer's: not stale
    alive.write_text("{}")
    foreign = sdir / "notes.txt.tmp"
    foreign.write_text("mine")
    store, client = open_client(state_dir)
    try:
        assert client.get(f"/sessions/{sid}").json()["step"] == 1
        assert not crashed.exists()
        assert alive.exists() and foreign.exists()
    finally:
        close_client(store, client)


def test_learn_is_answered_after_its_log_line_is_synced(api, monkeypatch):
    """The reply to a learn comes after the fdatasync of a log holding that step's line."""
    import engagerl.sessionlog as sessionlog

    sid = create(api, model="meta", seed=2)["id"]
    synced: list[bytes] = []
    real_sync = sessionlog._sync

    def spy(fd: int) -> None:
        real_sync(fd)
        synced.append(os.pread(fd, 1 << 20, 0))

    monkeypatch.setattr(sessionlog, "_sync", spy)
    for k in range(1, 4):
        out = learn(api, sid, reward=0.1 * k)
        assert synced, "answered without a sync"
        last = synced[-1].decode().splitlines()[-1].split(",")
        assert int(last[0]) == out["step"] == k and float(last[4]) == 0.1 * k
        synced.clear()


def test_restart_keeps_the_engagement_estimate(state_dir):
    """A head-pose session restarted mid-way: e-hat, rewards and decisions as if uninterrupted."""
    rng = np.random.default_rng(12)
    trials = [rng.normal(1.0, 2.5, 5).tolist() for _ in range(16)]
    est = EngagementEstimator.from_task(TaskConfig())
    ref = OnlineAgent("meta", preset="tcds-best", seed=3)
    ref.act()
    expected = []
    for y in trials:
        e_prev = est.e_hat
        e = est.update(y, 2.0)
        expected.append((e, ref.learn(float(task_reward(e, e_prev, 0.7, 0.0, 10.0)))))
    got = []
    for part in (trials[:7], trials[7:]):
        store, client = open_client(state_dir, snapshot_every=5)
        try:
            if not got:
                sid = create(client, model="meta", preset="tcds-best", seed=3)["id"]
            for y in part:
                out = learn(client, sid, yaws=y, target_yaw=2.0)
                got.append((out["e_hat"], out["decision"]))
        finally:
            client.__exit__(None, None, None)
            store._lock.release()  # a crash: no shutdown snapshot
            for s in store:
                s.close()
    assert got == [(e, {"action": d.action, "param": d.param}) for e, d in expected]


def test_session_log_replays_to_its_own_trace(api, state_dir, tmp_path):
    """engagerl replay --log of a served session's log recomputes the logged beta, sigma, m1."""
    import csv

    from engagerl.replay import replay_file

    sid = create(api, model="meta", preset="tcds-best", seed=8)["id"]
    for r in rewards(40):
        learn(api, sid, reward=r)
    log = state_dir / "sessions" / sid / "log.csv"
    params = api.get(f"/sessions/{sid}").json()["params"]
    replay_file("meta", params, log, tmp_path / "trace.csv")
    with open(tmp_path / "trace.csv") as fh:
        trace = list(csv.DictReader(fh))
    with open(log) as fh:
        logged = list(csv.DictReader(fh))
    assert len(trace) == len(logged) == 41
    for col in ("beta", "sigma", "meta"):
        assert [float(t[col]) for t in trace] == [float(x[col]) for x in logged], col


def test_one_server_per_state_dir(state_dir):
    from engagerl.errors import UsageError

    store = SessionStore(state_dir).open()
    try:
        with pytest.raises(UsageError, match="--state-dir .* is in use by pid"):
            SessionStore(state_dir).open()
    finally:
        store.close()
    SessionStore(state_dir).open().close()  # free again once the first has stopped


def test_edited_log_is_refused(state_dir):
    from engagerl.errors import UsageError

    store, client = open_client(state_dir, snapshot_every=0)
    sid = create(client, model="meta", preset="tcds-best", seed=1)["id"]
    for r in rewards(10):
        learn(client, sid, reward=r)
    close_client(store, client)
    log = state_dir / "sessions" / sid / "log.csv"
    (state_dir / "sessions" / sid / "agent.json").unlink()
    lines = log.read_text().splitlines(keepends=True)
    cells = lines[5].split(",")
    cells[4] = repr(float(cells[4]) + 0.5)  # the reward of step 4
    lines[5] = ",".join(cells)
    log.write_text("".join(lines))
    with pytest.raises(UsageError, match=f"{re.escape(str(log))} line 6: its chain digest "):
        SessionStore(state_dir).open()
    # without the chain cells (as a log written before them), the replay still catches it
    lines[1:] = [line.rpartition(",")[0] + ",\n" for line in lines[1:]]
    log.write_text("".join(lines))
    with pytest.raises(UsageError, match=f"{re.escape(str(log))} line 6: replaying step 4 "):
        SessionStore(state_dir).open()


def test_partial_last_line_is_dropped(state_dir):
    store, client = open_client(state_dir, snapshot_every=0)
    sid = create(client, model="meta", seed=1)["id"]
    for r in rewards(5):
        learn(client, sid, reward=r)
    close_client(store, client)
    log = state_dir / "sessions" / sid / "log.csv"
    with log.open("a") as fh:
        fh.write("6,17000,3,0.0,0.4")  # a crash in the middle of an append
    store, client = open_client(state_dir)
    try:
        assert client.get(f"/sessions/{sid}").json()["step"] == 5
        assert log.read_text().endswith("\n")
    finally:
        close_client(store, client)


def test_trials_older_than_memory_come_from_the_log(state_dir, monkeypatch):
    import engagerl.serve.sessions as sessions

    monkeypatch.setattr(sessions, "HISTORY", 10)
    store, client = open_client(state_dir)
    try:
        sid = create(client, model="meta", seed=4)["id"]
        rs = rewards(30)
        for r in rs:
            learn(client, sid, reward=r)
        assert len(store.get(sid).history) == 10
        every = client.get(f"/sessions/{sid}/trials").json()["trials"]
        assert [t["step"] for t in every] == list(range(31))
        assert [t["reward"] for t in every[1:]] == rs
        recent = client.get(f"/sessions/{sid}/trials?since=25").json()["trials"]
        assert recent == every[26:]
        page = client.get(f"/sessions/{sid}/trials?since=3&limit=5").json()["trials"]
        assert page == every[4:9]
        assert client.get(f"/sessions/{sid}/trials?limit=0").status_code == 422
    finally:
        close_client(store, client)


def test_websocket_feed(api):
    with api.websocket_connect("/ws") as ws:
        assert ws.receive_json() == {"type": "sessions", "sessions": []}
        out = create(api, model="meta", seed=1, label="P01")
        ev = ws.receive_json()
        assert ev["type"] == "session" and ev["event"] == "created" and ev["id"] == out["id"]
        assert ev["session"]["label"] == "P01"
        learn(api, out["id"], reward=0.5)
        ws.send_text(json.dumps({"subscribe": out["id"]}))
        hist = ws.receive_json()
        assert hist["type"] == "history" and [t["step"] for t in hist["trials"]] == [0, 1]
        got = learn(api, out["id"], reward=-0.25)
        ev = ws.receive_json()
        assert ev["type"] == "trial" and ev["id"] == out["id"]
        t = ev["trial"]
        assert t["step"] == 2 and t["reward"] == -0.25
        assert (t["action"], t["param"]) == (got["decision"]["action"], got["decision"]["param"])
        assert t["beta"] == got["beta"] and t["sigma"] == got["sigma"]
        api.delete(f"/sessions/{out['id']}")
        ev = ws.receive_json()
        assert ev["type"] == "session" and ev["event"] == "deleted"


def test_checkpoint_agent_state_and_delete(api, state_dir):
    sid = create(api, model="meta", preset="tcds-best", seed=6)["id"]
    for r in rewards(12):
        learn(api, sid, reward=r)
    r = api.post(f"/sessions/{sid}/checkpoint")
    assert r.status_code == 200 and r.json()["step"] == 12
    saved = OnlineAgent.load(state_dir / "sessions" / sid / "agent.json")
    remote = OnlineAgent.from_state(api.get(f"/sessions/{sid}/agent-state").json())
    assert saved.step == remote.step == 12
    d1, d2 = saved.learn(0.7), remote.learn(0.7)
    assert d1 == d2
    assert learn(api, sid, reward=0.7)["decision"] == {"action": d1.action, "param": d1.param}
    act = api.post(f"/sessions/{sid}/act").json()
    assert act == {"decision": {"action": d1.action, "param": d1.param}, "step": 13}
    assert api.delete(f"/sessions/{sid}").status_code == 200
    assert api.get(f"/sessions/{sid}").status_code == 404
    assert not (state_dir / "sessions" / sid).exists()


def test_dashboard_page_is_self_contained(api):
    page = api.get("/")
    assert page.status_code == 200 and "uPlot" in page.text
    # every script and style sheet comes from this server
    refs = re.findall(r'(?:src|href)="([^"]*)"', page.text)
    assert refs and all(r.startswith("static/") for r in refs), refs
    assert "@import" not in page.text and "fetch(\"http" not in page.text
    js = api.get("/static/uPlot.iife.min.js")
    assert js.status_code == 200 and "uPlot" in js.text
    assert api.get("/static/LICENSE-uPlot").status_code == 200


# -- the command line ------------------------------------------------------------------------
def run_cli(argv, capsys):
    from engagerl.cli import main

    rc = main(argv)
    return rc, capsys.readouterr().err


def test_cli_refuses_public_address_without_token(tmp_path, capsys):
    rc, err = run_cli(["serve", "--state-dir", str(tmp_path / "s"), "--host", "0.0.0.0"],
                      capsys)
    assert rc == 2 and "--token-file" in err and err.count("\n") == 1


@pytest.mark.parametrize(("text", "mode", "needle"), [
    ("short", 0o600, "at least 16"),
    ("a" * 20, 0o644, "chmod 600"),
    ("two tokens here!!!!!", 0o600, "without spaces"),
])
def test_cli_refuses_weak_token_files(tmp_path, capsys, text, mode, needle):
    f = tmp_path / "token"
    f.write_text(text)
    f.chmod(mode)
    assert stat.S_IMODE(f.stat().st_mode) == mode
    rc, err = run_cli(["serve", "--state-dir", str(tmp_path / "s"), "--host", "0.0.0.0",
                       "--token-file", str(f)], capsys)
    assert rc == 2 and needle in err and err.count("\n") == 1


def test_cli_without_the_extra(tmp_path, capsys, monkeypatch):
    for mod in [m for m in sys.modules if m == "starlette" or m.startswith("starlette.")]:
        monkeypatch.delitem(sys.modules, mod)
    monkeypatch.setitem(sys.modules, "starlette", None)  # import starlette -> ImportError
    rc, err = run_cli(["serve", "--state-dir", str(tmp_path / "s")], capsys)
    assert rc == 2 and "pip install 'engagerl[serve]'" in err and err.count("\n") == 1


def test_client_helpers_parse_errors():
    from engagerl.serve.client import ServerError

    e = ServerError(422, "reward: Input should be a finite number")
    assert e.status == 422 and "finite" in str(e)
    assert not math.isnan(0.0)
