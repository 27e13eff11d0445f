"""engagerl serve bound to other loopback addresses than 127.0.0.1 (::1, 127.0.0.2): the real
server answers the requests that name it, and still refuses a Host that is not this machine."""

from __future__ import annotations

import json
import socket

import pytest

pytest.importorskip("starlette", reason="needs the 'serve' extra")
pytest.importorskip("uvicorn", reason="needs the 'serve' extra")

from test_serve_faults import Server  # noqa: E402


def has_ipv6_loopback() -> bool:
    try:
        with socket.socket(socket.AF_INET6) as s:
            s.bind(("::1", 0))
        return True
    except OSError:
        return False


def raw_get(host: str, port: int, host_header: str) -> tuple[int, bytes]:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family) as s:
        s.settimeout(5)
        s.connect((host, port))
        s.sendall(f"GET /sessions HTTP/1.1\r\nHost: {host_header}\r\nConnection: close\r\n\r\n"
                  .encode())
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head.split()[1]), body


@pytest.mark.parametrize("host", ["::1", "127.0.0.2"])
def test_any_loopback_address_serves(tmp_path, host):
    if host == "::1" and not has_ipv6_loopback():
        pytest.skip("no IPv6 loopback on this machine")
    srv = Server(tmp_path / "state", host=host)
    try:
        shown = f"[{host}]" if ":" in host else host
        assert srv.url.startswith(f"http://{shown}:")
        status, out = srv.call("POST", "/sessions", {"model": "meta", "seed": 3})  # urllib
        assert status == 201, out
        status, out = srv.call("POST", f"/sessions/{out['id']}/learn", {"reward": 0.5})
        assert status == 200 and out["step"] == 1
        for name in (f"{shown}:{srv.port}", shown, f"localhost:{srv.port}",
                     f"127.0.0.1:{srv.port}", f"[::1]:{srv.port}"):
            status, body = raw_get(host, srv.port, name)
            assert status == 200, (name, body)
            assert len(json.loads(body)["sessions"]) == 1
        for name in ("evil.example", f"evil.example:{srv.port}", "[::1", "10.0.0.1",
                     "127.0.0.1.evil.example"):
            status, body = raw_get(host, srv.port, name)
            assert status == 400, (name, body)
            assert "does not name this machine" in json.loads(body)["error"]
        ws = pytest.importorskip("websockets.sync.client")
        url = srv.url.replace("http://", "ws://") + "/ws"
        with ws.connect(url, origin=f"http://{shown}:{srv.port}", open_timeout=5) as feed:
            assert json.loads(feed.recv(timeout=5))["type"] == "sessions"
        from websockets.exceptions import InvalidStatus

        with pytest.raises(InvalidStatus, match="403"):  # refused before the handshake
            ws.connect(url, origin="http://evil.example", open_timeout=5)
    finally:
        srv.kill()
