"""The interaction log of a session with a person: one CSV line per step, durable on return.

>>> agent = OnlineAgent("meta", preset="tcds-best", seed=1)
>>> with SessionLog("session.csv") as log:
...     agent.act()
...     log.append(agent_record(agent, None, None))          # row 0: the first decision
...     for reward in (0.3, -0.1):                            # the rewards of steps 1, 2
...         executed = agent.decision
...         agent.learn(reward)
...         log.append(agent_record(agent, executed, reward))  # row t: step t

A session that saves its agent only now and then comes back exactly with
``catch_up(OnlineAgent.load(checkpoint), read_session_log(path))``.

Like a database commit, :meth:`SessionLog.append` returns only once its line is on disk
(written in one ``write`` call, then ``fdatasync``): a crash at any moment afterwards loses
nothing that was appended. A crash during an append can leave a partial last line; opening
the log again cuts it off (it was never acknowledged) and keeps every complete line.

The columns are those ``engagerl replay --log`` reads (``prev_action``, ``prev_param``,
``reward``: row t holds the decision executed at step t and its reward; row 0 the first
decision, reward 0, as in the TCDS logs) plus the decision taken after the step, the
exploration (``beta``, ``sigma``), the engagement estimate and the head-pose observations
(see :data:`COLUMNS` and ``docs/robot.md``, "Session logs"). So ``engagerl replay --log
session.csv`` of a session recomputes the agent's trace.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import numbers
import os
import time as _time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

from engagerl.errors import UsageError
from engagerl.io import fsync_dir

if TYPE_CHECKING:
    from engagerl.agent import Decision, OnlineAgent

try:  # advisory lock: one writer per log (POSIX; elsewhere the caller must ensure it)
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None  # type: ignore[assignment]

Value = float | int | str | Sequence[float]

COLUMNS: tuple[str, ...] = (
    "step",        # 0 for the first decision, then the number of steps learned
    "time",        # Unix time (s) at which this row's decision (action, param) was taken
    "prev_action",  # the decision executed at this step (1-based action) ...
    "prev_param",  # ... and its parameter
    "reward",      # the reward of this step (0 in row 0)
    "action",      # the decision taken after learning from this step (executed next)
    "param",
    "beta",        # softmax inverse temperature of that decision
    "sigma",       # exploration width of its parameter
    "meta",        # the meta-parameter m1 (Eq. 7 of the seed paper), models that use it
    "meta2",       # the meta-parameter m2 (model meta-2)
    "e_hat",       # engagement estimate of this step (head pose), empty if not estimated
    "e_hat_low",   # its confidence interval
    "e_hat_high",
    "target_yaw",  # yaw (degrees) of the object pointed at during this step
    "yaws",        # this step's head-yaw samples (degrees), ';'-separated
    "features",    # state features of the new decision, ';'-separated (empty: the default)
)
"""Default columns of a session log, in file order."""
REQUIRED: tuple[str, ...] = ("step", "prev_action", "prev_param", "reward")
"""What every record must hold (what ``engagerl replay --log`` reads, and the step)."""
LIST_SEPARATOR = ";"


def _cell(name: str, value: object) -> str:
    """One value as CSV text that reads back exactly (floats through repr)."""
    t = type(value)  # the common cases first: the ABC checks below cost microseconds
    if t is float:
        x = float(value)  # type: ignore[arg-type]
        return repr(x) if math.isfinite(x) or math.isnan(x) else ("inf" if x > 0 else "-inf")
    if t is int:
        return str(value)
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        x = float(value)
        return repr(x) if math.isfinite(x) or math.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(value, str):
        if "\n" in value or "\r" in value:
            raise UsageError(f"session log column {name!r}: text must not hold line breaks")
        return value
    if isinstance(value, Sequence):
        if not all(isinstance(v, numbers.Real) for v in value):
            raise UsageError(f"session log column {name!r}: a list must hold numbers only")
        return LIST_SEPARATOR.join(_cell(name, float(v)) for v in value)
    raise UsageError(f"session log column {name!r}: {type(value).__name__} is not a number, "
                     "text or list of numbers")


_sync = getattr(os, "fdatasync", os.fsync)


class SessionLog:
    """An append-only, crash-safe CSV log of one session (see the module docstring).

    Opening an existing log recovers it: a partial last line (a crash during an append) is
    cut off, every complete line is kept, and new records are appended after them. The file
    is locked against a second writer. ``columns`` fixes the header of a new log; an existing
    log must have the same header.
    """

    def __init__(self, path: str | os.PathLike[str], columns: Sequence[str] = COLUMNS) -> None:
        self.path = Path(path)
        self.columns = tuple(columns)
        missing = [c for c in REQUIRED if c not in self.columns]
        if missing or len(set(self.columns)) != len(self.columns):
            raise UsageError(f"session log columns must be distinct and include "
                             f"{', '.join(REQUIRED)}")
        self._header = self._line(dict(zip(self.columns, self.columns, strict=True)))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        created = not self.path.exists()
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o666)
        try:
            self._lock()
            self.recovered_bytes = 0
            """bytes of a partial last line cut off when the log was opened"""
            self.rows = self._recover()
            """complete data rows in the log (the header not counted)"""
        except BaseException:
            os.close(self._fd)
            raise
        if created:
            fsync_dir(self.path.parent)

    # -- opening -------------------------------------------------------------------------
    def _lock(self) -> None:
        if fcntl is None:  # pragma: no cover
            return
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise UsageError(f"session log {str(self.path)!r} is open for writing in another "
                             "process; close that one first") from None

    def _recover(self) -> int:
        size = os.fstat(self._fd).st_size
        data = os.pread(self._fd, size, 0) if size else b""
        end = data.rfind(b"\n") + 1  # everything after the last newline is a partial line
        if end < size:
            os.ftruncate(self._fd, end)
            self.recovered_bytes = size - end
            data = data[:end]
        if not data:
            self._write(self._header)
            return 0
        first, _, rest = data.partition(b"\n")
        if first + b"\n" != self._header:
            found = first.decode("utf-8", "replace")[:200]
            raise UsageError(f"{str(self.path)!r} is not a session log with columns "
                             f"{','.join(self.columns)} (its header is {found!r})")
        if self.recovered_bytes:
            _sync(self._fd)
        return rest.count(b"\n")

    # -- writing -------------------------------------------------------------------------
    def _line(self, record: Mapping[str, object]) -> bytes:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(
            ["" if record.get(c) is None else _cell(c, record[c]) for c in self.columns])
        return buf.getvalue().encode("utf-8")

    def _write(self, line: bytes) -> None:
        """Write one line in a single call and sync; on failure leave the file as it was."""
        before = os.fstat(self._fd).st_size
        try:
            n = os.write(self._fd, line)
            if n != len(line):
                raise OSError(f"short write to {self.path} ({n} of {len(line)} bytes)")
            _sync(self._fd)
        except OSError:
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, before)
                _sync(self._fd)
            raise

    def append(self, record: Mapping[str, Value | None]) -> int:
        """Write one step; when this returns, it is on disk. Returns its row index.

        ``record`` maps column names to numbers, text or lists of numbers (a list is written
        ';'-separated); a column left out, or None, is empty. An unknown column, a missing
        required one (:data:`REQUIRED`) or a non-finite reward or parameter raises
        :class:`UsageError`, and nothing is written. A failed write (a full disk) raises
        ``OSError`` and leaves the log as it was.
        """
        if self._fd < 0:
            raise UsageError(f"session log {str(self.path)!r} is closed")
        unknown = [k for k in record if k not in self.columns]
        if unknown:
            raise UsageError(f"unknown session log column(s) {', '.join(map(str, unknown))}; "
                             f"columns: {', '.join(self.columns)}")
        absent = [c for c in REQUIRED if record.get(c) is None]
        if absent:
            raise UsageError(f"a session log record needs {', '.join(absent)}")
        a = record["prev_action"]
        if isinstance(a, bool) or not isinstance(a, numbers.Integral) or int(a) < 1:
            raise UsageError(f"session log column 'prev_action' must be an action number "
                             f">= 1, not {a!r}")
        for c in ("prev_param", "reward"):
            try:
                ok = math.isfinite(float(record[c]))
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise UsageError(f"session log column {c!r} must be a finite number, "
                                 f"not {record[c]!r}")
        self._write(self._line(record))
        self.rows += 1
        return self.rows - 1

    def truncate(self, rows: int) -> None:
        """Keep only the first ``rows`` data rows (durably): to bring a log that ran ahead
        of a saved agent state back to it."""
        if not 0 <= rows <= self.rows:
            raise UsageError(f"cannot keep {rows} rows of a log of {self.rows}")
        size = os.fstat(self._fd).st_size
        data = os.pread(self._fd, size, 0)
        end = 0
        for _ in range(rows + 1):  # the header, then `rows` lines
            end = data.index(b"\n", end) + 1
        os.ftruncate(self._fd, end)
        _sync(self._fd)
        self.rows = rows

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)  # also releases the lock
            self._fd = -1

    def __enter__(self) -> SessionLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()


def agent_record(agent: OnlineAgent, executed: Decision | None, reward: float | None, *,
                 time: float | None = None, e_hat: float | None = None,
                 interval: tuple[float, float] | None = None,
                 target_yaw: float | None = None,
                 yaws: Sequence[float] | None = None) -> dict[str, Value | None]:
    """The session-log record of the step the agent has just learned (or of its first
    decision, with ``executed`` and ``reward`` None).

    ``executed`` is the decision the robot carried out in this step (what the previous
    ``act``/``learn`` returned) and ``reward`` its reward; the new decision, β, σ and the
    meta-parameter are read off the agent. ``time`` (default: now) is when the new decision
    was taken; the head-pose fields are those of this step's trial, when it was estimated.
    """
    decision = agent.decision
    if decision is None:
        raise UsageError("the agent has taken no decision yet: call act() first")
    if (executed is None) != (reward is None):
        raise UsageError("give both the executed decision and its reward, or neither "
                         "(the first row)")
    first = executed is None
    prev = decision if executed is None else executed
    lo, hi = interval if interval is not None else (None, None)
    return {
        "step": agent.step,
        "time": _time.time() if time is None else float(time),
        "prev_action": prev.action,
        "prev_param": prev.param,
        "reward": 0.0 if first else float(reward),  # type: ignore[arg-type]
        "action": decision.action,
        "param": decision.param,
        "beta": agent.beta,
        "sigma": agent.sigma,
        "meta": agent.meta if agent.model.needs_m1 else None,
        "meta2": agent.meta2 if agent.model.needs_m2 else None,
        "e_hat": e_hat,
        "e_hat_low": lo,
        "e_hat_high": hi,
        "target_yaw": target_yaw,
        "yaws": None if yaws is None else [float(y) for y in yaws],
        "features": None if agent.features == agent.default_features else agent.features,
    }


def catch_up(agent: OnlineAgent, rows: Sequence[Mapping[str, str]]) -> int:
    """Bring an agent restored from an older checkpoint up to the end of its session log.

    The agent is deterministic given its rewards (its random streams are counter-based), so
    learning again from the rewards logged after ``agent.step`` gives the very agent that wrote
    the log, bit for bit: a session may save its state only now and then, and rely on the log
    (an append costs far less than a durable state file) for the steps between. Each row's
    decisions are checked against the log (``prev_action``/``prev_param`` against the agent's
    pending decision, then ``action``/``param`` against the one it takes); a mismatch, or a log
    shorter than the checkpoint, raises :class:`UsageError`. ``rows``: from
    :func:`read_session_log`. Returns the number of steps learned.
    """
    start = agent.step
    if len(rows) < start + 1:
        raise UsageError(f"the session log has {len(rows)} rows but the agent state is at step "
                         f"{start}: the log is behind the state (or belongs to another session)")
    if agent.decision is None:
        agent.act(_row_features(rows[0], 0))
    _check(rows[start], start, agent.decision, "action", "param")
    for t in range(start + 1, len(rows)):
        row = rows[t]
        _check(row, t, agent.decision, "prev_action", "prev_param")
        try:
            r = float(row["reward"])
        except (KeyError, TypeError, ValueError):
            raise UsageError(f"session log row {t}: reward {row.get('reward')!r} is not a "
                             "number") from None
        agent.learn(r, _row_features(row, t))
        _check(row, t, agent.decision, "action", "param")
    return len(rows) - 1 - start


def _row_features(row: Mapping[str, str], t: int) -> list[float] | None:
    cell = row.get("features") or ""
    try:
        return list(iter_list(cell)) or None
    except ValueError:
        raise UsageError(f"session log row {t}: features {cell!r} are not numbers") from None


def _check(row: Mapping[str, str], t: int, decision: Decision | None, a_col: str, p_col: str
           ) -> None:
    try:
        logged = (int(row[a_col]), float(row[p_col]))
    except (KeyError, TypeError, ValueError):
        raise UsageError(f"session log row {t}: {a_col}/{p_col} missing or not numbers") from None
    mine = None if decision is None else (decision.action, decision.param)
    if mine != logged:
        raise UsageError(f"session log row {t}: the log's {a_col}, {p_col} = {logged} but the "
                         f"agent's decision is {mine}: the state and the log are not of one "
                         "session")


def read_session_log(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """The complete rows of a session log, as text by column (a partial last line, left by
    a crash, is ignored as opening the log would cut it). Missing file or no ``step`` /
    ``prev_action`` column: :class:`UsageError`."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise UsageError(f"session log {str(p)!r} does not exist") from None
    except OSError as exc:
        raise UsageError(f"cannot read session log {str(p)!r}: {exc.strerror}") from None
    text = data[: data.rfind(b"\n") + 1].decode("utf-8", "replace")
    reader = csv.DictReader(io.StringIO(text, newline=""))
    try:
        header = reader.fieldnames or []
        missing = [c for c in ("step", "prev_action") if c not in header]
        if missing:
            raise UsageError(f"{str(p)!r} is not a session log: no column(s) "
                             f"{', '.join(missing)}")
        rows = []
        for row in reader:
            if None in row:  # more cells than the header has columns
                raise UsageError(f"{p} line {reader.line_num}: {len(header) + len(row[None])} "
                                 f"cells, but the header has {len(header)} columns")
            rows.append(row)
    except csv.Error as exc:
        raise UsageError(f"{p} line {reader.line_num}: not CSV ({exc})") from None
    return rows


def iter_list(cell: str) -> Iterator[float]:
    """The numbers of a list cell (``yaws``)."""
    for part in cell.split(LIST_SEPARATOR):
        if part:
            yield float(part)
