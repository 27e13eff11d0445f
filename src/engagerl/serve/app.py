"""Routes, request schemas and the dashboard's WebSocket of ``engagerl serve`` (Starlette).

=========================================  ============================================
``POST /sessions``                         create: ``{"model", "preset" | "params" |
                                           "experiment", "seed", ...}`` (the fields of
                                           engagerl.spec.AgentSpec) -> ``{"id",
                                           "decision": {"action", "param"}, ...}``
``GET /sessions``                          every session's summary
``GET /sessions/{id}``                     one session's state (step, decision, beta, ...)
``POST /sessions/{id}/act``                the pending decision (changes nothing)
``POST /sessions/{id}/learn``              ``{"reward"}`` or ``{"yaws", "target_yaw"}``
                                           [+ ``"step"``] -> ``{"decision", "step", ...}``
``GET /sessions/{id}/trials?since=N``      the logged trials after step N (5000 at most;
                                           ``&limit=K`` for fewer)
``GET /sessions/{id}/agent-state``         the full agent state (OnlineAgent.from_state)
``POST /sessions/{id}/checkpoint``         write the agent snapshot now
``DELETE /sessions/{id}``                  delete the session and its files
``GET /``, ``WS /ws``                      the dashboard and its live feed
=========================================  ============================================

A request body is JSON, validated with pydantic before anything runs: an unknown field, a
wrong type, NaN, an infinite or out-of-range value is HTTP 422 ``{"error": one line}`` and
the session is untouched. Errors: 401 (token), 404 (no such session), 409 (``step`` does not
match: a retried step), 413 (body too large), 415 (not JSON), 507 (disk full; nothing
learned).
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import json
import math
import re
import time
from collections.abc import AsyncIterator, Awaitable, Callable, MutableMapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, fields
from functools import partial
from importlib import resources
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.middleware import Middleware
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from engagerl.errors import UsageError
from engagerl.headpose.estimator import HeadposeConfig
from engagerl.serve.sessions import (
    SERVED_LIMITS,
    Session,
    SessionNotFound,
    SessionStopped,
    SessionStore,
    StepConflict,
    StorageFull,
    Trial,
    read_trials,
    resolve_config,
)
from engagerl.spec import AgentSpec, field_docs, spec_fields

LEARN_WORKERS = 8
"""threads of the executor that runs learns (each holds the GIL for about 0.1 ms and waits
on fdatasync, which releases it; fewer threads than anyio's 40 contend less for the GIL)"""
MAX_BODY = 64 * 1024
"""default request body limit (bytes); ``--max-body``"""
MAX_YAWS = 2000
"""most yaw samples in one trial"""
YAW_LIMIT = 180.0
"""yaw angles are degrees in [-180, 180]"""
REWARD_LIMIT = 1e6
SEED_MAX = 2**63 - 1

Yaw = Annotated[float, Field(ge=-YAW_LIMIT, le=YAW_LIMIT)]

FEEDS_PER_CLIENT = 8
"""dashboard WebSockets open at once from one client address"""
FEED_SUBSCRIBES = (2.0, 10)
"""subscribes per second a dashboard connection may send, and the burst beyond that rate"""
FEED_BYTES = (1 << 20, 4 << 20)
"""bytes per second of history (and session lists) a dashboard connection may draw, and the
burst: a subscribe beyond them waits, and the server reads no more of that connection's
messages meanwhile"""
FEED_MESSAGE_MAX = 4096
"""longest message a dashboard may send (bytes); a longer one closes the connection"""


class _Body(BaseModel):
    # strict: "1" is not a number, 1.0 is not an integer, true is not a number;
    # allow_inf_nan: NaN, Infinity and 1e999 are refused.
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


_AGENT_DOC = field_docs(AgentSpec)
_HEADPOSE_DOC = field_docs(HeadposeConfig)
PARAM_LIMIT = 1e6
"""bound of the served agent's parameter range and of the head-pose engagement bounds"""


class HeadposeBody(_Body):
    """Settings of the engagement estimator: the fields of
    :class:`~engagerl.headpose.estimator.HeadposeConfig` (left out: the task's, or the
    experiment's); their meaning is the config's field docs (the schema's descriptions)."""

    sigma_n: float | None = Field(None, ge=0, le=90, description=_HEADPOSE_DOC["sigma_n"])
    k: float | None = Field(None, gt=0, le=1e3, description=_HEADPOSE_DOC["k"])
    width: float | None = Field(None, gt=0, le=1e3, description=_HEADPOSE_DOC["width"])
    noise_correction: bool | None = Field(None, description=_HEADPOSE_DOC["noise_correction"])
    msd_reference: Literal["cube", "mean"] | None = Field(
        None, description=_HEADPOSE_DOC["msd_reference"])
    mapping: Literal["dynamics", "instant"] | None = Field(
        None, description=_HEADPOSE_DOC["mapping"])
    confidence: float | None = Field(None, gt=0, lt=1, description=_HEADPOSE_DOC["confidence"])
    eta1: float | None = Field(None, ge=0, le=1, description=_HEADPOSE_DOC["eta1"])
    eta2: float | None = Field(None, ge=0, le=1, description=_HEADPOSE_DOC["eta2"])
    e0: float | None = Field(None, ge=-PARAM_LIMIT, le=PARAM_LIMIT,
                             description=_HEADPOSE_DOC["e0"])
    e_min: float | None = Field(None, ge=-PARAM_LIMIT, le=PARAM_LIMIT,
                                description=_HEADPOSE_DOC["e_min"])
    e_max: float | None = Field(None, ge=-PARAM_LIMIT, le=PARAM_LIMIT,
                                description=_HEADPOSE_DOC["e_max"])
    lam: float | None = Field(None, ge=0, le=1, description=_HEADPOSE_DOC["lam"])


class CreateBody(_Body):
    """``POST /sessions``: every field of :class:`~engagerl.spec.AgentSpec` (each optional:
    left out, the spec's default or the experiment's; ``model`` or ``experiment`` is needed),
    then the session's own ``experiment``, ``headpose`` and ``label``. The bounds here are
    the server's (a JSON-safe seed, a body of bounded size); the spec checks the rest."""

    model: str | None = Field(None, max_length=64, description=_AGENT_DOC["model"])
    params: dict[Annotated[str, Field(max_length=64)], float] | None = Field(
        None, max_length=64, description=_AGENT_DOC["params"])
    preset: str | None = Field(None, max_length=64, description=_AGENT_DOC["preset"])
    seed: int | None = Field(None, ge=0, le=SEED_MAX, description=_AGENT_DOC["seed"])
    n_actions: int | None = Field(None, ge=1, le=16, description=_AGENT_DOC["n_actions"])
    n_features: int | None = Field(None, ge=1, le=SERVED_LIMITS["n_features"],
                                   description=_AGENT_DOC["n_features"])
    sampling: Literal["grid", "continuous"] | None = Field(
        None, description=_AGENT_DOC["sampling"])
    param_min: float | None = Field(None, ge=-PARAM_LIMIT, le=PARAM_LIMIT,
                                    description=_AGENT_DOC["param_min"])
    param_max: float | None = Field(None, ge=-PARAM_LIMIT, le=PARAM_LIMIT,
                                    description=_AGENT_DOC["param_max"])
    grid_step: float | None = Field(None, gt=0, le=2 * PARAM_LIMIT,
                                    description=_AGENT_DOC["grid_step"])
    cacla: bool | None = Field(None, description=_AGENT_DOC["cacla"])
    sigma2q_init: float | None = Field(None, ge=0, le=PARAM_LIMIT,
                                       description=_AGENT_DOC["sigma2q_init"])
    sigma_trend: bool | None = Field(None, description=_AGENT_DOC["sigma_trend"])
    experiment: str | None = Field(None, max_length=64)
    headpose: HeadposeBody | None = None
    label: str = Field("", max_length=100)


AGENT_FIELDS = frozenset(spec_fields())
"""The fields of a create body that are the agent's (:class:`~engagerl.spec.AgentSpec`)."""
for _schema, _config in ((CreateBody, AgentSpec), (HeadposeBody, HeadposeConfig)):
    _left_out = [f.name for f in fields(_config) if f.name not in _schema.model_fields]
    if _left_out:  # one configuration: every field of it is a served session's to set
        raise AssertionError(f"{_schema.__name__} does not take {', '.join(_left_out)} of "
                             f"{_config.__name__}")


class LearnBody(_Body):
    reward: float | None = Field(None, ge=-REWARD_LIMIT, le=REWARD_LIMIT)
    yaws: list[Yaw] | None = Field(None, min_length=1, max_length=MAX_YAWS)
    target_yaw: Yaw | None = None
    step: int | None = Field(None, ge=0, le=SEED_MAX)

    @model_validator(mode="after")
    def _one_input(self) -> LearnBody:
        if self.reward is not None and (self.yaws is not None or self.target_yaw is not None):
            raise ValueError("give either 'reward' or 'yaws' with 'target_yaw', not both")
        if self.reward is None and (self.yaws is None or self.target_yaw is None):
            raise ValueError("give 'reward', or 'yaws' (degrees) with 'target_yaw' (degrees)")
        return self


class EmptyBody(_Body):
    pass


class BadRequest(Exception):
    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


def validation_line(exc: ValidationError, schema: type[BaseModel]) -> str:
    """One line for the first problem pydantic found, naming the field and what is valid."""
    err = exc.errors(include_url=False)[0]
    loc = ".".join(str(p) for p in err["loc"])
    kind = err["type"]
    if kind == "extra_forbidden":
        return (f"unknown field {loc!r}; valid fields: {', '.join(schema.model_fields)}")
    if kind == "json_invalid":
        return f"the body is not valid JSON ({err.get('ctx', {}).get('error', err['msg'])})"
    if kind in ("model_type", "model_attributes_type", "dict_type") and not err["loc"]:
        return "the body must be a JSON object"
    msg = str(err["msg"])
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    got = err.get("input")
    shown = "" if isinstance(got, (dict, list)) or got is None else f" (got {got!r})"
    return f"{loc}: {msg}{shown}" if loc else msg


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    d = dict(pairs)
    if len(d) != len(pairs):
        seen: set[str] = set()
        for k, _ in pairs:
            if k in seen:
                raise BadRequest(422, f"the key {k[:64]!r} appears twice in an object of the "
                                      "body: give each field once")
            seen.add(k)
    return d


def _parse(schema: type[BaseModel], body: bytes) -> Any:
    """The body validated by ``schema``; 422 with one line for any problem, a key given
    twice included (JSON parsers disagree on which one wins)."""
    try:
        m = schema.model_validate_json(body or b"{}")
    except ValidationError as exc:
        raise BadRequest(422, validation_line(exc, schema)) from None
    # Each key of the object costs at least one ':' outside strings, so a body with as many
    # ':' as the fields it set holds no key twice (the learn bodies); else look.
    if body.count(b":") != len(m.model_fields_set):
        with contextlib.suppress(ValueError, RecursionError):  # pydantic parsed it
            json.loads(body, object_pairs_hook=_no_duplicates)
    return m


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _decision(s: Session) -> dict[str, Any]:
    d = s.decision
    return {"action": d.action, "param": d.param}


# ---------------------------------------------------------------------------
# The live feed: worker threads publish, the event loop fans out to each WebSocket.
class Budget:
    """A token bucket of ``rate`` per second holding at most ``burst``: :meth:`take` spends
    and, once the bucket is in debt, waits until the debt is repaid. So what a connection
    draws over any ``T`` seconds is at most ``burst + rate * T`` (plus one reply)."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst = rate, burst
        self.tokens = burst
        self.at = time.monotonic()

    async def take(self, n: float) -> None:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.at) * self.rate)
        self.at = now
        if self.tokens < 0:  # what the last reply overdrew
            await asyncio.sleep(-self.tokens / self.rate)
            self.tokens, self.at = 0.0, time.monotonic()
        self.tokens -= n


@dataclass(eq=False)
class _Subscriber:
    queue: asyncio.Queue[dict[str, Any] | None]
    session: str | None = None


@dataclass
class Hub:
    """Events for the dashboard: session created / deleted (everyone), trials (subscribers of
    that session). A subscriber that falls 1000 events behind is disconnected."""

    loop: asyncio.AbstractEventLoop | None = None
    subscribers: set[_Subscriber] = field(default_factory=set)
    watched: dict[str, int] = field(default_factory=dict)
    """session id -> subscribers (read by the worker threads: a trial no one watches is not
    handed to the event loop at all)"""

    def watch(self, sub: _Subscriber, sid: str | None) -> None:
        """Move ``sub`` to session ``sid`` (None: none); called in the event loop."""
        if sub.session is not None:
            left = self.watched.get(sub.session, 0) - 1
            if left > 0:
                self.watched[sub.session] = left
            else:
                self.watched.pop(sub.session, None)
        sub.session = sid
        if sid is not None:
            self.watched[sid] = self.watched.get(sid, 0) + 1

    def publish(self, event: dict[str, Any]) -> None:
        loop = self.loop
        if loop is None or loop.is_closed():
            return
        if event["type"] == "trial" and not self.watched.get(event["id"]):
            return
        with contextlib.suppress(RuntimeError):  # the loop is shutting down
            loop.call_soon_threadsafe(self._fan_out, event)

    def _fan_out(self, event: dict[str, Any]) -> None:
        sid = event.get("id") if event["type"] == "trial" else None
        for sub in list(self.subscribers):
            if sid is not None and sub.session != sid:
                continue
            try:
                sub.queue.put_nowait(event)
            except asyncio.QueueFull:
                self.subscribers.discard(sub)
                with contextlib.suppress(asyncio.QueueFull):
                    sub.queue.put_nowait(None)


# ---------------------------------------------------------------------------
ASGIApp = Callable[[MutableMapping[str, Any], Callable[..., Awaitable[Any]],
                    Callable[..., Awaitable[Any]]], Awaitable[None]]
PUBLIC_PATHS = ("/", "/favicon.ico")


class TokenAuth:
    """Bearer-token check on every HTTP route but the page and its static files (the
    WebSocket checks the token in its first message: browsers cannot set its headers)."""

    def __init__(self, app: ASGIApp, token: str | None) -> None:
        self.app = app
        self.token = None if token is None else token.encode()

    async def __call__(self, scope: MutableMapping[str, Any], receive: Any, send: Any) -> None:
        if (self.token is not None and scope["type"] == "http"
                and scope["path"] not in PUBLIC_PATHS
                and not scope["path"].startswith("/static/")):
            given = b""
            for k, v in scope["headers"]:
                if k == b"authorization":
                    given = v
            scheme, _, value = given.partition(b" ")
            if scheme.lower() != b"bearer" or not hmac.compare_digest(value.strip(),
                                                                      self.token):
                await JSONResponse({"error": "missing or wrong bearer token: send the header "
                                             "'Authorization: Bearer <token>' with the token "
                                             "of the server's --token-file"},
                                   status_code=401,
                                   headers={"WWW-Authenticate": "Bearer"})(scope, receive,
                                                                             send)
                return
        await self.app(scope, receive, send)


def request_host(value: str) -> str:
    """The host of a ``Host`` header (or of an ``Origin`` without its scheme), lower case and
    without its port: ``[::1]:8750`` -> ``::1``, ``127.0.0.2:8750`` -> ``127.0.0.2``."""
    value = value.strip().lower()
    if value.startswith("["):  # an IPv6 literal, RFC 3986: [addr] or [addr]:port
        end = value.find("]")
        return value[1:end] if end > 0 else ""
    host, _, _ = value.partition(":")
    return host


def host_accepted(host: str, allowed: frozenset[str], any_loopback: bool) -> bool:
    """``host`` (from :func:`request_host`) is one of ``allowed``, or (``any_loopback``) an
    IP address of this machine's loopback (127.0.0.0/8, ::1)."""
    if host in allowed:
        return True
    try:
        return any_loopback and ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class HostCheck:
    """DNS-rebinding guard: only requests whose ``Host`` names this machine are served.

    ``allowed``: the host names accepted (port ignored); ``any_loopback``: also every IP
    literal of the loopback (127.0.0.0/8, ``[::1]``), so that a server bound to ``::1`` or
    ``127.0.0.2`` answers the requests that name it. A web page elsewhere cannot send such
    a Host through a DNS name: the browser sends the name. Others: 400 (HTTP) or the
    WebSocket refused."""

    def __init__(self, app: ASGIApp, allowed: frozenset[str], any_loopback: bool = False
                 ) -> None:
        self.app = app
        self.allowed = allowed
        self.any_loopback = any_loopback

    async def __call__(self, scope: MutableMapping[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        given = ""
        for k, v in scope["headers"]:
            if k == b"host":
                given = v.decode("latin-1")
        if host_accepted(request_host(given), self.allowed, self.any_loopback):
            await self.app(scope, receive, send)
        elif scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008})
        else:
            await JSONResponse({"error": f"Host {given[:100]!r} does not name this machine: "
                                         "address the server as localhost or by a loopback "
                                         "address (127.0.0.1, [::1]); it has no --token-file"},
                               status_code=400)(scope, receive, send)


_ABSOLUTE_PATH = re.compile(r"(?<![\w.~-])/(?:[^\s/'\"]+/)+[^\s'\"),;:]*")


def public_message(message: str, roots: Sequence[str] = ()) -> str:
    """``message`` without the server's absolute paths: the state directory ``roots`` named
    as ``STATE_DIR``, any other absolute path as ``<path>``."""
    for root in roots:
        if root and root != "/":
            message = message.replace(root, "STATE_DIR")
    return _ABSOLUTE_PATH.sub("<path>", message)


def error_status(exc: BaseException, roots: Sequence[str] = ()) -> tuple[int, str] | None:
    """The HTTP status and one-line message of an error a request may meet (None: a bug);
    the message names no absolute path of the server (:func:`public_message`)."""
    err = _error_status(exc)
    return None if err is None else (err[0], public_message(err[1], roots))


def _error_status(exc: BaseException) -> tuple[int, str] | None:
    if isinstance(exc, BadRequest):
        return exc.status, exc.message
    if isinstance(exc, SessionNotFound):
        return 404, str(exc.args[0])
    if isinstance(exc, (StepConflict, SessionStopped)):
        return 409, str(exc)
    if isinstance(exc, UsageError):
        return 422, str(exc)
    if isinstance(exc, StorageFull):
        return 507, str(exc.strerror)
    return None


def check_declared_length(header: str | None, max_body: int) -> None:
    """413 for a Content-Length over ``max_body`` (before any of the body is read)."""
    if header is not None and header.isdigit() and int(header) > max_body:
        raise BadRequest(413, f"request body of {header} bytes is over the limit of "
                              f"{max_body} (--max-body)")


def check_read_length(total: int, max_body: int) -> None:
    """413 once the bytes read so far exceed ``max_body`` (a body sent without a length)."""
    if total > max_body:
        raise BadRequest(413, f"request body is over the limit of {max_body} bytes "
                              "(--max-body)")


def check_json_type(body: bytes, content_type: str) -> None:
    """415 for a non-empty body that is not declared as JSON."""
    if body.strip() and content_type.split(";")[0].strip().lower() != "application/json":
        raise BadRequest(415, "send the body as JSON with the header "
                              "'Content-Type: application/json'")


def json_bytes(content: Any) -> bytes:
    """JSON as Starlette's JSONResponse writes it (compact, UTF-8, no NaN)."""
    return json.dumps(content, ensure_ascii=False, allow_nan=False, indent=None,
                      separators=(",", ":")).encode("utf-8")


async def under_lock(s: Session, read: Callable[[], Any]) -> Any:
    """``read()`` with the session's lock held, never waiting for it on the event loop: at
    once when the lock is free, else in a worker thread (a learn holds it while its log line
    is fsynced, a checkpoint while the snapshot is written), so that a read of one session
    never stalls the others'."""
    if s.lock.acquire(blocking=False):
        try:
            s.check_alive()
            return read()
        finally:
            s.lock.release()

    def wait() -> Any:
        with s.lock:
            s.check_alive()
            return read()

    return await run_in_threadpool(wait)


def _feed_state(s: Session) -> tuple[dict[str, Any], list[Trial]]:
    return s.summary(), list(s.history)


def _history_text(sid: str, summary: dict[str, Any], trials: list[Trial]) -> str:
    return json_bytes({"type": "history", "id": sid, "session": summary,
                       "trials": [t.to_json() for t in trials]}).decode()


def learn_reply(s: Session, b: LearnBody) -> bytes:
    """Learn one trial of session ``s`` (in a worker thread) and encode the answer."""
    with s.lock:
        t = s.learn(reward=b.reward, yaws=b.yaws, target_yaw=b.target_yaw,
                    expect_step=b.step)
        return json_bytes({
            "decision": {"action": t.action, "param": t.param}, "step": t.step,
            "reward": t.reward, "e_hat": _finite(t.e_hat),
            "e_interval": [t.e_hat_low, t.e_hat_high] if math.isfinite(t.e_hat_low) else None,
            "beta": t.beta, "sigma": t.sigma})


class LearnRoute:
    """``POST /sessions/{id}/learn`` as plain ASGI, in front of Starlette's router.

    The robot's loop calls it at 10 Hz per session; Starlette's routing, request and response
    objects cost about as much CPU as the learn itself (benchmarks/bench_serve.py). Same
    checks (body limit, JSON type, the pydantic schema), errors and answers as the routes;
    every other request goes on to Starlette."""

    PREFIX = "/sessions/"
    SUFFIX = "/learn"

    def __init__(self, app: ASGIApp, store: SessionStore, learners: ThreadPoolExecutor,
                 max_body: int) -> None:
        self.app = app
        self.store = store
        self.roots = state_roots(store)
        self.learners = learners
        self.max_body = max_body

    async def __call__(self, scope: MutableMapping[str, Any], receive: Any, send: Any) -> None:
        path = scope["path"] if scope["type"] == "http" else ""
        sid = path[len(self.PREFIX):-len(self.SUFFIX)]
        if not (path.startswith(self.PREFIX) and path.endswith(self.SUFFIX)) or (
                not sid or "/" in sid):
            await self.app(scope, receive, send)
            return
        headers: list[tuple[bytes, bytes]] = [(b"content-type", b"application/json")]
        data: bytes | None
        if scope["method"] != "POST":
            status, data = 405, json_bytes({"error": "use POST for /learn"})
            headers.append((b"allow", b"POST"))
        else:
            try:
                status, data = 200, await self._learn(scope, receive, sid)
            except Exception as exc:
                err = error_status(exc, self.roots)
                if err is None:
                    raise
                status, data = err[0], json_bytes({"error": err[1]})
            if data is None:  # the client went away before sending its body
                return
        headers.append((b"content-length", str(len(data)).encode()))
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": data})

    async def _learn(self, scope: MutableMapping[str, Any], receive: Any, sid: str
                     ) -> bytes | None:
        ctype = ""
        for k, v in scope["headers"]:
            if k == b"content-length":
                check_declared_length(v.decode("latin-1"), self.max_body)
            elif k == b"content-type":
                ctype = v.decode("latin-1")
        chunks: list[bytes] = []
        total = 0
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return None
            chunk = msg.get("body", b"")
            total += len(chunk)
            check_read_length(total, self.max_body)
            chunks.append(chunk)
            if not msg.get("more_body", False):
                break
        body = b"".join(chunks)
        check_json_type(body, ctype)
        b = _parse(LearnBody, body)
        s = self.store.get(sid)
        return await asyncio.get_running_loop().run_in_executor(self.learners, learn_reply,
                                                                s, b)


def create_app(store: SessionStore, *, token: str | None = None, max_body: int = MAX_BODY,
               allowed_hosts: list[str] | None = None,
               any_loopback_host: bool = False) -> Starlette:
    """The ASGI application over an opened :class:`SessionStore`.

    ``token``: required bearer token (None: no check, for loopback). ``allowed_hosts``: the
    Host header values accepted, port aside (DNS-rebinding guard; None: any);
    ``any_loopback_host``: also any loopback IP literal (:class:`HostCheck`)."""
    hub = Hub()
    hosts = None if allowed_hosts is None else frozenset(h.lower() for h in allowed_hosts)
    learners = ThreadPoolExecutor(LEARN_WORKERS, thread_name_prefix="engagerl-learn")

    def on_trial(s: Session, t: Trial) -> None:
        if hub.watched.get(s.id):  # the event is built only for a session someone watches
            hub.publish(_trial_event(s, t))

    store.on_trial = on_trial
    store.on_change = lambda what, s: hub.publish(
        {"type": "session", "event": what, "id": s.id, "session": s.summary()})

    async def read_body(request: Request) -> bytes:
        check_declared_length(request.headers.get("content-length"), max_body)
        chunks, total = [], 0
        async for chunk in request.stream():
            total += len(chunk)
            check_read_length(total, max_body)
            chunks.append(chunk)
        body = b"".join(chunks)
        check_json_type(body, request.headers.get("content-type", ""))
        return body

    def session_of(request: Request) -> Session:
        return store.get(request.path_params["sid"])

    async def index(request: Request) -> Response:
        return FileResponse(str(resources.files("engagerl.serve") / "static" / "index.html"),
                            media_type="text/html")

    async def list_sessions(request: Request) -> Response:
        return JSONResponse({"sessions": [s.summary() for s in store]})

    async def create(request: Request) -> Response:
        b = _parse(CreateBody, await read_body(request))
        hp = None if b.headpose is None else b.headpose.model_dump(exclude_none=True)
        agent = b.model_dump(include=AGENT_FIELDS, exclude_none=True)

        def work() -> dict[str, Any]:
            cfg = resolve_config(agent, experiment=b.experiment, headpose=hp, label=b.label)
            s = store.create(cfg)
            with s.lock:
                return {"id": s.id, "decision": _decision(s), "step": s.step,
                        "beta": s.agent.beta, "sigma": s.agent.sigma}

        return JSONResponse(await run_in_threadpool(work), status_code=201)

    async def get_session(request: Request) -> Response:
        s = session_of(request)
        return JSONResponse(await under_lock(s, s.details))

    async def act(request: Request) -> Response:
        _parse(EmptyBody, await read_body(request))
        s = session_of(request)
        return JSONResponse(await under_lock(s, lambda: {"decision": _decision(s),
                                                         "step": s.step}))

    async def trials(request: Request) -> Response:
        s = session_of(request)
        q = request.query_params
        unknown = sorted(set(q) - {"since", "before", "limit"})
        if unknown:
            raise BadRequest(422, f"unknown query parameter {unknown[0]!r}; valid: since, "
                                  "before, limit")
        try:
            since = None if q.get("since") is None else int(q["since"])
            before = None if q.get("before") is None else int(q["before"])
            limit = int(q.get("limit", "5000"))
        except ValueError:
            raise BadRequest(422, "since, before and limit must be whole numbers") from None
        if not 1 <= limit <= 5000:
            raise BadRequest(422, f"limit={limit} must lie in 1..5000")
        if since is not None and before is not None:
            raise BadRequest(422, "give since (the first trials after it) or before (the "
                                  "last trials before it), not both")

        def work() -> bytes:  # in a worker thread, the JSON included: not on the event loop
            with s.lock:  # a moment: the trials in memory and where the log ends
                history, view = s.trials_source()
            rows = read_trials(history, view, since=since, before=before, limit=limit)
            return json_bytes({"id": s.id, "trials": [t.to_json() for t in rows]})

        return Response(await run_in_threadpool(work), media_type="application/json")

    async def agent_state(request: Request) -> Response:
        s = session_of(request)
        return JSONResponse(await under_lock(s, lambda: s.agent.state()))

    async def checkpoint(request: Request) -> Response:
        _parse(EmptyBody, await read_body(request))
        s = session_of(request)

        def work() -> dict[str, Any]:
            with s.lock:
                return {"id": s.id, "step": s.checkpoint()}

        return JSONResponse(await run_in_threadpool(work))

    async def delete(request: Request) -> Response:
        sid = request.path_params["sid"]
        store.get(sid)
        await run_in_threadpool(store.delete, sid)  # 404 if another DELETE came first
        return JSONResponse({"deleted": sid})

    feeds: dict[str, int] = {}  # client address -> dashboard connections open

    async def feed(ws: WebSocket) -> None:
        origin = ws.headers.get("origin")
        if origin is not None and hosts is not None:
            if not host_accepted(request_host(origin.split("://", 1)[-1]), hosts,
                                 any_loopback_host):
                await ws.close(code=1008)
                return
        await ws.accept()
        client = ws.client.host if ws.client is not None else ""
        if feeds.get(client, 0) >= FEEDS_PER_CLIENT:
            with contextlib.suppress(RuntimeError):
                await ws.send_json({"type": "error", "error": f"this address has "
                                    f"{FEEDS_PER_CLIENT} dashboards open already: close one"})
                await ws.close(code=1008)
            return
        feeds[client] = feeds.get(client, 0) + 1
        try:
            await feed_of(ws)
        finally:
            feeds[client] -= 1
            if not feeds[client]:
                del feeds[client]

    async def feed_of(ws: WebSocket) -> None:
        if token is not None:
            try:
                first = json.loads(await asyncio.wait_for(ws.receive_text(), 10.0))
                ok = hmac.compare_digest(str(first.get("token", "")).encode(),
                                         token.encode())
            except (asyncio.TimeoutError, ValueError, AttributeError, WebSocketDisconnect):
                ok = False
            if not ok:
                with contextlib.suppress(RuntimeError):
                    await ws.send_json({"type": "error", "error": "wrong or missing token"})
                    await ws.close(code=1008)
                return
        subscribes, volume = Budget(*FEED_SUBSCRIBES), Budget(*FEED_BYTES)
        sub = _Subscriber(asyncio.Queue(maxsize=1000))
        hub.subscribers.add(sub)
        listing = json_bytes({"type": "sessions",
                              "sessions": [s.summary() for s in store]}).decode()
        await volume.take(len(listing))
        await ws.send_text(listing)

        async def sender() -> None:
            while True:
                event = await sub.queue.get()
                if event is None:
                    await ws.close(code=1013)
                    return
                await ws.send_json(event)

        # Subscribes are served one at a time within the budgets; those that arrive
        # meanwhile are coalesced (only the latest is served), so that the messages a
        # client sends never pile up work or replies, and its disconnection is seen at once.
        wanted: list[str] = []
        wake = asyncio.Event()

        async def historian() -> None:
            with contextlib.suppress(WebSocketDisconnect, RuntimeError):
                await serve_subscribes()

        async def serve_subscribes() -> None:
            while True:
                await wake.wait()
                await subscribes.take(1)
                wake.clear()
                sid = wanted.pop()
                try:
                    s = store.get(sid)
                    hub.watch(sub, sid)  # before the history: no trial falls between
                    summary, latest = await under_lock(s, partial(_feed_state, s))
                except SessionNotFound as exc:
                    await ws.send_json({"type": "error", "error": str(exc)})
                    continue
                reply = await run_in_threadpool(_history_text, sid, summary, latest)
                await volume.take(len(reply))
                await ws.send_text(reply)

        tasks = [asyncio.create_task(sender()), asyncio.create_task(historian())]
        try:
            while True:
                text = await ws.receive_text()
                if len(text) > FEED_MESSAGE_MAX:
                    await ws.close(code=1009)
                    return
                msg = json.loads(text)
                sid = msg.get("subscribe") if isinstance(msg, dict) else None
                if isinstance(sid, str):
                    wanted[:] = [sid]
                    wake.set()
        except (WebSocketDisconnect, ValueError, RuntimeError):
            pass
        finally:
            hub.subscribers.discard(sub)
            hub.watch(sub, None)
            for task in tasks:
                task.cancel()

    roots = state_roots(store)

    async def on_error(request: Request, exc: Exception) -> Response:
        err = error_status(exc, roots)
        if err is None:
            raise exc
        return JSONResponse({"error": err[1]}, status_code=err[0])

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        hub.loop = asyncio.get_running_loop()
        try:
            yield
        finally:
            hub.loop = None
            learners.shutdown(wait=True)

    sid = "{sid:str}"
    routes = [
        Route("/", index),
        Route("/sessions", list_sessions, methods=["GET"]),
        Route("/sessions", create, methods=["POST"]),
        Route(f"/sessions/{sid}", get_session, methods=["GET"]),
        Route(f"/sessions/{sid}", delete, methods=["DELETE"]),
        Route(f"/sessions/{sid}/act", act, methods=["POST"]),
        Route(f"/sessions/{sid}/trials", trials, methods=["GET"]),
        Route(f"/sessions/{sid}/agent-state", agent_state, methods=["GET"]),
        Route(f"/sessions/{sid}/checkpoint", checkpoint, methods=["POST"]),
        WebSocketRoute("/ws", feed),
        Mount("/static", app=StaticFiles(packages=[("engagerl.serve", "static")]),
              name="static"),
    ]
    middleware = [Middleware(TokenAuth, token=token),
                  Middleware(LearnRoute, store=store, learners=learners, max_body=max_body)]
    if hosts is not None:
        middleware.insert(0, Middleware(HostCheck, allowed=hosts,
                                        any_loopback=any_loopback_host))
    handlers: dict[Any, Callable[..., Any]] = {
        BadRequest: on_error, SessionNotFound: on_error, StepConflict: on_error,
        SessionStopped: on_error,
        UsageError: on_error, StorageFull: on_error}
    app = Starlette(routes=routes, middleware=middleware, exception_handlers=handlers,
                    lifespan=lifespan)
    app.state.hub = hub
    app.state.store = store
    return app


def state_roots(store: SessionStore) -> list[str]:
    """The absolute spellings of the state directory that messages may hold, longest first."""
    names = {str(store.root.absolute())}
    with contextlib.suppress(OSError):
        names.add(str(store.root.resolve()))
    return sorted(names, key=len, reverse=True)


def _trial_event(s: Session, t: Trial) -> dict[str, Any]:
    return {"type": "trial", "id": s.id, "trial": t.to_json()}
