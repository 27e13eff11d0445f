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

Many logs open in one process (a server's sessions) can share a :class:`LogPool`: at most
its ``size`` of them hold a file descriptor at once, the least recently used being closed
to open another, and a log whose descriptor was closed opens its file again (in append
mode, locked again, checked to be the very file of the size it left) before its next
append. Its rows, index and chain digest stay in memory, so the chain goes on across a
close and the guarantees above do not change.

Every line is chained to the one before: its last cell, ``chain``, is a short digest of the
previous line's digest and of this line's other cells (:func:`chain_digest`), so opening a
log refuses, in one line naming the file and the line, a line that was edited, deleted,
reordered or cut. A log written before the chain existed (no ``chain`` column) is rewritten
once with the column, its old lines' cells empty, and chained from its end: the first new
line's digest covers every line before it.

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
import hashlib
import io
import math
import numbers
import os
import threading
import time as _time
from collections import OrderedDict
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
    "chain",       # digest of the previous line's chain and this line's other cells
)
"""Default columns of a session log, in file order."""
REQUIRED: tuple[str, ...] = ("step", "prev_action", "prev_param", "reward")
"""What every record must hold (what ``engagerl replay --log`` reads, and the step)."""
LIST_SEPARATOR = ";"
CHAIN = "chain"
"""The chain column: when a log has it, it is its last column."""
INDEX_EVERY = 1024
"""rows between two entries of a log's in-memory index (byte offset and chain digest), so
that any row is found by reading at most this many lines"""
_BLOCK = 1 << 20


def chain_digest(previous: bytes, content: bytes) -> bytes:
    """The chain cell of a line: 16 hex digits of BLAKE2b over the previous line's digest
    (for the first data row: :func:`seed_digest`) and the line's bytes before its chain cell
    (without the comma that precedes it)."""
    return hashlib.blake2b(previous + b"\n" + content, digest_size=8).hexdigest().encode()


def seed_digest(seed: str, header: bytes) -> bytes:
    """The digest that the first data row of a log chains from: of ``seed`` (a session id,
    or empty) and of the header line."""
    return hashlib.blake2b(b"engagerl-session-log\n" + seed.encode("utf-8") + b"\n" + header,
                           digest_size=8).hexdigest().encode()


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
    log must have the same header (or, when ``columns`` ends with ``chain``, the same header
    without it: a log written before the chain, which is rewritten once with the column).

    With the ``chain`` column (the default columns have it), opening the log reads it once,
    in blocks of 1 MiB, and checks every line's digest (``chain_seed``: what the first line
    chains from, e.g. a session id): an edited, deleted, reordered or cut line is refused with
    :class:`UsageError` naming the file and the line. :attr:`digest` is then the digest of the
    last line, and :meth:`view` reads any rows without reading the whole file.
    """

    def __init__(self, path: str | os.PathLike[str], columns: Sequence[str] = COLUMNS, *,
                 chain_seed: str = "", pool: LogPool | None = None) -> None:
        self.path = Path(path)
        self.columns = tuple(columns)
        missing = [c for c in REQUIRED if c not in self.columns]
        if missing or len(set(self.columns)) != len(self.columns):
            raise UsageError(f"session log columns must be distinct and include "
                             f"{', '.join(REQUIRED)}")
        if CHAIN in self.columns[:-1]:
            raise UsageError(f"the session log column {CHAIN!r} must be the last one")
        self.chained = self.columns[-1] == CHAIN
        self._header = self._line(dict(zip(self.columns, self.columns, strict=True)))
        self._seed = seed_digest(chain_seed, self._header)
        self.digest = self._seed
        """the chain digest of the last line (before any line: the seed's)"""
        self.first_chained: int | None = None
        """the first data row that carries a chain digest (None: none does; the rows before
        it were written before the chain existed)"""
        self._offsets: list[int] = []  # byte offset of rows 0, INDEX_EVERY, 2 INDEX_EVERY, ...
        self._digests: list[bytes] = []  # the chain digest before each of them
        self.size = 0
        """bytes in the file (its complete lines)"""
        self._fd = -1
        self._pool = pool
        self._suspended = False  # the pool closed the descriptor; the next use reopens it
        self._busy = 0  # uses in progress (under the pool's lock): not to be closed now
        self._file: tuple[int, int] = (0, 0)  # (st_dev, st_ino) of the file, to reopen it
        self.recovered_bytes = 0
        """bytes of a partial last line cut off when the log was opened"""
        self.migrated = False
        """the log was written before the chain column and has just been given it"""
        self.rows = 0
        """complete data rows in the log (the header not counted)"""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._using():
            self._open()

    def _open(self) -> None:
        created = not self.path.exists()
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o666)
        try:
            self._lock()
            self.rows = self._recover()
            st = os.fstat(self._fd)
            self._file = (st.st_dev, st.st_ino)
        except BaseException:
            self.close()  # or __del__ would close the number again, maybe another file's
            raise
        if created:
            fsync_dir(self.path.parent)

    def _using(self) -> contextlib.AbstractContextManager[None]:
        """Hold the descriptor open (reopening it if its pool closed it) for one use."""
        if self._pool is None:
            return contextlib.nullcontext()
        return self._pool.use(self)

    def _suspend(self) -> None:
        """Close the descriptor (its pool's doing); the log reopens the file when used."""
        if self._fd >= 0:
            os.close(self._fd)  # also releases the lock
            self._fd = -1
            self._suspended = True

    def _resume(self) -> None:
        """Open the file again after :meth:`_suspend`: append mode, locked, and refused in
        one line if it is no longer the file it was, of the size it had."""
        fd = os.open(self.path, os.O_RDWR | os.O_APPEND)
        self._fd = fd
        try:
            self._lock()
            st = os.fstat(fd)
            if (st.st_dev, st.st_ino) != self._file or st.st_size != self.size:
                raise UsageError(f"{self.path}: the log was replaced or changed by another "
                                 f"program while this one had it closed (now {st.st_size} "
                                 f"bytes, {self.size} written here); {RECOVER}")
        except BaseException:
            os.close(fd)
            self._fd = -1
            raise
        self._suspended = False

    # -- opening -------------------------------------------------------------------------
    def _lock(self) -> None:
        if fcntl is None:  # pragma: no cover
            return
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise UsageError(f"session log {str(self.path)!r} is open for writing in another "
                             "process; close that one first") from None

    def _complete_end(self, size: int) -> int:
        """The offset just after the file's last newline (0: none)."""
        pos = size
        while pos > 0:
            start = max(0, pos - 65536)
            block = os.pread(self._fd, pos - start, start)
            k = block.rfind(b"\n")
            if k >= 0:
                return start + k + 1
            pos = start
        return 0

    def _recover(self) -> int:
        size = os.fstat(self._fd).st_size
        end = self._complete_end(size)  # everything after the last newline: a partial line
        if end < size:
            os.ftruncate(self._fd, end)
            self.recovered_bytes = size - end
        if end == 0:
            self._write(self._header)
            self.size = len(self._header)
            self._offsets, self._digests = [self.size], [self._seed]
            return 0
        first = os.pread(self._fd, len(self._header), 0)
        if first != self._header:
            first = os.pread(self._fd, min(end, 65536), 0).partition(b"\n")[0] + b"\n"
            legacy = self._header[: -len(CHAIN) - 2] + b"\n" if self.chained else None
            if first != legacy:
                found = first[:-1].decode("utf-8", "replace")[:200]
                raise UsageError(f"{str(self.path)!r} is not a session log with columns "
                                 f"{','.join(self.columns)} (its header is {found!r})")
            end = self._migrate(end)
        if self.recovered_bytes:
            _sync(self._fd)
        self.size = end
        return self._scan(len(self._header), end)

    def _migrate(self, end: int) -> int:
        """Rewrite a log written before the chain column with the column (its old lines'
        cells empty), atomically and durably; the file is then the new one. Returns its
        size."""
        tmp = self.path.with_name(f".{self.path.name}.chain.tmp")
        old_header = self._header[: -len(CHAIN) - 2] + b"\n"
        size = len(self._header)
        with open(tmp, "wb") as out:
            out.write(self._header)
            pos, rest = len(old_header), b""
            while pos < end:
                block = os.pread(self._fd, min(_BLOCK, end - pos), pos)
                pos += len(block)
                lines = (rest + block).split(b"\n")
                rest = lines.pop()
                data = b"".join(line + b",\n" for line in lines)
                out.write(data)
                size += len(data)
            out.flush()
            os.fsync(out.fileno())
        new_fd = os.open(tmp, os.O_RDWR | os.O_APPEND)
        try:
            if fcntl is not None:
                fcntl.flock(new_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            os.rename(tmp, self.path)
            fsync_dir(self.path.parent)
        except BaseException:
            os.close(new_fd)
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        os.close(self._fd)
        self._fd = new_fd
        self.migrated = True
        return size

    def _scan(self, start: int, end: int) -> int:
        """Check every line's chain digest from byte ``start`` to ``end`` (reading blocks of
        1 MiB), build the row index; returns the number of rows."""
        digest, row, pos, rest = self._seed, 0, start, b""
        offsets, digests = self._offsets, self._digests
        offsets.clear()
        digests.clear()
        line_at = start
        while pos < end:
            block = os.pread(self._fd, min(_BLOCK, end - pos), pos)
            pos += len(block)
            lines = (rest + block).split(b"\n")
            rest = lines.pop()
            for line in lines:
                if row % INDEX_EVERY == 0:
                    offsets.append(line_at)
                    digests.append(digest)
                if self.chained:
                    digest = self._follow(line, digest, row)
                row += 1
                line_at += len(line) + 1
        if row % INDEX_EVERY == 0:
            offsets.append(line_at)
            digests.append(digest)
        self.digest = digest
        return row

    def _follow(self, line: bytes, digest: bytes, row: int) -> bytes:
        """The digest after data row ``row`` (a line without its newline), checked against
        its chain cell."""
        content, comma, cell = line.rpartition(b",")
        where = f"{self.path} line {row + 2}"
        if not comma:
            raise UsageError(f"{where}: not a line of this log (no cells): the line is damaged"
                             f"; {RECOVER}")
        new = chain_digest(digest, content)
        if cell == b"":
            if self.first_chained is not None:
                raise UsageError(f"{where}: the line has no chain digest but the lines before "
                                 f"it have: it was edited or cut; {RECOVER}")
        elif cell != new:
            raise UsageError(f"{where}: its chain digest does not follow from the line before "
                             "(this line was edited or cut, or a line before it was deleted or "
                             f"moved); {RECOVER}")
        elif self.first_chained is None:
            self.first_chained = row
        return new

    # -- reading ---------------------------------------------------------------------------
    def view(self) -> LogView:
        """What a reader needs to read this log's rows (in any thread, without the writer's
        lock, while appends go on): the rows and bytes complete now and the row index."""
        return LogView(self.path, self.columns, self.rows, self.size,
                       tuple(self._offsets), self.chained)

    def digest_at(self, row: int) -> bytes:
        """The chain digest after data row ``row`` (``-1``: the seed's)."""
        if not -1 <= row < self.rows:
            raise UsageError(f"row {row} is not in a log of {self.rows} rows")
        if row == self.rows - 1:
            return self.digest
        k = (row + 1) // INDEX_EVERY
        digest = self._digests[k]
        first = k * INDEX_EVERY
        if self.chained:
            for line in self.view().lines(first, row + 1):
                digest = chain_digest(digest, line.rpartition(b",")[0])
        return digest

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
                raise OSError(f"short write to the session log ({n} of {len(line)} bytes)")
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
        required one (:data:`REQUIRED`), a ``chain`` (computed here) or a non-finite reward
        or parameter raises :class:`UsageError`, and nothing is written. A failed write (a
        full disk) raises ``OSError`` and leaves the log as it was.
        """
        if self._fd < 0 and not self._suspended:
            raise UsageError("the session log is closed")
        unknown = [k for k in record if k not in self.columns or k == CHAIN]
        if unknown:
            raise UsageError(f"unknown session log column(s) {', '.join(map(str, unknown))}; "
                             f"columns: {', '.join(c for c in self.columns if c != CHAIN)}")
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
        line = self._line(record)
        digest = self.digest
        if self.chained:  # the row ends with its empty chain cell: ",\n"
            content = line[:-2]
            digest = chain_digest(self.digest, content)
            line = content + b"," + digest + b"\n"
        before = self.size
        with self._using():
            self._write(line)
        self.size = before + len(line)
        self.digest = digest
        if self.chained and self.first_chained is None:
            self.first_chained = self.rows
        self.rows += 1
        if self.rows % INDEX_EVERY == 0:
            self._offsets.append(self.size)
            self._digests.append(digest)
        return self.rows - 1

    def truncate(self, rows: int) -> None:
        """Keep only the first ``rows`` data rows (durably): to bring a log that ran ahead
        of a saved agent state back to it."""
        if not 0 <= rows <= self.rows:
            raise UsageError(f"cannot keep {rows} rows of a log of {self.rows}")
        end = self.view().offset(rows)
        digest = self.digest_at(rows - 1)
        with self._using():
            os.ftruncate(self._fd, end)
            _sync(self._fd)
        self.rows, self.size, self.digest = rows, end, digest
        keep = rows // INDEX_EVERY + 1
        del self._offsets[keep:]
        del self._digests[keep:]
        if self.first_chained is not None and self.first_chained >= rows:
            self.first_chained = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.discard(self)
        elif self._fd >= 0:
            os.close(self._fd)  # also releases the lock
            self._fd = -1
        self._suspended = False

    def __enter__(self) -> SessionLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()


RECOVER = "see docs/robot.md, 'What is durable, and restarts'"


class LogPool:
    """At most ``size`` :class:`SessionLog` descriptors open at once among the logs given
    this pool: using a closed log (an append, a truncate, the opening) first closes the
    least recently used log not in use, and waits when all ``size`` are in use. Thread-safe;
    a thread uses one log at a time."""

    def __init__(self, size: int) -> None:
        if size < 1:
            raise UsageError(f"a log pool holds at least 1 open log, not {size}")
        self.size = size
        self._open: OrderedDict[SessionLog, None] = OrderedDict()  # least recent first
        self._cond = threading.Condition()

    def __len__(self) -> int:
        """logs holding a descriptor now"""
        return len(self._open)

    @contextlib.contextmanager
    def use(self, log: SessionLog) -> Iterator[None]:
        with self._cond:
            while log not in self._open and len(self._open) >= self.size:
                idle = next((x for x in self._open if x._busy == 0), None)
                if idle is None:
                    self._cond.wait()
                    continue
                del self._open[idle]
                idle._suspend()
            if log not in self._open and log._suspended:
                log._resume()  # raises (and the log stays closed) if the file is not its own
            self._open[log] = None
            self._open.move_to_end(log)
            log._busy += 1
        try:
            yield
        finally:
            with self._cond:
                log._busy -= 1
                if log._fd < 0:  # the opening failed, or the log was closed meanwhile
                    self._open.pop(log, None)
                self._cond.notify_all()

    def discard(self, log: SessionLog) -> None:
        """Close ``log`` for good and forget it."""
        with self._cond:
            self._open.pop(log, None)
            if log._fd >= 0:
                os.close(log._fd)
                log._fd = -1
            self._cond.notify_all()


class LogView:
    """Rows ``0 .. rows - 1`` of a session log as they were when :meth:`SessionLog.view` was
    taken: read by opening the file by name (so a reader never uses the writer's
    descriptor), seeking through the row index, and reading only the rows asked for."""

    def __init__(self, path: Path, columns: tuple[str, ...], rows: int, size: int,
                 offsets: tuple[int, ...], chained: bool) -> None:
        self.path, self.columns, self.rows, self.size = path, columns, rows, size
        self._offsets, self.chained = offsets, chained

    def offset(self, row: int) -> int:
        """The byte offset of data row ``row`` (``rows``: the end)."""
        if row >= self.rows:
            return self.size
        k = row // INDEX_EVERY
        pos = self._offsets[k]
        skip = row - k * INDEX_EVERY
        if skip:
            with open(self.path, "rb") as fh:
                fh.seek(pos)
                for _ in range(skip):
                    pos += len(fh.readline())
        return pos

    def lines(self, start: int, stop: int) -> list[bytes]:
        """The raw lines (without their newlines) of data rows ``start .. stop - 1``."""
        start, stop = max(0, start), min(stop, self.rows)
        if start >= stop:
            return []
        k = start // INDEX_EVERY
        first = self._offsets[k]
        last_k = -(-stop // INDEX_EVERY)
        end = self._offsets[last_k] if last_k < len(self._offsets) else self.size
        end = min(end, self.size)
        with open(self.path, "rb") as fh:
            fh.seek(first)
            data = fh.read(end - first)
        lines = data.split(b"\n")
        skip = start - k * INDEX_EVERY
        return lines[skip: skip + stop - start]

    def read(self, start: int, stop: int) -> list[dict[str, str]]:
        """Data rows ``start .. stop - 1`` as text by column (as :func:`read_session_log`)."""
        out = []
        names = self.columns
        for i, cells in enumerate(csv.reader(
                line.decode("utf-8", "replace") for line in self.lines(start, stop))):
            if len(cells) != len(names):
                raise UsageError(f"{self.path} line {start + i + 2}: {len(cells)} cells, but "
                                 f"the header has {len(names)} columns")
            out.append(dict(zip(names, cells, strict=True)))
        return out

    def rows_back(self, stop: int, block: int = INDEX_EVERY) -> Iterator[dict[str, str]]:
        """Data rows ``stop - 1``, ``stop - 2``, ... 0, last first, read ``block`` at a time."""
        while stop > 0:
            start = max(0, stop - block)
            yield from reversed(self.read(start, stop))
            stop = start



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
