"""The ``engagerl serve`` subcommand (registered by engagerl.cli).

This module imports only the standard library at the top (and :mod:`engagerl.serve.guard`'s
defaults, which need nothing else), so ``engagerl --help`` works without the ``serve``
extra; the command itself then says in one line what to install.
"""

from __future__ import annotations

import argparse
import gc
import ipaddress
import os
import socket
import stat
import sys
from pathlib import Path

from engagerl.errors import UsageError
from engagerl.serve.guard import BODY_TIMEOUT, HEADER_TIMEOUT, MAX_CONNECTIONS, OPEN_LOGS, Limits

DEFAULT_HOST = "127.0.0.1"
SWITCH_INTERVAL = 0.0005
"""seconds a thread may hold the GIL while another waits (sys.setswitchinterval; default 0.005)"""
DEFAULT_PORT = 8750
KEEP_ALIVE = 5
FD_RESERVE = 64
"""open files the server needs beside its open session logs and its connections (17 when idle:
stdio, the event loop, the listening socket, the state directory's lock; then snapshots being
written and directories being fsynced, up to 2 for each learn thread)"""
"""seconds an idle keep-alive connection stays open (uvicorn's default; ``--keep-alive``)"""
LOOPBACK_NAMES = ("localhost",)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "serve", help="serve online agents over HTTP + WebSocket, with a live dashboard",
        description="Hold named agent sessions for a robot in another process: create, act, "
                    "learn (a reward, or a trial's head-yaw samples), state, checkpoint, "
                    "delete. Every acknowledged learn is on disk before the reply; started "
                    "again on the same --state-dir, the server continues every session "
                    "exactly. The dashboard is at http://HOST:PORT/. See docs/robot.md, "
                    "'Serving the agent'. Needs the 'serve' extra.")
    p.add_argument("--state-dir", required=True, metavar="DIR",
                   help="directory of the sessions' configurations, logs and snapshots "
                        "(created if missing; one server per directory)")
    p.add_argument("--host", default=DEFAULT_HOST,
                   help=f"address to bind (default {DEFAULT_HOST}, this machine only); any "
                        "other address needs --token-file")
    p.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help=f"TCP port (default {DEFAULT_PORT}; 0: a free port, printed)")
    p.add_argument("--token-file", default=None, metavar="FILE",
                   help="file holding the bearer token that every request must carry "
                        "('Authorization: Bearer TOKEN'); at least 16 characters; the file "
                        "must not be readable by other users")
    p.add_argument("--max-body", type=int, default=None, metavar="BYTES",
                   help="largest request body accepted (default 65536)")
    p.add_argument("--max-sessions", type=int, default=1000, metavar="N",
                   help="most sessions held at once (default 1000)")
    p.add_argument("--max-open-logs", type=int, default=OPEN_LOGS, metavar="N",
                   help=f"most session logs holding an open file at once (default {OPEN_LOGS}); "
                        "the least recently used is closed to open another, and a learn on "
                        "its session opens it again")
    p.add_argument("--max-connections", type=int, default=None, metavar="N",
                   help="most connections open at once, HTTP and WebSocket (default "
                        f"{MAX_CONNECTIONS}); "
                        "one more closes the connection that has waited longest for a "
                        "request's headers, or is answered 503 if none is waiting")
    p.add_argument("--header-timeout", type=float, default=None, metavar="SECONDS",
                   help="a request's headers must arrive within this time of the "
                        "connection's opening or of the previous answer on it (default "
                        f"{HEADER_TIMEOUT:g}), "
                        "else 408 and the connection is closed")
    p.add_argument("--body-timeout", type=float, default=None, metavar="SECONDS",
                   help="a request's body must arrive within this time of its headers "
                        f"(default {BODY_TIMEOUT:g}), else 408 and the connection is closed")
    p.add_argument("--keep-alive", type=int, default=None, metavar="SECONDS",
                   help="an idle keep-alive connection is closed after this time (default "
                        f"{KEEP_ALIVE:g})")
    p.add_argument("--snapshot-every", type=int, default=1000, metavar="STEPS",
                   help="write each session's agent snapshot every STEPS learned steps, to "
                        "shorten a restart (default 1000; 0: only on checkpoint and shutdown; "
                        "1: before every reply); the log alone already makes every step "
                        "durable")
    p.set_defaults(handler=cmd_serve)


def serve_limits(args: argparse.Namespace) -> Limits:
    """The connection limits of the command line (one line for a value out of range)."""
    if args.max_connections is not None and not 1 <= args.max_connections <= 10**6:
        raise UsageError("--max-connections must lie in 1..1000000")
    for name in ("header_timeout", "body_timeout", "keep_alive"):  # keep_alive: whole
        v = getattr(args, name)
        if v is not None and not 0 < v <= 3600:  # NaN fails too
            raise UsageError(f"--{name.replace('_', '-')} must lie in (0, 3600] seconds")
    return Limits(
        header_timeout=HEADER_TIMEOUT if args.header_timeout is None else args.header_timeout,
        body_timeout=BODY_TIMEOUT if args.body_timeout is None else args.body_timeout,
        max_connections=args.max_connections or MAX_CONNECTIONS)


def check_file_budget(open_logs: int, max_connections: int) -> int:
    """Make sure the open-file limit holds the open session logs (``--max-open-logs``, not
    one per session: the others are closed until used), every connection and the server's
    own files (raising the soft limit up to the hard one if need be), or refuse in one line.
    Returns the limit in force. Without this, a server at its limits fails its learns
    (EMFILE) or stops accepting connections rather than refusing at start."""
    try:
        import resource
    except ImportError:  # pragma: no cover (Windows: no RLIMIT_NOFILE)
        return -1
    needed = open_logs + max_connections + FD_RESERVE
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and soft < needed:
        target = needed if hard == resource.RLIM_INFINITY else min(needed, hard)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            soft = target
        except (ValueError, OSError):
            pass
    if soft != resource.RLIM_INFINITY and soft < needed:
        raise UsageError(f"the open-file limit ({soft}, RLIMIT_NOFILE) cannot hold "
                         f"--max-connections {max_connections} + --max-open-logs "
                         f"{open_logs} + {FD_RESERVE} for the server: lower them, or "
                         f"raise the limit to {needed} (ulimit -n {needed})")
    return soft


def is_loopback(host: str) -> bool:
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def read_token(path: str) -> str:
    """The token in ``path`` (surrounding whitespace dropped), refusing weak or exposed ones."""
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"--token-file {path} does not exist or is not a file")
    mode = p.stat().st_mode
    if mode & (stat.S_IRGRP | stat.S_IROTH | stat.S_IWGRP | stat.S_IWOTH):
        raise UsageError(f"--token-file {path} is readable or writable by other users; "
                         f"run: chmod 600 {path}")
    try:
        token = p.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read --token-file {path}: {exc}") from None
    if len(token) < 16 or any(c.isspace() for c in token) or not token.isprintable():
        raise UsageError(f"--token-file {path} must hold one token of at least 16 printable "
                         "characters without spaces, e.g. the output of: python3 -c "
                         "'import secrets; print(secrets.token_urlsafe(32))'")
    return token


def cmd_serve(args: argparse.Namespace) -> int:
    try:
        import pydantic  # noqa: F401
        import starlette  # noqa: F401
        import uvicorn
    except ImportError as exc:
        raise UsageError(f"engagerl serve needs the 'serve' extra (missing {exc.name!r}); "
                         "install it with: pip install 'engagerl[serve]'") from None
    from engagerl.io import check_output_dir
    from engagerl.serve.app import MAX_BODY, create_app
    from engagerl.serve.guard import protocol_class
    from engagerl.serve.sessions import SessionStore, warm_up

    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port {args.port} must lie in 0..65535")
    for name in ("max_sessions", "max_body", "max_open_logs"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be >= 1")
    if args.snapshot_every < 0:
        raise UsageError("--snapshot-every must be >= 0")
    limits = serve_limits(args)
    check_file_budget(args.max_open_logs, limits.max_connections)
    token = read_token(args.token_file) if args.token_file else None
    loopback = is_loopback(args.host)
    if not loopback and token is None:
        raise UsageError(f"--host {args.host} is reachable from other machines: give "
                         "--token-file FILE (a bearer token), or bind 127.0.0.1")
    check_output_dir(args.state_dir, what="--state-dir")
    try:
        family = socket.AF_INET6 if ":" in args.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((args.host, args.port))
    except OSError as exc:
        raise UsageError(f"cannot listen on {args.host}:{args.port}: {exc.strerror}") from None
    warm_up()
    store = SessionStore(args.state_dir, snapshot_every=args.snapshot_every,
                         max_sessions=args.max_sessions, open_logs=args.max_open_logs)
    # Without a token, only requests that name this machine are served (localhost, or any
    # loopback address: ::1, 127.0.0.2, ...): a web page elsewhere cannot reach the server
    # through a DNS name that resolves to 127.0.0.1.
    hosts = ["localhost"] if loopback and token is None else None
    with store:
        app = create_app(store, token=token, max_body=args.max_body or MAX_BODY,
                         allowed_hosts=hosts, any_loopback_host=hosts is not None)
        sock.listen(128)
        port = sock.getsockname()[1]
        shown = f"[{args.host}]" if ":" in args.host else args.host
        print(f"engagerl serve: {len(store)} session(s) from {args.state_dir}; listening on "
              f"http://{shown}:{port}/ (pid {os.getpid()})", flush=True)
        config = uvicorn.Config(app, log_level="warning", access_log=False,
                                timeout_graceful_shutdown=5, lifespan="on",
                                http=protocol_class(limits),
                                timeout_keep_alive=args.keep_alive or KEEP_ALIVE)
        server = uvicorn.Server(config)
        # A learn's worker thread, back from fdatasync, waits for the GIL while the event
        # loop parses other requests: at most this long instead of Python's default 5 ms
        # (benchmarks/bench_serve.py; docs/robot.md, "Load, measured").
        sys.setswitchinterval(SWITCH_INTERVAL)
        # What is loaded by now (numba, the kernel, the sessions) lives as long as the server:
        # out of the garbage collector's scans, a full collection pauses the loop far less.
        gc.freeze()
        server.run(sockets=[sock])
    print("engagerl serve: stopped; sessions saved", file=sys.stderr, flush=True)
    return 0
