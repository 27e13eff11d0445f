"""A sweep's results directory: the manifest, one Parquet file per finished chunk, resume.

Layout of ``DIR``::

    manifest.json                                   the resolved sweep, versions, seeds
    chunk-<start:09d>-<stop:09d>-<digest>.parquet   settings start..stop-1, one row each
    rejected/                                       chunk files that failed their check
    .engagerl.lock                                  held by the sweep process writing here

A chunk file is written under a temporary name, flushed to disk and renamed, so it exists
whole or not at all; its name carries its settings' range and the hash of their resolved
values (:meth:`engagerl.sweep.plan.Plan.digest`), and its schema metadata the sweep's
identity, that hash and a SHA-256 hash of its content (:func:`content_hash`).

Nothing is trusted by its name. Resuming checks every chunk file (:func:`check_chunk`: range,
name hash, identity, content hash, the setting indices and swept values recomputed from the
plan); a file that fails is moved to ``rejected/`` (never deleted) and its settings are run
again. ``analyze`` (:func:`load_results`) refuses a directory with a bad chunk file. The
manifest's ``sweep`` table must hash to its ``identity``, so an edited manifest is noticed.
Only the process that runs the sweep writes here, under :class:`engagerl.io.DirLock`.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import platform
import re
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from engagerl import __version__
from engagerl.errors import UsageError
from engagerl.io import atomic_path, fsync_dir, stale_temp_files
from engagerl.limits import check_memory
from engagerl.sweep.plan import Plan, WorkUnit
from engagerl.sweep.spec import Axis, Range, SweepSpec, identity_of
from engagerl.task import TaskConfig

MANIFEST = "manifest.json"
MANIFEST_FORMAT = "engagerl-sweep/1"
REJECTED = "rejected"
CHUNK_RE = re.compile(r"^chunk-(\d{9,})-(\d{9,})-([0-9a-f]{16})\.parquet$")
STAT_COLUMNS = ("engagement_mean", "engagement_std", "reward_mean", "reward_std")
RUNS_COLUMNS = ("engagement_runs", "reward_runs")
_HEX64 = re.compile(r"^[0-9a-f]{64}$")


@dataclass(frozen=True)
class ChunkFile:
    start: int
    stop: int
    digest: str
    path: Path


def chunk_name(start: int, stop: int, digest: str) -> str:
    return f"chunk-{start:09d}-{stop:09d}-{digest}.parquet"


def git_revision() -> str | None:
    """The git commit of the package's source tree (with '-dirty'), when it is a checkout."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--", "."],
                               capture_output=True, text=True, timeout=5, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{rev}-dirty" if dirty.strip() else rev


def _versions() -> dict[str, str]:
    import numba
    import pyarrow

    return {"engagerl": __version__, "python": platform.python_version(),
            "numpy": np.__version__, "numba": numba.__version__, "pyarrow": pyarrow.__version__}


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _std(x: np.ndarray) -> np.ndarray:
    """Per-row sample standard deviation (ddof 1); NaN where a setting has one run."""
    if x.shape[1] < 2:
        return np.full(x.shape[0], np.nan)
    return x.std(axis=1, ddof=1)


def content_hash(table: Any) -> str:
    """SHA-256 (hex) of a table's column names and values, bit for bit (NaN payloads
    included); list columns hash their offsets and their values."""
    import pyarrow as pa

    h = hashlib.sha256()

    def put(arr: Any) -> None:
        x = np.ascontiguousarray(arr.to_numpy(zero_copy_only=False))
        h.update(x.dtype.str.encode() + b"\0")
        h.update(x.tobytes())

    for name in table.column_names:
        col = table.column(name).combine_chunks()
        h.update(name.encode() + b"\0")
        if pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
            off = np.asarray(col.offsets, dtype=np.int64)
            h.update(b"list\0" + (off - off[0]).astype("<i8").tobytes())
            put(col.flatten())
        else:
            put(col)
    return h.hexdigest()


def expected_columns(plan: Plan) -> list[str]:
    return ["setting", *plan.names, "runs", *STAT_COLUMNS,
            *(RUNS_COLUMNS if plan.spec.store_runs else ())]


def check_chunk(plan: Plan, c: ChunkFile) -> tuple[str | None, Any]:
    """(None, table) for a sound chunk file of `plan`, else (what is wrong, None).

    Sound: its range lies in the sweep, its name's hash is the plan's for that range, it
    reads as Parquet, its metadata carries the sweep's identity, that hash and a content
    hash equal to the hash of what it holds, and it holds exactly the settings start..stop-1
    with the plan's values, the sweep's run count and the expected columns.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not 0 <= c.start < c.stop <= plan.n_settings:
        return (f"holds settings {c.start}..{c.stop - 1}, outside this sweep's "
                f"{plan.n_settings} settings"), None
    if plan.digest(c.start, c.stop) != c.digest:
        return ("has a name whose hash is not this sweep's for that range (a file of another "
                "sweep)"), None
    try:
        if c.path.stat().st_size == 0:
            return "is empty (0 bytes)", None
        table = pq.read_table(c.path)
    except (pa.ArrowException, OSError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return f"cannot be read as Parquet (truncated or corrupted: {first})", None
    meta = {k.decode("utf-8", "replace"): v.decode("utf-8", "replace")
            for k, v in (table.schema.metadata or {}).items()}
    if meta.get("engagerl.identity") != plan.identity:
        return "was written by another sweep (its recorded identity differs)", None
    if meta.get("engagerl.chunk") != c.digest:
        return "records a chunk hash that differs from its name's", None
    stored = meta.get("engagerl.content")
    if not stored:
        return ("carries no content hash (written by an older engagerl), so it cannot be "
                "checked"), None
    if content_hash(table) != stored:
        return "does not match its content hash (corrupted)", None
    cols = expected_columns(plan)
    if table.column_names != cols:
        return f"has columns {', '.join(table.column_names)}, not {', '.join(cols)}", None
    n = c.stop - c.start
    if table.num_rows != n or any(table.column(k).null_count for k in cols):
        return f"holds {table.num_rows} rows (with missing values?), not {n}", None
    settings = table.column("setting").to_numpy()
    if not np.array_equal(settings, np.arange(c.start, c.stop)):
        return f"does not hold the settings {c.start}..{c.stop - 1} in order", None
    if plan.names:
        values = np.column_stack([table.column(k).to_numpy() for k in plan.names])
        if not np.array_equal(values, plan.values(c.start, c.stop)):
            return "holds parameter values that differ from this sweep's", None
    if not np.all(table.column("runs").to_numpy() == plan.spec.runs):
        return f"holds run counts that differ from this sweep's {plan.spec.runs}", None
    return None, table


def manifest_plan(manifest: dict[str, Any], where: str | Path = MANIFEST) -> Plan:
    """The plan of the sweep a (checked) manifest describes: enough to lay out its settings
    and recompute its chunk hashes, keyed by the manifest's identity."""
    sw = manifest["sweep"]
    try:
        grid = tuple(Axis(str(a["name"]), tuple(float(v) for v in a["values"]),
                          bool(a.get("log", False))) for a in sw["grid"])
        listed = tuple(Axis(str(a["name"]), tuple(float(v) for v in a["values"]))
                       for a in sw["list"])
        rnd = sw["random"]
        ranges = tuple(Range(str(r["name"]), float(r["low"]), float(r["high"]), bool(r["log"]))
                       for r in rnd["ranges"])
        spec = SweepSpec(model=str(sw["model"]), seed=int(sw["seed"]), runs=int(sw["runs"]),
                         params={}, task=TaskConfig(), grid=grid, listed=listed, random=ranges,
                         samples=int(rnd["samples"]), store_runs=bool(sw["store_runs"]),
                         precision=str(sw.get("precision", "float64")))
        swept = [str(x) for x in sw["swept"]]
        n_settings = int(sw["n_settings"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise UsageError(f"{where}: its sweep table is incomplete or malformed (at {exc}); "
                         "it was not written by engagerl sweep") from None
    if list(spec.swept_names) != swept or spec.n_settings != n_settings:
        raise UsageError(f"{where}: its sweep table is inconsistent (swept {swept}, "
                         f"{n_settings} settings, but its axes give {list(spec.swept_names)} "
                         f"and {spec.n_settings})")
    return Plan(spec, identity=str(manifest["identity"]))


class SweepStore:
    """Reads and writes one results directory (the writer holds its :class:`DirLock`)."""

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.dir = Path(directory)
        self.warnings: list[str] = []
        """notes for the user from :meth:`open` (e.g. resuming with other code)"""
        self.rejected: list[tuple[Path, Path, str]] = []
        """(chunk file, where it was moved, why) for each file :meth:`open` set aside"""

    @property
    def manifest_path(self) -> Path:
        return self.dir / MANIFEST

    # -- manifest -----------------------------------------------------------------------
    def read_manifest(self, *, check_identity: bool = True) -> dict[str, Any]:
        """The manifest, checked: its format, an identity, a ``sweep`` table that hashes to
        that identity (unless ``check_identity`` is False)."""
        path = self.manifest_path
        if not self.dir.is_dir():
            raise UsageError(f"{str(self.dir)!r} is not a sweep results directory "
                             "(no such directory)")
        if not path.is_file():
            raise UsageError(f"{str(self.dir)!r} is not a sweep results directory "
                             f"(no {MANIFEST})")
        try:
            data = json.loads(path.read_bytes().decode("utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise UsageError(f"cannot read {path}: {exc}") from None
        if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
            raise UsageError(f"{path} is not an engagerl sweep manifest "
                             f"(format {MANIFEST_FORMAT})")
        identity, sweep = data.get("identity"), data.get("sweep")
        if not isinstance(identity, str) or not _HEX64.match(identity):
            raise UsageError(f"{path} has no valid 'identity' (a 64-digit hash); it is damaged")
        if not check_identity:
            return data
        if not isinstance(sweep, dict):
            raise UsageError(f"{path} has no 'sweep' table (the resolved sweep); it is damaged: "
                             "resume the sweep with its sweep file (engagerl sweep FILE --out "
                             "DIR) to restore it")
        if identity_of(sweep) != identity:
            raise UsageError(f"{path} was changed after it was written: its 'sweep' table no "
                             "longer hashes to its identity; resume the sweep with its sweep "
                             "file (engagerl sweep FILE --out DIR) to restore it")
        return data

    def _write_manifest(self, data: dict[str, Any]) -> None:
        with atomic_path(self.manifest_path, durable=True) as tmp:
            tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n", encoding="utf-8")

    def open(self, plan: Plan, session: dict[str, Any]) -> list[ChunkFile]:
        """Create or check the manifest, clear stale temporary files, set bad chunk files
        aside; the sound chunk files. The caller holds the directory's lock.

        Raises UsageError when the directory holds a different sweep.
        """
        self.dir.mkdir(parents=True, exist_ok=True)
        session = {"started": _now(), "versions": _versions(), "git_revision": git_revision(),
                   **session}
        if self.manifest_path.exists():
            manifest = self.read_manifest(check_identity=False)
            sweep = manifest.get("sweep")
            if manifest.get("identity") != plan.identity:
                name = sweep.get("name", "?") if isinstance(sweep, dict) else "?"
                had = (sweep.get("precision", "float64") if isinstance(sweep, dict)
                       else plan.spec.precision)
                if had != plan.spec.precision:
                    raise UsageError(
                        f"{str(self.dir)!r} holds the results of {name!r} in precision {had}, "
                        f"not {plan.spec.precision}; resume it with --precision {had}, or use "
                        "another --out directory")
                raise UsageError(
                    f"{str(self.dir)!r} holds the results of a different sweep "
                    f"({name!r}, identity "
                    f"{str(manifest.get('identity'))[:12]}, not {plan.identity[:12]}); "
                    "use another --out directory or remove this one")
            if not isinstance(sweep, dict) or identity_of(sweep) != plan.identity:
                self.warnings.append(f"{self.manifest_path}: its 'sweep' table was missing or "
                                     "had been edited (it no longer matched its identity); "
                                     "rewritten from the sweep file")
                manifest["sweep"] = plan.spec.describe()
            first = {"engagerl": manifest.get("versions", {}).get("engagerl"),
                     "git": manifest.get("git_revision")}
            now = {"engagerl": session["versions"]["engagerl"], "git": session["git_revision"]}
            if first != now:
                self.warnings.append(
                    f"resuming a sweep started with engagerl {first['engagerl']} (git "
                    f"{first['git'] or 'unknown'}) with engagerl {now['engagerl']} (git "
                    f"{now['git'] or 'unknown'}): if the engine changed, old and new chunks "
                    "may not be comparable")
            manifest.setdefault("sessions", []).append(session)
        else:
            manifest = {
                "format": MANIFEST_FORMAT,
                "identity": plan.identity,
                "sweep": plan.spec.describe(),
                "seeds": {
                    "seed": plan.spec.seed,
                    "run_ids": "setting * runs + r (engine streams keyed by (seed, run_id))",
                    "sampler": "numpy PCG64(SeedSequence(seed, spawn_key=(0x5EED, "
                               "setting // 65536))), row setting % 65536",
                },
                "created": session["started"],
                "versions": session["versions"],
                "git_revision": session["git_revision"],
                "sessions": [session],
            }
        self._write_manifest(manifest)
        self.remove_stale()
        return self.sound_chunks(plan)

    def remove_stale(self) -> list[Path]:
        """Delete temporary files of this directory's own files (chunks, manifest) whose
        writer is dead; any other file, and a live writer's, is left alone."""
        removed = []
        for p in stale_temp_files(self.dir):
            target = p.name[1:].rsplit(".", 2)[0]
            if CHUNK_RE.match(target) or target == MANIFEST:
                try:
                    p.unlink()
                except FileNotFoundError:
                    continue
                removed.append(p)
        return removed

    # -- chunks -------------------------------------------------------------------------
    def chunks(self) -> list[ChunkFile]:
        """Every file named like a chunk in the directory (unchecked), by range."""
        out = []
        for p in self.dir.iterdir() if self.dir.is_dir() else ():
            m = CHUNK_RE.match(p.name)
            if m and p.is_file():
                out.append(ChunkFile(int(m.group(1)), int(m.group(2)), m.group(3), p))
        out.sort(key=lambda c: (c.start, c.stop))
        return out

    def sound_chunks(self, plan: Plan) -> list[ChunkFile]:
        """Check every chunk file; move each bad one to ``rejected/`` (recorded in
        :attr:`rejected` and :attr:`warnings`); the sound ones, none overlapping."""
        good: list[ChunkFile] = []
        prev_stop = 0
        for c in self.chunks():
            if c.start < prev_stop:
                reason: str | None = "overlaps another chunk file"
            else:
                reason, _ = check_chunk(plan, c)
            if reason is None:
                good.append(c)
                prev_stop = c.stop
                continue
            dest = self._set_aside(c.path)
            self.rejected.append((c.path, dest, reason))
            self.warnings.append(f"{c.path.name} {reason}; moved to {dest} (kept, not "
                                 "deleted); its settings will be run again")
        return good

    def _set_aside(self, path: Path) -> Path:
        folder = self.dir / REJECTED
        folder.mkdir(exist_ok=True)
        dest = folder / path.name
        k = 1
        while dest.exists():
            dest = folder / f"{path.stem}.{k}{path.suffix}"
            k += 1
        os.rename(path, dest)
        fsync_dir(self.dir)
        return dest

    def write_chunk(self, plan: Plan, unit: WorkUnit, engagement: np.ndarray,
                    reward: np.ndarray) -> Path:
        """Write one finished chunk atomically and durably; `engagement` and `reward` are
        per run."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        n, runs = unit.n_settings, unit.runs
        e = np.asarray(engagement, dtype=np.float64).reshape(n, runs)
        r = np.asarray(reward, dtype=np.float64).reshape(n, runs)
        cols: dict[str, Any] = {"setting": pa.array(np.arange(unit.start, unit.stop,
                                                              dtype=np.int64))}
        for j, name in enumerate(unit.names):
            cols[name] = pa.array(unit.values[:, j])
        cols["runs"] = pa.array(np.full(n, runs, dtype=np.int32))
        cols["engagement_mean"] = pa.array(e.mean(axis=1))
        cols["engagement_std"] = pa.array(_std(e))
        cols["reward_mean"] = pa.array(r.mean(axis=1))
        cols["reward_std"] = pa.array(_std(r))
        if plan.spec.store_runs:
            offsets = pa.array(np.arange(0, n * runs + 1, runs, dtype=np.int32))
            cols["engagement_runs"] = pa.ListArray.from_arrays(offsets, pa.array(e.ravel()))
            cols["reward_runs"] = pa.ListArray.from_arrays(offsets, pa.array(r.ravel()))
        table = pa.table(cols)
        table = table.replace_schema_metadata({
            "engagerl.identity": plan.identity, "engagerl.chunk": unit.digest,
            "engagerl.content": content_hash(table), "engagerl.version": __version__})
        target = self.dir / chunk_name(unit.start, unit.stop, unit.digest)
        with atomic_path(target, durable=True) as tmp:
            pq.write_table(table, tmp, compression="zstd")
        return target


def load_results(directory: str | os.PathLike[str], *, runs_columns: bool = False
                 ) -> tuple[dict[str, Any], Any]:
    """(manifest, DataFrame of every finished setting sorted by setting index).

    Every chunk file is checked first (:func:`check_chunk`); a bad one, one outside the
    sweep's range or two that overlap are refused with a UsageError naming the file.
    """
    import pandas as pd
    import pyarrow as pa

    store = SweepStore(directory)
    manifest = store.read_manifest()
    plan = manifest_plan(manifest, store.manifest_path)
    found = store.chunks()
    fix = ("; resume the sweep (the same engagerl sweep command) to move it aside and "
           "recompute it")
    prev_stop = 0
    for c in found:
        if not 0 <= c.start < c.stop <= plan.n_settings:
            raise UsageError(f"{c.path} holds settings {c.start}..{c.stop - 1}, outside this "
                             f"sweep's {plan.n_settings} settings" + fix)
        if c.start < prev_stop:
            raise UsageError(f"{c.path} overlaps another chunk file" + fix)
        prev_stop = c.stop
    rows = sum(c.stop - c.start for c in found)
    per_row = 8 * (len(expected_columns(plan)) + 4) * 3  # arrow, concatenated, pandas copies
    if runs_columns and plan.spec.store_runs:
        per_row += 3 * 2 * 8 * plan.spec.runs
    check_memory(rows * per_row, f"loading {rows} settings of {directory}",
                 "analyze a smaller sweep, or without --ci bootstrap")
    tables = []
    for c in found:
        reason, t = check_chunk(plan, c)
        if reason is not None:
            raise UsageError(f"{c.path} {reason}" + fix)
        if not runs_columns:
            t = t.drop_columns([n for n in RUNS_COLUMNS if n in t.column_names])
        tables.append(t.replace_schema_metadata(None))
    if tables:
        df = pa.concat_tables(tables).to_pandas()
    else:
        df = pd.DataFrame({k: pd.Series(dtype="float64") for k in
                           ("setting", *plan.names, "runs", *STAT_COLUMNS)})
    df = df.sort_values("setting", kind="stable").reset_index(drop=True)
    return manifest, df
