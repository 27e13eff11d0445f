"""A served session whose numbers would stop being finite: the learn is refused before it is
logged, the session is stopped (durably), and every other route and session keep working;
the reward averages' time constants at the edge where they stay finite."""

from __future__ import annotations

import json

import pytest

from engagerl.agent import OnlineAgent
from engagerl.kernels import layout

pytest.importorskip("starlette", reason="needs the 'serve' extra")

from engagerl.serve import sessions  # noqa: E402
from test_serve import close_client, create, learn, open_client  # noqa: E402


def strict(text: str):
    """JSON as a browser's JSON.parse reads it: NaN and Infinity refused."""
    def refuse(name: str):
        raise ValueError(f"non-standard JSON constant {name}")
    return json.loads(text, parse_constant=refuse)


def adversarial_run(model: str, params: dict, steps: int) -> int | None:
    """Rewards in [-1, 1] chosen each step against the reward average the time constant
    drives (its sign flipped, which grows it fastest); the step at which the agent's numbers
    stop being finite, or None."""
    agent = OnlineAgent(model, params)
    agent.act()
    cell = layout.C_R_SHORT if "tau1" in params else layout.C_R_LONG
    for t in range(1, steps + 1):
        agent.learn(-1.0 if agent._sc[cell] > 0 else 1.0)
        if agent.nonfinite() is not None:
            return t
    return None


@pytest.mark.parametrize(("model", "params"), [
    ("meta", {"tau1": 0.5}), ("meta-2", {"tau1": 0.5}), ("hybrid", {"tau1": 0.5}),
    ("meta", {"tau2": 0.5}), ("meta-2", {"tau2": 0.5}), ("meta", {"tau1": 0.5, "tau2": 0.5}),
])
def test_reward_averages_stay_finite_at_the_served_floor(model, params):
    """At the floor the server admits (0.5), 20 000 adversarial rewards keep every number
    finite; just below it they do not (why the floor is there)."""
    assert all(sessions.STABLE_FROM[k] == 0.5 for k in params)
    assert adversarial_run(model, params, 20_000) is None
    below = {k: 0.45 for k in params}
    assert adversarial_run(model, below, 20_000) is not None


def test_a_diverging_time_constant_is_refused_at_create(state_dir):
    store, api = open_client(state_dir)
    try:
        r = api.post("/sessions", json={"model": "meta", "params": {"tau1": 0.4}})
        assert r.status_code == 422
        assert "tau1=0.4: a served session needs tau1 >= 0.5" in r.json()["error"]
        assert api.get("/sessions").json()["sessions"] == []
    finally:
        close_client(store, api)


@pytest.fixture
def state_dir(tmp_path):
    return tmp_path / "state"


def drive_to_divergence(api, sid: str, limit: int = 2000) -> tuple[int, dict, object]:
    """Alternating rewards of +-1 until a learn is refused: (steps acknowledged, the last
    acknowledged decision, the refusal)."""
    last = api.get(f"/sessions/{sid}").json()["decision"]
    for k in range(limit):
        r = api.post(f"/sessions/{sid}/learn", json={"reward": 1.0 if k % 2 else -1.0})
        if r.status_code != 200:
            return k, last, r
        last = r.json()["decision"]
    raise AssertionError("the session never diverged")


def test_a_diverging_learn_is_refused_and_the_session_stopped(state_dir, monkeypatch):
    monkeypatch.setattr(sessions, "STABLE_FROM", {})  # as before the floor: tau1 = 0.1 admitted
    store, api = open_client(state_dir)
    try:
        bad = create(api, model="meta", params={"tau1": 0.1}, seed=1)["id"]
        good = create(api, model="meta", preset="tcds-best", seed=2)["id"]
        steps, last, refusal = drive_to_divergence(api, bad)
        assert refusal.status_code == 422
        msg = refusal.json()["error"]
        assert f"of step {steps + 1} makes the agent's" in msg and "tau1=0.1" in msg
        assert "not learned and the session is stopped" in msg and "\n" not in msg
        log = state_dir / "sessions" / bad / "log.csv"
        assert len(log.read_text().splitlines()) == steps + 2  # header, row 0, each step
        # nothing of the refused step: the session is at its last acknowledged step
        st = strict(api.get(f"/sessions/{bad}").text)
        assert st["step"] == steps and st["decision"] == last
        assert st["stopped"]["step"] == steps + 1
        r = api.post(f"/sessions/{bad}/learn", json={"reward": 0.0})
        assert r.status_code == 409 and "stopped at step" in r.json()["error"]
        # every other route and session keep working, in strict JSON
        listed = strict(api.get("/sessions").text)["sessions"]
        assert {s["id"]: s["stopped"] is not None for s in listed} == {bad: True, good: False}
        assert api.get(f"/sessions/{bad}/trials").status_code == 200
        assert api.get(f"/sessions/{bad}/agent-state").status_code == 200
        assert api.post(f"/sessions/{bad}/act").json()["decision"] == last
        assert learn(api, good, reward=0.3)["step"] == 1
        with api.websocket_connect("/ws") as ws:
            assert strict(ws.receive_text())["type"] == "sessions"
            ws.send_text(json.dumps({"subscribe": bad}))
            history = strict(ws.receive_text())
            assert history["type"] == "history" and len(history["trials"]) == steps + 1
    finally:
        close_client(store, api)
    store, api = open_client(state_dir)  # the mark survives a restart
    try:
        st = strict(api.get(f"/sessions/{bad}").text)
        assert st["step"] == steps and st["stopped"]["step"] == steps + 1
        assert api.post(f"/sessions/{bad}/learn", json={"reward": 0.0}).status_code == 409
        assert learn(api, good, reward=0.3)["step"] == 2
        assert api.delete(f"/sessions/{bad}").status_code == 200
    finally:
        close_client(store, api)


def test_non_finite_steps_logged_by_an_older_server_load_stopped(state_dir, monkeypatch):
    """A log that already holds the non-finite steps (written before the check): the server
    starts, marks the session stopped and answers strict JSON everywhere."""
    monkeypatch.setattr(sessions, "STABLE_FROM", {})
    store, api = open_client(state_dir)
    try:
        sid = create(api, model="meta", params={"tau1": 0.1}, seed=1)["id"]
        s = store.get(sid)
        with monkeypatch.context() as m:
            m.setattr(OnlineAgent, "nonfinite", lambda self: None)  # the code before
            with s.lock:
                for k in range(600):
                    s.learn(reward=1.0 if k % 2 else -1.0)
        assert "nan" in (state_dir / "sessions" / sid / "log.csv").read_text()
    finally:
        api.__exit__(None, None, None)
        store.close()
    store, api = open_client(state_dir)
    try:
        st = strict(api.get(f"/sessions/{sid}").text)
        assert st["stopped"]["step"] == 600 and "logged steps make" in st["stopped"]["reason"]
        assert strict(api.get("/sessions").text)["sessions"][0]["sigma"] is None
        assert api.post(f"/sessions/{sid}/learn", json={"reward": 0.0}).status_code == 409
        strict(api.get(f"/sessions/{sid}/trials").text)
    finally:
        close_client(store, api)
