"""A small client of ``engagerl serve`` (standard library only: urllib, json).

>>> from engagerl.serve.client import Client
>>> c = Client("http://127.0.0.1:8750")                  # token="..." for --token-file servers
>>> s = c.create(model="meta", preset="tcds-best", seed=1)
>>> d = s.decision                                     # {"action": 3, "param": 0.0}
>>> d = s.learn(reward=0.4)                            # learn, get the next decision
>>> d = s.learn(yaws=[1.5, -0.3, 2.0], target_yaw=0.0)  # or the trial's head-yaw samples
>>> s.state()["beta"], s.step
>>> s.delete()

Each ``learn`` sends the session's step count with it, so a request retried after a lost
reply is refused (HTTP 409) instead of being learned twice: :class:`ServerError` carries the
status and the server's one-line message. This module needs no third-party package, so it can
be copied alone next to a robot's control code (Python 3.8+).
"""

from __future__ import annotations

import json
import urllib.request
from typing import Any


class ServerError(Exception):
    """The server refused a request: ``status`` is the HTTP status, the message its reason."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(f"HTTP {status}: {message}")
        self.status = status
        self.message = message


class Client:
    """Requests to one server; ``timeout`` in seconds for each request."""

    def __init__(self, url: str = "http://127.0.0.1:8750", *, token: str | None = None,
                 timeout: float = 10.0) -> None:
        self.url = url.rstrip("/")
        self.token = token
        self.timeout = timeout

    def request(self, method: str, path: str, body: dict[str, Any] | None = None) -> Any:
        """One request; the decoded JSON answer. A refusal raises :class:`ServerError`."""
        data = None if body is None else json.dumps(body, allow_nan=False).encode("utf-8")
        req = urllib.request.Request(self.url + path, data=data, method=method)
        if data is not None:
            req.add_header("Content-Type", "application/json")
        if self.token is not None:
            req.add_header("Authorization", f"Bearer {self.token}")
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as resp:
                return json.loads(resp.read().decode("utf-8"))
        except urllib.error.HTTPError as exc:
            raw = exc.read().decode("utf-8", "replace")
            try:
                message = json.loads(raw)["error"]
            except (ValueError, KeyError, TypeError):
                message = raw.strip() or exc.reason
            raise ServerError(exc.code, str(message)) from None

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
        """Send the last decision's outcome; returns (and keeps) the next decision."""
        body: dict[str, Any] = {"step": self.step}
        if reward is not None:
            body["reward"] = float(reward)
        if yaws is not None:
            body["yaws"] = [float(y) for y in yaws]
        if target_yaw is not None:
            body["target_yaw"] = float(target_yaw)
        out = self.client.request("POST", f"/sessions/{self.id}/learn", body)
        self.decision = out["decision"]
        self.step = int(out["step"])
        return dict(self.decision)

    def act(self) -> dict[str, Any]:
        """The pending decision, as the server holds it (changes nothing)."""
        out = self.client.request("POST", f"/sessions/{self.id}/act")
        self.decision, self.step = out["decision"], int(out["step"])
        return dict(self.decision)

    def state(self) -> dict[str, Any]:
        """The session's state summary (step, decision, beta, sigma, e_hat, q_values, ...)."""
        return dict(self.client.request("GET", f"/sessions/{self.id}"))

    def trials(self, since: int = -1, limit: int = 5000) -> list[dict[str, Any]]:
        """The logged trials after step ``since`` (default: all, from row 0, the first
        decision), at most ``limit`` (5000) of them: page on with the last one's step."""
        path = f"/sessions/{self.id}/trials?since={since}&limit={limit}"
        return list(self.client.request("GET", path)["trials"])

    def checkpoint(self) -> int:
        """Ask the server to write the agent snapshot now; returns its step."""
        return int(self.client.request("POST", f"/sessions/{self.id}/checkpoint")["step"])

    def delete(self) -> None:
        self.client.request("DELETE", f"/sessions/{self.id}")
