"""A small client of ``engagerl serve`` (standard library only: urllib, json).

>>> from engagerl.serve.client import Client
>>> c = Client("http://127.0.0.1:8750")                  # token="..." for --token-file servers
>>> s = c.create(model="meta", preset="tcds-best", seed=1)
>>> d = s.decision                                     # {"action": 3, "param": 0.0}
>>> d = s.learn(reward=0.4)                            # learn, get the next decision
>>> d = s.learn(yaws=[1.5, -0.3, 2.0], target_yaw=0.0)  # or the trial's head-yaw samples
>>> s.state()["beta"], s.step
>>> s.delete()

Errors: the server's refusals raise :class:`ServerError` (``status``, the HTTP status, and the
server's one-line ``message``); a server that cannot be reached or does not answer (connection
refused or reset, the connection dropped before the reply, ``http.client.RemoteDisconnected``,
a timeout, any other ``urllib.error.URLError``) raises :class:`ConnectionFailed`, a subclass
of :class:`ServerError` with ``status`` 0, once the retries below are spent. ``except
ServerError`` catches both.

Timeouts and retries: each request waits at most ``timeout`` seconds for each blocking
socket operation (the connection, each read of the reply; urllib's timeout). A request that
can be repeated without effect (every GET, ``act``, ``checkpoint``), and any request the
server never received (the connection refused, or answered 503 or 408), is tried again up to
``retries`` times, waiting ``backoff`` seconds, then twice that, and so on (at most
``max_backoff`` each). A ``learn`` is never learned twice: it carries the session's step
count, which the server checks (a second copy is refused with 409); after a failure that
may have come after the server learned it (the reply lost), the client asks the server for
the session's step: one more than its own means the trial was learned, and the decision the
server holds is returned; the same as its own means it was not, and the learn is sent again.
``create`` is retried only when the server never received it (a second copy would be a
second session).

This module needs no third-party package, so it can be copied alone next to a robot's
control code (Python 3.8+).
"""

from __future__ import annotations

import http.client
import json
import socket
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from typing import Any


class ServerError(Exception):
    """The server refused a request: ``status`` is the HTTP status, the message its reason."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(f"HTTP {status}: {message}")
        self.status = status
        self.message = message


class ConnectionFailed(ServerError):
    """No answer from the server after every try: refused, reset or dropped connections,
    timeouts, ``URLError``. ``status`` is 0, ``message`` says what happened last and how
    many tries were made; ``sent`` is False only when no try can have reached the server
    (each connection was refused)."""

    def __init__(self, message: str, sent: bool) -> None:
        Exception.__init__(self, message)
        self.status = 0
        self.message = message
        self.sent = sent


class _Unsent(Exception):
    """A try the server cannot have received (the connection refused; 503, 408)."""


class _MaybeSent(Exception):
    """A try the server may have received and acted on (the reply never came)."""


RETRY_STATUSES = (408, 503)
"""Answers of a request the server did not process: 408 (the request did not arrive in
time), 503 (too many connections: answered before the request was read)."""


def _unreached(exc: BaseException) -> bool:
    """Whether the connection failed before the request could reach the server."""
    reason = getattr(exc, "reason", exc)
    return isinstance(reason, (ConnectionRefusedError, socket.gaierror))


class Client:
    """Requests to one server: ``timeout`` in seconds for each blocking socket operation of
    a request; ``retries`` further tries, ``backoff`` seconds before the first, doubling up
    to ``max_backoff`` (see the module docstring for which requests are retried)."""

    def __init__(self, url: str = "http://127.0.0.1:8750", *, token: str | None = None,
                 timeout: float = 10.0, retries: int = 5, backoff: float = 0.25,
                 max_backoff: float = 4.0) -> None:
        if retries < 0 or backoff < 0 or max_backoff < 0 or not timeout > 0:
            raise ValueError("timeout must be > 0; retries, backoff and max_backoff >= 0")
        self.url = url.rstrip("/")
        self.token = token
        self.timeout = timeout
        self.retries = retries
        self.backoff = backoff
        self.max_backoff = max_backoff
        self.sleep: Callable[[float], None] = time.sleep

    def _once(self, method: str, path: str, body: dict[str, Any] | None) -> Any:
        """One try: the decoded JSON answer, :class:`ServerError` for a refusal,
        :class:`_Unsent` / :class:`_MaybeSent` for a try without an answer."""
        data = None if body is None else json.dumps(body, allow_nan=False).encode("utf-8")
        req = urllib.request.Request(self.url + path, data=data, method=method)
        if data is not None:
            req.add_header("Content-Type", "application/json")
        if self.token is not None:
            req.add_header("Authorization", "Bearer " + self.token)
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as resp:
                raw = resp.read()
        except urllib.error.HTTPError as exc:
            text = exc.read().decode("utf-8", "replace")
            try:
                message = json.loads(text)["error"]
            except (ValueError, KeyError, TypeError):
                message = text.strip() or exc.reason
            if exc.code in RETRY_STATUSES:
                raise _Unsent(f"HTTP {exc.code}: {message}") from None
            raise ServerError(exc.code, str(message)) from None
        except (OSError, http.client.HTTPException) as exc:
            # URLError (connect, send), RemoteDisconnected, resets, timeouts, IncompleteRead
            what = f"{type(exc).__name__}: {getattr(exc, 'reason', exc)}"
            if _unreached(exc):
                raise _Unsent(what) from exc
            raise _MaybeSent(what) from exc
        try:
            return json.loads(raw.decode("utf-8"))
        except ValueError:
            raise _MaybeSent("the reply is not JSON (cut short?)") from None

    def _wait(self, attempt: int) -> None:
        self.sleep(min(self.max_backoff, self.backoff * 2 ** attempt))

    def request(self, method: str, path: str, body: dict[str, Any] | None = None, *,
                idempotent: bool | None = None) -> Any:
        """One request, with the retries above; the decoded JSON answer. A refusal raises
        :class:`ServerError`, no answer :class:`ConnectionFailed`. ``idempotent`` (default:
        GET) says whether a try the server may have received can be repeated."""
        if idempotent is None:
            idempotent = method == "GET"
        last, sent = "", False
        for attempt in range(self.retries + 1):
            if attempt:
                self._wait(attempt - 1)
            try:
                return self._once(method, path, body)
            except _Unsent as exc:
                last = str(exc)
            except _MaybeSent as exc:
                last, sent = str(exc), True
                if not idempotent:
                    break
        tries = f"{attempt + 1} tr{'y' if attempt == 0 else 'ies'}"
        raise ConnectionFailed(f"no answer from {self.url} to {method} {path} after {tries}: "
                               f"{last}", sent)

    def sessions(self) -> list[dict[str, Any]]:
        """Every session's summary."""
        return list(self.request("GET", "/sessions")["sessions"])

    def create(self, **settings: Any) -> RemoteSession:
        """A new session: ``model`` (with ``preset`` and/or ``params``) or ``experiment``,
        and any other field of the agent's one configuration, ``engagerl.spec.AgentSpec``
        (``seed``, ``n_actions``, ``n_features``, ``sampling``, ``sigma2q_init``, ...; its
        field docs, and docs/robot.md, "Agent configuration", say what each means), then
        ``headpose`` (the fields of ``engagerl.headpose.estimator.HeadposeConfig``) and
        ``label``: the body of the server's ``POST /sessions``."""
        out = self.request("POST", "/sessions", settings)
        return RemoteSession(self, out["id"], out["decision"], int(out["step"]))

    def session(self, sid: str) -> RemoteSession:
        """An existing session (after a restart of the robot's program, say)."""
        out = self.request("GET", f"/sessions/{sid}")
        return RemoteSession(self, sid, out["decision"], int(out["step"]))


class RemoteSession:
    """One session on the server; :attr:`decision` is the one the robot should execute."""

    def __init__(self, client: Client, sid: str, decision: dict[str, Any], step: int) -> None:
        self.client = client
        self.id = sid
        self.decision = decision
        self.step = step

    def learn(self, reward: float | None = None, *, yaws: list[float] | None = None,
              target_yaw: float | None = None) -> dict[str, Any]:
        """Send the last decision's outcome; returns (and keeps) the next decision.

        Retried without ever learning twice (module docstring): after a try whose reply was
        lost, the session's step on the server says whether it was learned. Raises
        :class:`ConnectionFailed` when the server stays out of reach (the trial may or may
        not have been learned: :meth:`act` later tells, by its step)."""
        body: dict[str, Any] = {"step": self.step}
        if reward is not None:
            body["reward"] = float(reward)
        if yaws is not None:
            body["yaws"] = [float(y) for y in yaws]
        if target_yaw is not None:
            body["target_yaw"] = float(target_yaw)
        c = self.client
        path = f"/sessions/{self.id}/learn"
        last, sent = "", False
        for attempt in range(c.retries + 1):
            if attempt:
                c._wait(attempt - 1)
            refusal: ServerError | None = None
            try:
                out = c._once("POST", path, body)
            except _Unsent as exc:
                last = str(exc)
                continue
            except _MaybeSent as exc:
                last, sent = str(exc), True
            except ServerError as exc:
                if not (exc.status == 409 and sent):
                    raise
                # A copy sent after one whose reply was lost: the first may have been learned.
                refusal = exc
            else:
                self.decision = out["decision"]
                self.step = int(out["step"])
                return dict(self.decision)
            # The reply was lost: where is the session now? (a GET, retried on its own)
            now = c.request("GET", "/sessions/" + self.id)
            if int(now["step"]) == self.step + 1:  # learned: this trial's next decision
                self.decision = now["decision"]
                self.step = int(now["step"])
                return dict(self.decision)
            if refusal is not None:  # refused for another reason (the session stopped)
                raise refusal
            if int(now["step"]) != self.step:
                raise ServerError(409, f"the session is at step {int(now['step'])}, this "
                                       f"client at {self.step}: another client is learning "
                                       "on it")
            # not learned: send it again (its step makes a second learn impossible)
        raise ConnectionFailed(f"no answer from {c.url} to POST {path} after "
                               f"{c.retries + 1} tries: {last}", sent)

    def act(self) -> dict[str, Any]:
        """The pending decision, as the server holds it (changes nothing)."""
        out = self.client.request("POST", f"/sessions/{self.id}/act", idempotent=True)
        self.decision, self.step = out["decision"], int(out["step"])
        return dict(self.decision)

    def state(self) -> dict[str, Any]:
        """The session's state summary (step, decision, beta, sigma, e_hat, q_values, ...)."""
        return dict(self.client.request("GET", "/sessions/" + self.id))

    def trials(self, since: int = -1, limit: int = 5000) -> list[dict[str, Any]]:
        """The logged trials after step ``since`` (default: all, from row 0, the first
        decision), at most ``limit`` (5000) of them: page on with the last one's step."""
        path = f"/sessions/{self.id}/trials?since={since}&limit={limit}"
        return list(self.client.request("GET", path)["trials"])

    def checkpoint(self) -> int:
        """Ask the server to write the agent snapshot now; returns its step."""
        return int(self.client.request("POST", f"/sessions/{self.id}/checkpoint",
                                       idempotent=True)["step"])

    def delete(self) -> None:
        self.client.request("DELETE", f"/sessions/{self.id}")
