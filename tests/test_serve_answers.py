"""What engagerl serve answers (issue 26, item 10): a DELETE during learns makes them 404 (not
422), no answer names an absolute path of the server (422, 507, 500), a key given twice in a
body is 422 naming it. On the real store, and the DELETE race on a real server on loopback."""

from __future__ import annotations

import threading
import warnings

import pytest

pytest.importorskip("starlette", reason="needs the 'serve' extra")
pytest.importorskip("httpx", reason="needs the 'serve' extra (the test client uses httpx)")

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message="Using `httpx`")
    from starlette.testclient import TestClient  # noqa: E402

from engagerl.errors import UsageError  # noqa: E402
from engagerl.serve.app import LearnBody, create_app, error_status, learn_reply  # noqa: E402
from engagerl.serve.sessions import SessionNotFound, SessionStore  # noqa: E402

JSON = {"Content-Type": "application/json"}


@pytest.fixture
def served(tmp_path):
    store = SessionStore(tmp_path / "state").open()
    client = TestClient(create_app(store), raise_server_exceptions=False)
    client.__enter__()
    yield store, client
    client.__exit__(None, None, None)
    store.close()


def no_path(text, store):
    root = str(store.root.resolve())
    assert root not in text and str(store.root) not in text, text
    assert str(store.root.resolve().parents[1]) not in text, text


def test_a_learn_that_found_the_session_before_its_delete_is_404(served):
    store, client = served
    sid = client.post("/sessions", json={"model": "meta", "seed": 1}).json()["id"]
    s = store.get(sid)  # what a learn in flight holds
    store.delete(sid)
    with pytest.raises(SessionNotFound) as info:
        learn_reply(s, LearnBody(reward=0.5))
    assert error_status(info.value)[0] == 404
    with pytest.raises(SessionNotFound):  # and a second DELETE that found it too
        store.delete(sid)
    assert client.delete(f"/sessions/{sid}").status_code == 404


def test_no_answer_names_a_server_path(served, monkeypatch):
    import engagerl.sessionlog as sessionlog
    from engagerl.serve.sessions import Session

    store, client = served
    sid = client.post("/sessions", json={"model": "meta", "seed": 1}).json()["id"]
    real_write = sessionlog.os.write
    monkeypatch.setattr(sessionlog.os, "write", lambda fd, data: real_write(fd, data[:5]))
    r = client.post(f"/sessions/{sid}/learn", json={"reward": 0.5})  # a short write
    monkeypatch.undo()
    assert r.status_code == 507, r.text
    no_path(r.text, store)
    path = store.get(sid).log_path

    def odd(self, **kw):
        raise UsageError(f"{path} line 3: odd")

    monkeypatch.setattr(Session, "learn", odd)
    r = client.post(f"/sessions/{sid}/learn", json={"reward": 0.5})
    assert r.status_code == 422 and "STATE_DIR" in r.json()["error"], r.text
    no_path(r.text, store)

    def bug(self, **kw):
        raise RuntimeError(f"cannot read {path}")

    monkeypatch.setattr(Session, "learn", bug)
    r = client.post(f"/sessions/{sid}/learn", json={"reward": 0.5})
    assert r.status_code == 500
    no_path(r.text, store)
    monkeypatch.undo()
    assert client.get(f"/sessions/{sid}").json()["step"] == 0


@pytest.mark.parametrize(("path", "body", "key"), [
    ("learn", b'{"reward": 0.1, "reward": 0.9}', "reward"),
    ("learn", b'{"step": 0, "reward": 0.1, "step": 0}', "step"),
    ("create", b'{"model": "meta", "params": {"gamma": 0.5, "gamma": 0.9}}', "gamma"),
    ("create", b'{"model": "meta", "seed": 1, "seed": 2}', "seed"),
])
def test_a_key_given_twice_is_422_naming_it(served, path, body, key):
    store, client = served
    sid = client.post("/sessions", json={"model": "meta", "seed": 1}).json()["id"]
    url = f"/sessions/{sid}/learn" if path == "learn" else "/sessions"
    r = client.post(url, content=body, headers=JSON)
    assert r.status_code == 422, r.text
    assert f"the key {key!r} appears twice" in r.json()["error"]
    assert client.get(f"/sessions/{sid}").json()["step"] == 0
    assert len(client.get("/sessions").json()["sessions"]) == 1


def test_delete_during_learns_on_a_real_server(tmp_path):
    pytest.importorskip("uvicorn", reason="needs the 'serve' extra")
    from test_serve_faults import Server

    srv = Server(tmp_path / "state")
    try:
        statuses: list[int] = []
        for _ in range(3):
            status, out = srv.call("POST", "/sessions", {"model": "meta", "seed": 2})
            sid = out["id"]
            stop = threading.Event()

            def drive(sid=sid, stop=stop):
                for k in range(300):
                    status, out = srv.call("POST", f"/sessions/{sid}/learn",
                                           {"reward": 0.01 * k})
                    statuses.append(status)
                    assert "/" not in out.get("error", ""), out
                    if status != 200 or stop.is_set():
                        return

            threads = [threading.Thread(target=drive) for _ in range(4)]
            for t in threads:
                t.start()
            threading.Event().wait(0.3)
            assert srv.call("DELETE", f"/sessions/{sid}")[0] == 200
            stop.set()
            for t in threads:
                t.join(30)
            assert srv.call("DELETE", f"/sessions/{sid}")[0] == 404
        assert set(statuses) <= {200, 404}, sorted(set(statuses))
        assert 404 in statuses
    finally:
        srv.stop()
