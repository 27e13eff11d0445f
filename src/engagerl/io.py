"""Safe file output: atomic writes with the umask's mode, output checks before work, locks.

Every command of the project writes through this module, so that

* a file appears whole or not at all (written to a temporary file beside it, then renamed);
* it gets the mode the user's umask gives (0644 under umask 022), as ``open`` would;
* an output location is checked before any computing starts (:func:`check_output_file`,
  :func:`check_output_dir`): a directory where a file is expected, a file where a directory
  is expected, a missing or unwritable directory, or an output that is one of the inputs,
  is a :class:`~engagerl.errors.UsageError` with one line that says what to do;
* a directory that one process fills (a sweep's results) is held with :class:`DirLock`, and
  temporary files carry their writer's pid, so that clean-up removes only files that no live
  process owns (:func:`stale_temp_files`).
"""

from __future__ import annotations

import contextlib
import csv
import errno
import fcntl
import os
import re
import secrets
from collections.abc import Generator, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO

import numpy as np

from engagerl.errors import UsageError
from engagerl.limits import MAX_LINE_BYTES, MAX_TEXT_BYTES, format_bytes

# Temporary files are named ".<target name>.<pid>-<random>.tmp" beside their target.
_TEMP_RE = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)-[0-9a-f]{8}\.tmp$")
LOCK_NAME = ".engagerl.lock"


def umask() -> int:
    """The process's umask, read without changing it where the system allows."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    old = os.umask(0o022)  # pragma: no cover - systems without /proc
    os.umask(old)
    return old


def file_mode() -> int:
    """The mode ``open(path, "w")`` would give a new file: 0o666 less the umask."""
    return 0o666 & ~umask()


def temp_name(target: Path) -> Path:
    """A fresh temporary path beside `target` that names this process as its writer."""
    return target.with_name(f".{target.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")


def pid_alive(pid: int) -> bool:
    """Whether a process with this pid exists (on this machine)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def stale_temp_files(directory: str | os.PathLike[str]) -> list[Path]:
    """Temporary files of :func:`atomic_path` in `directory` whose writer is no longer alive.

    Files that do not follow this module's naming are never listed: they are not ours.
    """
    out = []
    with contextlib.suppress(FileNotFoundError, NotADirectoryError):
        for entry in os.scandir(directory):
            m = _TEMP_RE.match(entry.name)
            if m and entry.is_file(follow_symlinks=False) and not pid_alive(int(m["pid"])):
                out.append(Path(entry.path))
    return sorted(out)


def fsync_dir(directory: str | os.PathLike[str]) -> None:
    """Make a rename or a new file in `directory` durable (where the system supports it)."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError as exc:  # pragma: no cover - some file systems refuse fsync on a directory
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP):
            raise
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], *, durable: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it is renamed onto `path`.

    The file gets the umask's mode. With ``durable=True`` the data and the rename are
    fsynced before the context exits, so a crash after it cannot lose the file.
    On any exception (including KeyboardInterrupt) the temporary file is removed.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(target)
    try:
        yield tmp
        if not tmp.exists():  # the caller wrote nothing: an empty file, as open("w") gives
            tmp.touch()
        os.chmod(tmp, file_mode())
        if durable:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, target)
        if durable:
            fsync_dir(target.parent)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w", *, durable: bool = False
                ) -> Iterator[IO]:
    """``open`` for writing, atomically (see :func:`atomic_path`)."""
    with atomic_path(path, durable=durable) as tmp, open(
            tmp, mode, newline="" if "b" not in mode else None,
            encoding=None if "b" in mode else "utf-8") as fh:
        yield fh


def write_csv_atomic(path: str | os.PathLike[str], columns: Mapping[str, Sequence | np.ndarray]
                     ) -> None:
    """Write equal-length columns as CSV (floats with full precision)."""
    names = list(columns)
    cols = [np.asarray(columns[n]) for n in names]
    with atomic_open(path) as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in zip(*cols, strict=True):
            w.writerow([repr(float(x)) if isinstance(x, (float, np.floating)) else
                        (int(x) if isinstance(x, (np.integer,)) else x) for x in row])


# ---------------------------------------------------------------------------
# Checks before work.

def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _probe_writable(directory: Path, what: str, path: str | os.PathLike[str]) -> None:
    """Create and remove a file in `directory`: the one check that sees read-only mounts,
    immutable directories and permissions alike (root passes permission bits)."""
    probe = directory / f".engagerl-probe.{os.getpid()}-{secrets.token_hex(4)}.tmp"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        reason = {errno.EROFS: "is on a read-only file system",
                  errno.ENOSPC: "is on a full disk",
                  errno.EDQUOT: "is over its disk quota"}.get(
            exc.errno or 0, "is not writable" + (f" ({exc.strerror})" if exc.strerror else ""))
        raise UsageError(f"{what} {path}: the directory {directory} {reason}; "
                         "choose another location") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def _existing_ancestor(p: Path) -> Path:
    a = p
    while not a.exists():
        if a.parent == a:
            break
        a = a.parent
    return a


def check_output_file(path: str | os.PathLike[str], *, inputs: Iterable[str | os.PathLike[str]]
                      = (), what: str = "--out", create_parents: bool = False) -> Path:
    """Check, before any work, that a file can be written at `path`.

    Refused (:class:`UsageError`, one line): a directory at `path`; an output that is one of
    `inputs` (it would be overwritten); a parent that does not exist (unless
    ``create_parents``), is not a directory, or cannot be written.
    """
    p = Path(path)
    if str(path) == "" or p.name in ("", ".", ".."):
        raise UsageError(f"{what} {str(path)!r} is not a file name")
    if p.is_dir():
        raise UsageError(f"{what} {path} is a directory; give a file name inside it, "
                         f"e.g. {p / 'out.csv'}")
    for inp in inputs:
        if _same_file(p, Path(inp)) or p.resolve() == Path(inp).resolve():
            raise UsageError(f"{what} {path} is the input file {inp}: writing it would destroy "
                             "the input; choose another output name")
    parent = p.parent
    if not parent.exists():
        anc = _existing_ancestor(parent)
        if not anc.is_dir():
            raise UsageError(f"{what} {path}: {anc} is a file, not a directory")
        if not create_parents:
            raise UsageError(f"{what} {path}: the directory {parent} does not exist; "
                             "create it first")
        _probe_writable(anc, what, path)
        return p
    if not parent.is_dir():
        raise UsageError(f"{what} {path}: {parent} is a file, not a directory")
    _probe_writable(parent, what, path)
    return p


def check_png_name(path: str | os.PathLike[str], *, what: str) -> None:
    """Refuse an image output whose name does not end in ``.png`` (the file is a PNG whatever
    its name, and a viewer goes by the name)."""
    if Path(path).suffix.lower() != ".png":
        raise UsageError(f"{what} {path}: the image is written as PNG; give a name ending in "
                         ".png")


def check_output_dir(path: str | os.PathLike[str], *, what: str = "--out") -> Path:
    """Check, before any work, that `path` is, or can be created as, a writable directory.

    Refused: an existing file at `path` (or at one of its parents), an unwritable location.
    Nothing is created.
    """
    p = Path(path)
    if str(path) == "":
        raise UsageError(f"{what} must not be empty")
    if p.exists() and not p.is_dir():
        raise UsageError(f"{what} {path} is an existing file; give a directory "
                         "(it will be created if it does not exist)")
    anc = _existing_ancestor(p)
    if not anc.is_dir():
        raise UsageError(f"{what} {path}: {anc} is a file, not a directory")
    _probe_writable(anc, what, path)
    return p


def check_input_file(path: str | os.PathLike[str], *, what: str = "--log") -> Path:
    """Check that `path` is an existing, readable, regular file (one line otherwise)."""
    p = Path(path)
    if not p.exists():
        raise UsageError(f"{what} {path} does not exist")
    if p.is_dir():
        raise UsageError(f"{what} {path} is a directory; give a file")
    if not os.access(p, os.R_OK):
        raise UsageError(f"{what} {path} is not readable")
    return p


def read_text(path: str | os.PathLike[str], *, what: str = "file",
              max_bytes: int = MAX_TEXT_BYTES) -> str:
    """A text file's content as UTF-8 (a byte-order mark is dropped); a binary or
    undecodable file, or one over ``max_bytes``, is a one-line :class:`UsageError`."""
    p = check_input_file(path, what=what)
    size = p.stat().st_size
    if size > max_bytes:
        raise UsageError(f"{what} {path} is {format_bytes(size)}, more than the "
                         f"{format_bytes(max_bytes)} such a file can be; is it the right file?")
    data = p.read_bytes()
    if b"\x00" in data:
        raise UsageError(f"{what} {path} is a binary file (it contains NUL bytes), not text")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise UsageError(f"{what} {path} is not UTF-8 text (byte {exc.start})") from None


def iter_text_lines(path: str | os.PathLike[str], *, what: str = "file",
                    max_line: int = MAX_LINE_BYTES) -> Generator[str, None, None]:
    """The lines of a UTF-8 text file, each with its line ending, read one at a time so that
    memory stays bounded whatever the file holds (``csv.reader`` takes the iterator).

    A byte-order mark at the start is dropped (spreadsheet programs write one). Refused with
    one line naming the file and the line (:class:`UsageError`), when it is met: a line
    longer than ``max_line`` bytes (a 50 MB line, a sparse file with no line break), a NUL
    byte (a binary file), bytes that are not UTF-8.
    """
    p = check_input_file(path, what=what)
    with p.open("rb") as fh:
        for number, raw in enumerate(iter(lambda: fh.readline(max_line + 1), b""), start=1):
            if b"\x00" in raw:  # first: a sparse file is NULs without a line break
                raise UsageError(f"{what} {path} is a binary file (line {number} holds NUL "
                                 "bytes), not text")
            if len(raw) > max_line and not raw.endswith(b"\n"):
                raise UsageError(f"{what} {path} line {number} is longer than "
                                 f"{format_bytes(max_line)}; is it the right file?")
            if number == 1:
                raw = raw.removeprefix(b"\xef\xbb\xbf")
            try:
                yield raw.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise UsageError(f"{what} {path} line {number} is not UTF-8 text (byte "
                                 f"{exc.start} of the line)") from None


# ---------------------------------------------------------------------------
# Locks.

class DirLock:
    """An exclusive lock on a directory, held by one process at a time.

    ``with DirLock(d):`` takes an ``flock`` on ``d/.engagerl.lock`` (creating ``d``) and
    writes the holder's pid into it; a second holder is refused with a
    :class:`UsageError` naming the pid that holds it. The operating system releases the
    lock when its holder exits, however it exits, so a crashed holder never blocks.
    """

    def __init__(self, directory: str | os.PathLike[str], *, what: str = "--out") -> None:
        self.directory = Path(directory)
        self.what = what
        self._fd: int | None = None

    @property
    def path(self) -> Path:
        return self.directory / LOCK_NAME

    def acquire(self) -> DirLock:
        self.directory.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, file_mode())
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            pid = holder_pid(self.directory)
            who = f"pid {pid}" if pid else "another process"
            raise UsageError(f"{self.what} {self.directory} is in use by {who} "
                             "(another engagerl command writing there); wait for it to finish "
                             "or choose another directory") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            with contextlib.suppress(OSError):
                fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def __enter__(self) -> DirLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def holder_pid(directory: str | os.PathLike[str]) -> int | None:
    """The pid recorded by the last holder of ``directory``'s lock, if any."""
    try:
        text = (Path(directory) / LOCK_NAME).read_text(encoding="ascii").strip()
        return int(text) if text else None
    except (OSError, ValueError):
        return None
