"""engagerl.serve.client as a robot program needs it, for real on loopback: a learn whose
reply is lost (a proxy that drops the connection after forwarding the request; the server
killed with SIGKILL once the request is sent, then started again) is retried and learned
exactly once; no server, or a silent one, ends in ConnectionFailed within its bounds."""

from __future__ import annotations

import contextlib
import socket
import threading
import time

import numpy as np
import pytest

pytest.importorskip("starlette", reason="needs the 'serve' extra")
pytest.importorskip("uvicorn", reason="needs the 'serve' extra")

from engagerl.agent import OnlineAgent  # noqa: E402
from engagerl.serve.client import Client, ConnectionFailed, ServerError  # noqa: E402
from test_serve_faults import Server  # noqa: E402


def _read_request(conn: socket.socket) -> bytes:
    """One HTTP request (headers, then Content-Length bytes of body)."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = conn.recv(65536)
        if not chunk:
            return data
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    length = 0
    for line in head.split(b"\r\n")[1:]:
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"content-length":
            length = int(value)
    while len(body) < length:
        chunk = conn.recv(65536)
        if not chunk:
            break
        body += chunk
    return head + b"\r\n\r\n" + body


class Proxy:
    """A loopback TCP proxy in front of the server, one request per connection (urllib
    sends ``Connection: close``). ``fault(request_line)`` picks what happens to each:
    None forwards it, ``"drop-before"`` closes the connection without forwarding,
    ``"drop-after"`` forwards it, reads the server's whole reply and closes the connection
    without passing it on, ``"kill"`` forwards it and calls :attr:`on_kill` (which kills
    the server) before closing."""

    def __init__(self, upstream_port: int) -> None:
        self.upstream = upstream_port
        self.fault = lambda line: None
        self.on_kill = lambda: None
        self.seen: list[tuple[str, str | None]] = []
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(64)
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}"
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            threading.Thread(target=self._one, args=(conn,), daemon=True).start()

    def _one(self, conn: socket.socket) -> None:
        with conn:
            request = _read_request(conn)
            line = request.split(b"\r\n", 1)[0].decode("latin-1")
            fault = self.fault(line)
            self.seen.append((line, fault))
            if fault == "drop-before" or not request:
                return
            try:
                up = socket.create_connection(("127.0.0.1", self.upstream), timeout=10)
            except OSError:
                return  # the server is down: the client sees the connection closed
            with up:
                up.sendall(request)
                if fault == "kill":
                    self.on_kill()
                    return
                reply = b""
                with contextlib.suppress(OSError):
                    while True:
                        chunk = up.recv(65536)
                        if not chunk:
                            break
                        reply += chunk
            if fault != "drop-after":
                with contextlib.suppress(OSError):
                    conn.sendall(reply)

    def close(self) -> None:
        self.sock.close()


def once(kind: str, method: str = "POST", route: str = "/learn"):
    """A fault for the first request of this method whose path ends with ``route``."""
    fired = []

    def fault(line: str) -> str | None:
        verb, path = line.split()[:2]
        if not fired and verb == method and path.endswith(route):
            fired.append(line)
            return kind
        return None
    return fault


REWARDS = [float(r) for r in np.random.default_rng(25).normal(0.0, 0.6, 12)]


def reference(seed: int, n: int) -> list[dict]:
    agent = OnlineAgent("meta", preset="tcds-best", seed=seed)
    ds = [agent.act()] + [agent.learn(r) for r in REWARDS[:n]]
    return [{"action": d.action, "param": d.param} for d in ds]


def logged_steps(server: Server, sid: str) -> list[int]:
    status, out = server.call("GET", f"/sessions/{sid}/trials")
    assert status == 200
    return [t["step"] for t in out["trials"]]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = Server(tmp_path_factory.mktemp("retry") / "state")
    yield srv
    srv.stop()


@pytest.mark.parametrize("kind", ["drop-after", "drop-before"])
def test_learn_whose_reply_is_lost_is_learned_once(server, kind):
    proxy = Proxy(server.port)
    try:
        c = Client(proxy.url, retries=4, backoff=0.02, timeout=5)
        s = c.create(model="meta", preset="tcds-best", seed=31)
        ref = reference(31, len(REWARDS))
        for k in range(4):
            assert s.learn(REWARDS[k]) == ref[k + 1]
        proxy.fault = once(kind)
        assert s.learn(REWARDS[4]) == ref[5]  # the lost reply: the server's decision
        assert [f for _, f in proxy.seen].count(kind) == 1
        assert s.step == 5 and server.call("GET", f"/sessions/{s.id}")[1]["step"] == 5
        assert logged_steps(server, s.id) == list(range(6))  # each step once, in order
        for k in range(5, 8):  # and it goes on as the uninterrupted agent
            assert s.learn(REWARDS[k]) == ref[k + 1]
        assert logged_steps(server, s.id) == list(range(9))
        if kind == "drop-after":  # the retry found it learned: it never sent it again
            learns = [line for line, _ in proxy.seen if line.split()[1].endswith("/learn")]
            assert len(learns) == 8
    finally:
        proxy.close()


def test_learn_across_a_server_killed_after_the_request_was_sent(tmp_path):
    """SIGKILL between the learn's send and its reply, the server started again on its
    state directory while the client backs off: the trial is learned exactly once."""
    state = tmp_path / "state"
    servers = [Server(state)]
    proxy = Proxy(servers[0].port)
    restarted = threading.Event()

    def kill_and_restart() -> None:
        servers[0].kill()

        def start() -> None:
            servers.append(Server(state))
            proxy.upstream = servers[-1].port
            restarted.set()
        threading.Thread(target=start, daemon=True).start()

    proxy.on_kill = kill_and_restart
    try:
        c = Client(proxy.url, retries=12, backoff=0.05, max_backoff=1.0, timeout=5)
        s = c.create(model="meta", preset="tcds-best", seed=32)
        ref = reference(32, len(REWARDS))
        for k in range(3):
            assert s.learn(REWARDS[k]) == ref[k + 1]
        proxy.fault = once("kill")
        t0 = time.monotonic()
        assert s.learn(REWARDS[3]) == ref[4]
        assert restarted.is_set() and time.monotonic() - t0 < 60
        assert s.step == 4
        assert logged_steps(servers[-1], s.id) == list(range(5))
        assert s.learn(REWARDS[4]) == ref[5]
        assert logged_steps(servers[-1], s.id) == list(range(6))
    finally:
        proxy.close()
        servers[-1].stop()


def test_no_server_is_connection_failed_in_bounded_time():
    with socket.socket() as probe:  # a port nothing listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    c = Client(f"http://127.0.0.1:{port}", retries=3, backoff=0.01)
    t0 = time.monotonic()
    with pytest.raises(ConnectionFailed) as e:
        c.sessions()
    assert time.monotonic() - t0 < 5
    assert isinstance(e.value, ServerError) and e.value.status == 0
    assert e.value.sent is False and "after 4 tries" in e.value.message
    with pytest.raises(ConnectionFailed):  # a create that never arrived is retried, then fails
        c.create(model="meta")


def test_silent_server_times_out_into_connection_failed():
    """A server that accepts and never answers: each try ends after the timeout."""
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(16)
        c = Client(f"http://127.0.0.1:{silent.getsockname()[1]}", timeout=0.3, retries=1,
                   backoff=0.01)
        t0 = time.monotonic()
        with pytest.raises(ConnectionFailed) as e:
            c.sessions()
        assert 0.5 < time.monotonic() - t0 < 5
        assert e.value.sent is True and "timed out" in e.value.message
