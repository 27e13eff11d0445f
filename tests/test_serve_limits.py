"""Clients that would take engagerl serve off the air, against the real server on loopback:
slow clients (a request's headers or body sent a byte at a time), too many connections, an
open-file limit too small. Each test bounds its sockets and its time."""

from __future__ import annotations

import contextlib
import resource
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("starlette", reason="needs the 'serve' extra")
pytest.importorskip("uvicorn", reason="needs the 'serve' extra")

from test_serve_faults import Server  # noqa: E402

TOKEN = "t" * 8 + "0123456789abcdef"


def token_file(tmp_path: Path) -> str:
    p = tmp_path / "token"
    p.write_text(TOKEN + "\n")
    p.chmod(0o600)
    return str(p)


def file_limit(n: int):
    """A preexec_fn: the server process may hold at most ``n`` open files."""
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_NOFILE, (n, n))
    return limit


def open_fds(pid: int) -> int:
    return len(list(Path(f"/proc/{pid}/fd").iterdir()))


def slow_request(port: int) -> socket.socket:
    """A connection whose request has begun but whose headers never end."""
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    s.sendall(b"POST /sessions HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")
    return s


def closed_by_server(s: socket.socket) -> bool:
    try:
        s.settimeout(0.0)
        data = s.recv(4096)
    except (BlockingIOError, InterruptedError):
        return False
    except OSError:
        return True
    return data == b"" or data.startswith(b"HTTP/1.1 408")


SLOW = 300
HEADER_TIMEOUT = 2.0


def test_slow_clients_cannot_keep_connections_or_starve_authorised_requests(tmp_path):
    """300 connections sending one header byte a second, under a 256-file limit: each is cut
    within --header-timeout (or sooner, to make room), the server never holds more than
    --max-connections, and 15 of 15 authorised requests succeed meanwhile, promptly."""
    srv = Server(tmp_path / "state", "--token-file", token_file(tmp_path),
                 "--max-sessions", "10", "--max-connections", "100",
                 "--header-timeout", str(HEADER_TIMEOUT), preexec_fn=file_limit(256))
    stop = threading.Event()
    try:
        status, out = srv.call("POST", "/sessions", {"model": "meta", "seed": 1}, token=TOKEN)
        assert status == 201, out
        sid = out["id"]
        base_fds = open_fds(srv.proc.pid)
        socks: list[socket.socket] = []
        opened: list[float] = []
        for _ in range(SLOW):
            socks.append(slow_request(srv.port))
            opened.append(time.monotonic())
        cut_at: dict[int, float] = {}
        peak = [0]

        def trickle() -> None:
            while not stop.is_set():
                for i, s in enumerate(socks):
                    if i in cut_at:
                        continue
                    if closed_by_server(s):
                        cut_at[i] = time.monotonic()
                        continue
                    try:
                        s.sendall(b"x")
                    except OSError:
                        cut_at[i] = time.monotonic()
                peak[0] = max(peak[0], open_fds(srv.proc.pid))
                stop.wait(1.0)

        t = threading.Thread(target=trickle)
        t.start()
        latencies = []
        for k in range(15):
            t0 = time.monotonic()
            status, out = srv.call("POST", f"/sessions/{sid}/learn",
                                   {"reward": 0.1, "step": k}, timeout=5, token=TOKEN)
            latencies.append(time.monotonic() - t0)
            assert status == 200, out
            time.sleep(0.2)
        deadline = time.monotonic() + HEADER_TIMEOUT + 3.0
        while len(cut_at) < SLOW and time.monotonic() < deadline:
            time.sleep(0.2)
        stop.set()
        t.join(10)
        assert len(cut_at) == SLOW, f"{SLOW - len(cut_at)} slow connections still open"
        held = [cut_at[i] - opened[i] for i in range(SLOW)]
        assert max(held) < HEADER_TIMEOUT + 1.5, max(held)
        assert peak[0] <= base_fds + 100 + 5, (peak[0], base_fds)
        assert max(latencies) < 2.0, latencies
        for s in socks:
            s.close()
        status, out = srv.call("GET", f"/sessions/{sid}", token=TOKEN)
        assert status == 200 and out["step"] == 15
    finally:
        stop.set()
        srv.kill()


def test_body_deadline_header_size_and_a_full_house(tmp_path):
    """A body that stops coming: 408 within --body-timeout; headers over 16 KiB: 431; with
    every connection busy (WebSockets being served, none waiting), a new one: 503 in one
    line; once one closes, the next request is served."""
    websockets = pytest.importorskip("websockets.sync.client")
    srv = Server(tmp_path / "state", "--max-connections", "3", "--body-timeout", "1",
                 "--header-timeout", "3")
    try:
        s = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
        s.sendall(b"POST /sessions HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: "
                  b"application/json\r\nContent-Length: 100\r\n\r\n{\"model\"")
        t0 = time.monotonic()
        reply = s.recv(4096)
        assert reply.startswith(b"HTTP/1.1 408"), reply
        assert b"body did not arrive within 1 s (--body-timeout)" in reply
        assert time.monotonic() - t0 < 2.5
        s.close()

        s = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
        s.sendall(b"GET /sessions HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                  + b"X-Big: " + b"a" * 20000 + b"\r\n")
        reply = s.recv(4096)
        assert reply.startswith(b"HTTP/1.1 431"), reply
        s.close()

        url = srv.url.replace("http://", "ws://") + "/ws"
        with contextlib.ExitStack() as stack:
            feeds = [stack.enter_context(websockets.connect(url, open_timeout=5))
                     for _ in range(3)]
            for f in feeds:
                assert f.recv(timeout=5)  # the sessions list: each is served
            s = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
            reply = s.recv(4096)
            assert reply.startswith(b"HTTP/1.1 503"), reply
            assert b"maximum of 3 connections (--max-connections)" in reply
            s.close()
            feeds[0].close()
            time.sleep(0.3)
            assert srv.call("GET", "/sessions")[0] == 200
    finally:
        srv.kill()


@pytest.mark.parametrize(("argv", "needle"), [
    (["--header-timeout", "0"], "--header-timeout must lie in (0, 3600] seconds"),
    (["--body-timeout", "nan"], "--body-timeout must lie in (0, 3600] seconds"),
    (["--keep-alive", "0"], "--keep-alive must lie in (0, 3600] seconds"),
    (["--max-connections", "0"], "--max-connections must lie in 1..1000000"),
])
def test_limit_options_checked(tmp_path, capsys, argv, needle):
    from engagerl.cli import main

    rc = main(["serve", "--state-dir", str(tmp_path / "s"), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and err.count("\n") == 1


def serve_under(tmp_path: Path, soft: int, hard: int, *args: str) -> subprocess.Popen:
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
    return subprocess.Popen(
        [sys.executable, "-m", "engagerl.cli", "serve", "--state-dir", str(tmp_path / "s"),
         "--port", "0", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=limit)


def test_file_budget_checked_at_start(tmp_path):
    """Under a 256-file hard limit the defaults (1000 connections, 64 open logs) are refused
    in one line; limits that fit start, whatever --max-sessions (the sessions' logs are
    pooled, not one open file each); a soft limit below what is needed is raised."""
    p = serve_under(tmp_path, 256, 256)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 2, err
    assert err.count("\n") == 1 and "open-file limit (256, RLIMIT_NOFILE) cannot hold " \
        "--max-connections 1000 + --max-open-logs 64 + 64 for the server" in err
    assert "ulimit -n 1128" in err
    for soft, hard, args, want in [(256, 256, ("--max-sessions", "100000",
                                               "--max-connections", "100"), 256),
                                   (256, 4096, (), 1128),
                                   (256, 4096, ("--max-open-logs", "500"), 1564)]:
        p = serve_under(tmp_path, soft, hard, *args)
        try:
            assert p.stdout is not None
            line = p.stdout.readline()
            assert "listening on" in line, p.stderr.read() if p.stderr else line
            limits = Path(f"/proc/{p.pid}/limits").read_text()
            assert f"Max open files            {want}" in limits
        finally:
            p.kill()
            p.communicate(timeout=30)


MANY = 400
STEPS = 3


@pytest.mark.slow  # about 45 s: 400 sessions over HTTP, a kill -9 and a restart
def test_more_sessions_than_the_file_limit_learn_and_restart_intact(tmp_path):
    """400 sessions under a 256-file limit, each created and learning 3 steps through HTTP
    on loopback (4 clients at once): every learn answered 200, the server's descriptors far
    below the limit; after a kill -9 the server starts again under the same limit (every
    log's chain checked), each session at step 3, and each log holds exactly the rewards
    acknowledged."""
    from concurrent.futures import ThreadPoolExecutor

    from engagerl.sessionlog import SessionLog, read_session_log

    state = tmp_path / "state"
    args = ("--max-sessions", "500", "--max-connections", "100", "--snapshot-every", "0")
    srv = Server(state, *args, preexec_fn=file_limit(256))
    acked: dict[str, list[float]] = {}
    peak = [0]

    def session(i: int) -> tuple[str, list[float]]:
        status, out = srv.call("POST", "/sessions", {"model": "meta", "seed": i}, timeout=30)
        assert status == 201, out
        sid, rewards = out["id"], []
        for k in range(STEPS):
            r = round(0.01 * (i % 100) - 0.3 * k, 6)
            status, out = srv.call("POST", f"/sessions/{sid}/learn",
                                   {"reward": r, "step": k}, timeout=30)
            assert status == 200, out
            rewards.append(r)
        if i % 20 == 0:
            peak[0] = max(peak[0], open_fds(srv.proc.pid))
        return sid, rewards

    t0 = time.monotonic()
    try:
        with ThreadPoolExecutor(4) as pool:
            for sid, rewards in pool.map(session, range(MANY)):
                acked[sid] = rewards
        assert time.monotonic() - t0 < 240
        assert len(acked) == MANY
        assert peak[0] < 64 + 100, peak[0]  # the open logs, not one per session
    finally:
        srv.kill()
    srv = Server(state, *args, preexec_fn=file_limit(256))
    try:
        status, out = srv.call("GET", "/sessions")
        assert status == 200 and len(out["sessions"]) == MANY, out
        assert {s["id"]: s["step"] for s in out["sessions"]} == dict.fromkeys(acked, STEPS)
        sid = next(iter(acked))  # and it learns on after the restart
        status, out = srv.call("POST", f"/sessions/{sid}/learn", {"reward": 0.5, "step": 3})
        assert status == 200, out
        acked[sid].append(0.5)
    finally:
        srv.kill()
    for sid, rewards in acked.items():
        log_path = state / "sessions" / sid / "log.csv"
        log = SessionLog(log_path, chain_seed=sid)  # checks every line's chain
        assert log.rows == len(rewards) + 1 and log.recovered_bytes == 0
        log.close()
        assert [float(r["reward"]) for r in read_session_log(log_path)[1:]] == rewards
