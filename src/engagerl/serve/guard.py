"""Connection limits of ``engagerl serve``: receive deadlines and a cap on open connections.

uvicorn bounds only the idle time between two requests of a keep-alive connection
(``timeout_keep_alive``); a client that sends one byte every few seconds keeps a connection,
and its file descriptor, for as long as it likes, and ``limit_concurrency`` answers 503 only
once a request's headers are complete, so it never sees such a client. 3000 of them kept the
server's connections 40 s; 1100 under a 1024-file limit made every authorised request fail
(issue 26, item 1). Neither deadline can be an ASGI middleware, which is called only once the
headers are in: both live in the HTTP protocol, as a small layer over uvicorn's own
(:func:`protocol_class`).

* A request's headers must be complete within ``header_timeout`` seconds of the connection's
  opening or of the previous answer on it, and hold at most ``max_header_bytes``; its body must
  be complete within ``body_timeout`` seconds of its headers. Otherwise the server answers 408
  (431 for headers too large) and closes the connection.
* At most ``max_connections`` connections (HTTP and WebSocket) are open. One more closes the
  connection that has waited longest for a request's headers: a slow client, or an idle
  keep-alive connection, never one whose request is being answered; when none is waiting,
  the new connection is answered 503 and closed. A client that sends its request at once
  therefore always gets in, however many slow ones there are.
"""

from __future__ import annotations

import asyncio
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

HEADER_TIMEOUT = 10.0
"""default seconds for a request's headers to arrive (``--header-timeout``)"""
BODY_TIMEOUT = 10.0
"""default seconds for a request's body to arrive after its headers (``--body-timeout``)"""
MAX_CONNECTIONS = 1000
"""default most open connections (``--max-connections``)"""
OPEN_LOGS = 64
"""default most session logs holding a file descriptor at once (``--max-open-logs``): the
others are closed, least recently used first, and opened again by their next learn
(:class:`engagerl.sessionlog.LogPool`), so the server's open files do not grow with its
sessions"""
MAX_HEADER_BYTES = 16 * 1024
"""most bytes of a request line and headers (h11's default limit; httptools has none)"""


@dataclass(frozen=True)
class Limits:
    header_timeout: float = HEADER_TIMEOUT
    body_timeout: float = BODY_TIMEOUT
    max_connections: int = MAX_CONNECTIONS
    max_header_bytes: int = MAX_HEADER_BYTES


@dataclass
class Guard:
    """The state the connections of one server share."""

    limits: Limits
    waiting: OrderedDict[Any, None] = field(default_factory=OrderedDict)
    """connections waiting for a request's headers, the longest waiting first"""
    evicted: int = 0
    """connections closed to make room for a new one"""
    refused: int = 0
    """new connections refused (503) because none could be closed"""
    timed_out: int = 0
    """connections closed by a deadline (408)"""


def _reply(transport: asyncio.BaseTransport, status: bytes, text: str) -> None:
    body = text.encode("ascii")
    with_close = (b"HTTP/1.1 " + status + b"\r\ncontent-type: text/plain; charset=utf-8\r\n"
                  b"content-length: " + str(len(body)).encode() + b"\r\nconnection: close\r\n\r\n"
                  + body)
    if not transport.is_closing():
        transport.write(with_close)  # type: ignore[attr-defined]
        transport.close()


class _Deadlines:
    """Mixed in before uvicorn's HTTP protocol (httptools' or h11's); uses only what both
    have: ``transport``, ``connections``, ``cycle`` (its ``more_body``), ``loop`` and the
    protocol callbacks."""

    guard: Guard
    transport: Any
    connections: set[Any]
    cycle: Any
    loop: asyncio.AbstractEventLoop

    _timer: asyncio.TimerHandle | None = None
    _phase: str = "headers"  # "headers" (waiting for them), "body", "app" (being answered)
    _counted: Any = None  # the last request whose headers were seen complete
    _header_bytes: int = 0

    # -- phases --------------------------------------------------------------------------
    def _arm(self, phase: str, seconds: float) -> None:
        self._cancel()
        self._phase = phase
        self._timer = self.loop.call_later(seconds, self._expired, phase)

    def _cancel(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _wait_for_headers(self) -> None:
        self._header_bytes = 0
        self.guard.waiting.pop(self, None)
        self.guard.waiting[self] = None  # the newest waiter, last
        self._arm("headers", self.guard.limits.header_timeout)

    def _stop(self) -> None:
        self._cancel()
        self.guard.waiting.pop(self, None)
        self._phase = "app"

    def _progress(self) -> None:
        """After the parser has run: a request whose headers are new, or a body complete."""
        c = self.cycle
        if c is not None and c is not self._counted and not getattr(c, "response_complete",
                                                                    False):
            self._counted = c
            self.guard.waiting.pop(self, None)
            if c.more_body:
                self._arm("body", self.guard.limits.body_timeout)
            else:
                self._stop()
        elif self._phase == "body" and (c is None or not c.more_body):
            self._stop()

    def _expired(self, phase: str) -> None:
        self._timer = None
        self.guard.waiting.pop(self, None)
        self.guard.timed_out += 1
        if phase == "headers":
            what, limit, flag = "headers", self.guard.limits.header_timeout, "--header-timeout"
        else:
            what, limit, flag = "body", self.guard.limits.body_timeout, "--body-timeout"
        _reply(self.transport, b"408 Request Timeout",
               f"the request's {what} did not arrive within {limit:g} s ({flag})")

    # -- uvicorn's protocol callbacks -----------------------------------------------------
    def connection_made(self, transport: Any) -> None:
        super().connection_made(transport)  # type: ignore[misc]
        g = self.guard
        if len(self.connections) > g.limits.max_connections:
            oldest = next(iter(g.waiting), None)
            if oldest is None:
                g.refused += 1
                self.connections.discard(self)
                _reply(transport, b"503 Service Unavailable",
                       f"the server holds its maximum of {g.limits.max_connections} "
                       "connections (--max-connections); try again later")
                return
            g.evicted += 1
            oldest._stop()
            _reply(oldest.transport, b"408 Request Timeout",
                   "the request's headers were too slow: the connection was closed to "
                   "make room for a new one (--max-connections)")
        self._wait_for_headers()

    def data_received(self, data: bytes) -> None:
        if self._phase == "headers":
            self._header_bytes += len(data)
        super().data_received(data)  # type: ignore[misc]
        self._progress()
        if (self._phase == "headers" and self._header_bytes > self.guard.limits.max_header_bytes
                and not self.transport.is_closing()):
            self._stop()
            _reply(self.transport, b"431 Request Header Fields Too Large",
                   f"the request line and headers are over {self.guard.limits.max_header_bytes}"
                   " bytes")

    def on_response_complete(self) -> None:
        super().on_response_complete()  # type: ignore[misc]
        if self.transport.is_closing():
            self._stop()
            return
        before = self._counted
        self._progress()  # a pipelined request may have begun
        if self._counted is before:
            self._wait_for_headers()

    def handle_websocket_upgrade(self, *args: Any) -> None:
        self._stop()  # the WebSocket protocol takes the connection from here
        super().handle_websocket_upgrade(*args)  # type: ignore[misc]

    def connection_lost(self, exc: Exception | None) -> None:
        self._stop()
        super().connection_lost(exc)  # type: ignore[misc]


def protocol_class(limits: Limits) -> type[asyncio.Protocol]:
    """uvicorn's HTTP protocol (httptools' when installed, as uvicorn's ``auto`` picks) with
    the deadlines and the connection cap of ``limits``; give it as ``uvicorn.Config(http=...)``.
    """
    try:
        import httptools  # noqa: F401
        from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol as base
    except ImportError:
        from uvicorn.protocols.http.h11_impl import H11Protocol as base  # type: ignore[assignment]
    return type("GuardedHTTPProtocol", (_Deadlines, base), {"guard": Guard(limits)})
