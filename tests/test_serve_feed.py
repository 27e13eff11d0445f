"""The dashboard's feed cannot be turned into an amplifier (issue 26, item 9): against a real
server on loopback, a burst of subscribe messages draws replies at a bounded rate, while
another session's learns go on; one address cannot open more than FEEDS_PER_CLIENT feeds."""

from __future__ import annotations

import contextlib
import json
import threading
import time

import pytest

pytest.importorskip("starlette", reason="needs the 'serve' extra")
pytest.importorskip("uvicorn", reason="needs the 'serve' extra")
ws_client = pytest.importorskip("websockets.sync.client", reason="needs websockets")

from engagerl.serve.app import FEED_BYTES, FEEDS_PER_CLIENT  # noqa: E402
from engagerl.serve.sessions import HISTORY, SessionStore, resolve_config  # noqa: E402
from test_serve_faults import Server  # noqa: E402

WINDOW_S = 3.0


def full_history_session(state) -> str:
    import engagerl.sessionlog as sessionlog

    real, sessionlog._sync = sessionlog._sync, lambda fd: None  # to build it quickly
    try:
        with SessionStore(state) as store:
            s = store.create(resolve_config({"model": "meta", "preset": "tcds-best", "seed": 1}))
            with s.lock:
                for k in range(HISTORY):
                    s.learn(reward=0.001 * (k % 100))
            return s.id
    finally:
        sessionlog._sync = real


def connect(srv):
    return ws_client.connect(f"ws://127.0.0.1:{srv.port}/ws", open_timeout=10,
                             max_size=None)


def test_subscribes_draw_replies_at_a_bounded_rate_from_a_bounded_number_of_feeds(tmp_path):
    state = tmp_path / "state"
    sid = full_history_session(state)
    srv = Server(state)
    try:
        other = srv.call("POST", "/sessions", {"model": "meta", "seed": 2})[1]["id"]
        statuses: list[int] = []
        stop = threading.Event()

        def learns():
            while not stop.is_set():
                statuses.append(srv.call("POST", f"/sessions/{other}/learn",
                                         {"reward": 0.1})[0])
                time.sleep(0.02)

        with connect(srv) as ws:
            start = time.monotonic()
            received = len(ws.recv(timeout=10))  # the session list
            learner = threading.Thread(target=learns)
            learner.start()
            for _ in range(200):  # 8.6 KB of subscribes
                ws.send(json.dumps({"subscribe": sid}))
            histories = biggest = 0
            while time.monotonic() - start < WINDOW_S:
                try:
                    m = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                received += len(m)
                if m.startswith('{"type":"history"'):
                    histories += 1
                    biggest = max(biggest, len(m))
            elapsed = time.monotonic() - start
            stop.set()
            learner.join(10)
        rate, burst = FEED_BYTES
        assert histories >= 1 and biggest > 100_000  # a full history is a big reply
        # what the budget allows over the window, plus the reply that overdrew it
        assert received <= burst + rate * elapsed + biggest, (received, histories, elapsed)
        assert statuses and set(statuses) == {200}

        with contextlib.ExitStack() as feeds:
            for _ in range(FEEDS_PER_CLIENT):
                ws = feeds.enter_context(connect(srv))
                assert json.loads(ws.recv(timeout=10))["type"] == "sessions"
            with connect(srv) as extra:
                msg = json.loads(extra.recv(timeout=10))
                assert msg["type"] == "error" and "dashboards open already" in msg["error"]
        time.sleep(0.3)
        with connect(srv) as again:  # closed ones free their places
            assert json.loads(again.recv(timeout=10))["type"] == "sessions"
    finally:
        srv.stop()
