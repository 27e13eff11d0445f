"""Reads of a session never hold up the others, and read only what they answer (issue 26,
item 5): on the real store, through the app."""

from __future__ import annotations

import threading
import time
import warnings

import pytest

pytest.importorskip("starlette", reason="needs the 'serve' extra")
pytest.importorskip("httpx", reason="needs the 'serve' extra (the test client uses httpx)")

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message="Using `httpx`")
    from starlette.testclient import TestClient  # noqa: E402

import engagerl.serve.sessions as sessions  # noqa: E402
from engagerl.serve.app import create_app  # noqa: E402
from engagerl.serve.sessions import SessionStore  # noqa: E402


def served(state):
    store = SessionStore(state).open()
    client = TestClient(create_app(store))
    client.__enter__()
    return store, client


def test_a_read_waiting_for_a_sessions_lock_holds_up_no_other_session(tmp_path):
    store, client = served(tmp_path / "state")
    try:
        a = client.post("/sessions", json={"model": "meta", "seed": 1}).json()["id"]
        b = client.post("/sessions", json={"model": "meta", "seed": 2}).json()["id"]
        s = store.get(a)
        answers = {}
        s.lock.acquire()  # as a learn waiting on its fsync, a checkpoint writing its snapshot
        release = threading.Timer(1.5, s.lock.release)
        release.start()
        reads = [threading.Thread(target=lambda p=p: answers.setdefault(
            p, client.get(f"/sessions/{a}{p}").status_code)) for p in ("", "/agent-state")]
        for t in reads:
            t.start()
        time.sleep(0.2)  # the reads of a are waiting for its lock
        t0 = time.monotonic()
        assert client.post(f"/sessions/{b}/learn", json={"reward": 0.5}).status_code == 200
        assert client.get(f"/sessions/{b}").status_code == 200
        took = time.monotonic() - t0
        release.join()
        for t in reads:
            t.join(10)
        assert took < 0.3, took  # before: blocked until the lock was released
        assert answers == {"": 200, "/agent-state": 200}
    finally:
        client.__exit__(None, None, None)
        store.close()


def test_trials_page_back_from_the_end_and_the_restart_parses_only_the_tail(tmp_path,
                                                                          monkeypatch):
    monkeypatch.setattr(sessions, "HISTORY", 10)
    state = tmp_path / "state"
    store, client = served(state)
    try:
        sid = client.post("/sessions", json={"model": "meta", "seed": 4}).json()["id"]
        s = store.get(sid)
        with s.lock:
            for k in range(300):
                s.learn(reward=0.01 * (k % 7))
        def page(q):
            r = client.get(f"/sessions/{sid}/trials?{q}")
            assert r.status_code == 200, r.text
            return r.json()["trials"]

        every = page("since=-1&limit=5000")  # older than the 10 in memory: from the log
        assert [t["step"] for t in every] == list(range(301))

        assert page("limit=50") == every[-50:]
        assert page("before=120&limit=30") == every[90:120]
        assert page("before=5&limit=30") == every[:5]
        assert page("since=100&limit=7") == every[101:108]
        assert page("") == every
        for bad in ("since=1&before=9", "befor=3", "before=x"):
            assert client.get(f"/sessions/{sid}/trials?{bad}").status_code == 422
        client.post(f"/sessions/{sid}/checkpoint")
    finally:
        client.__exit__(None, None, None)
        store.close()
    parsed = []
    real_of = sessions.Trial.of.__func__
    monkeypatch.setattr(sessions.Trial, "of", classmethod(
        lambda cls, row: parsed.append(row["step"]) or real_of(cls, row)))
    with SessionStore(state) as again:
        assert again.get(sid).step == 300
    assert len(parsed) <= 2 * 10 + 2, len(parsed)  # the snapshot's row, the last HISTORY
