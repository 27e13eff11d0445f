"""A sweep's results directory: the manifest, one Parquet file per finished chunk, resume.

Layout of ``DIR``::

    manifest.json                                   the resolved sweep, versions, seeds
    chunk-<start:09d>-<stop:09d>-<digest>.parquet   settings start..stop-1, one row each

A chunk file is written under a temporary name, flushed to disk and renamed, so it exists
whole or not at all; its name carries its settings' range and the hash of their resolved
values (:meth:`engagerl.sweep.plan.Plan.digest`). Resuming reads the names, checks each
hash against the plan and runs only the settings no file covers. Only the process that
runs the sweep writes here (workers send their results back), so one sweep process per
directory at a time.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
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
from engagerl.io import atomic_path
from engagerl.sweep.plan import Plan, WorkUnit

MANIFEST = "manifest.json"
MANIFEST_FORMAT = "engagerl-sweep/1"
CHUNK_RE = re.compile(r"^chunk-(\d{9,})-(\d{9,})-([0-9a-f]{16})\.parquet$")
STAT_COLUMNS = ("engagement_mean", "engagement_std", "reward_mean", "reward_std")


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


_MODE: list[int] = []


def _file_mode() -> int:
    """rw for everyone the umask allows (the temporary files start as 0600)."""
    if not _MODE:
        mask = os.umask(0o022)
        os.umask(mask)
        _MODE.append(0o666 & ~mask)
    return _MODE[0]


def _std(x: np.ndarray) -> np.ndarray:
    """Per-row sample standard deviation (ddof 1); NaN where a setting has one run."""
    if x.shape[1] < 2:
        return np.full(x.shape[0], np.nan)
    return x.std(axis=1, ddof=1)


class SweepStore:
    """Reads and writes one results directory."""

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.dir = Path(directory)
        self.warnings: list[str] = []
        """notes for the user from :meth:`open` (e.g. resuming with other code)"""

    @property
    def manifest_path(self) -> Path:
        return self.dir / MANIFEST

    # -- manifest -----------------------------------------------------------------------
    def read_manifest(self) -> dict[str, Any]:
        if not self.manifest_path.is_file():
            raise UsageError(f"{str(self.dir)!r} is not a sweep results directory "
                             f"(no {MANIFEST})")
        try:
            data = json.loads(self.manifest_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise UsageError(f"cannot read {self.manifest_path}: {exc}") from None
        if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
            raise UsageError(f"{self.manifest_path} is not an engagerl sweep manifest "
                             f"(format {MANIFEST_FORMAT})")
        return data

    def _write_manifest(self, data: dict[str, Any]) -> None:
        with atomic_path(self.manifest_path) as tmp:
            tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")
            os.chmod(tmp, _file_mode())

    def open(self, plan: Plan, session: dict[str, Any]) -> list[ChunkFile]:
        """Create or check the manifest, clear stale temporary files; the finished chunks.

        Raises UsageError when the directory holds a different sweep.
        """
        self.dir.mkdir(parents=True, exist_ok=True)
        session = {"started": _now(), "versions": _versions(), "git_revision": git_revision(),
                   **session}
        if self.manifest_path.exists():
            manifest = self.read_manifest()
            if manifest.get("identity") != plan.identity:
                raise UsageError(
                    f"{str(self.dir)!r} holds the results of a different sweep "
                    f"({manifest.get('sweep', {}).get('name', '?')!r}, identity "
                    f"{str(manifest.get('identity'))[:12]}, not {plan.identity[:12]}); "
                    "use another --out directory or remove this one")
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
        self.remove_stale()
        found = self.chunks()
        self.verify(plan, found)
        self._write_manifest(manifest)
        return found

    def remove_stale(self) -> list[Path]:
        """Delete temporary files left by a writer that was killed (only one writer runs)."""
        removed = []
        for p in self.dir.glob(".*.tmp"):
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
                removed.append(p)
        return removed

    # -- chunks -------------------------------------------------------------------------
    def chunks(self) -> list[ChunkFile]:
        out = []
        for p in self.dir.iterdir() if self.dir.is_dir() else ():
            m = CHUNK_RE.match(p.name)
            if m:
                out.append(ChunkFile(int(m.group(1)), int(m.group(2)), m.group(3), p))
        out.sort(key=lambda c: (c.start, c.stop))
        return out

    def verify(self, plan: Plan, found: list[ChunkFile]) -> None:
        """Every chunk file must be a chunk of this plan, and no two may overlap."""
        prev_stop = 0
        for c in found:
            if not 0 <= c.start < c.stop <= plan.n_settings:
                raise UsageError(f"{c.path} lies outside this sweep's {plan.n_settings} settings")
            if c.start < prev_stop:
                raise UsageError(f"{c.path} overlaps another chunk file; the directory was "
                                 "written by two sweeps at once; remove one of them")
            if plan.digest(c.start, c.stop) != c.digest:
                raise UsageError(f"{c.path} does not hold settings of this sweep (its hash "
                                 "differs); use another --out directory or remove it")
            prev_stop = c.stop

    def write_chunk(self, plan: Plan, unit: WorkUnit, engagement: np.ndarray,
                    reward: np.ndarray) -> Path:
        """Write one finished chunk atomically; `engagement` and `reward` are per run."""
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
        table = pa.table(cols).replace_schema_metadata({
            "engagerl.identity": plan.identity, "engagerl.chunk": unit.digest,
            "engagerl.version": __version__})
        target = self.dir / chunk_name(unit.start, unit.stop, unit.digest)
        with atomic_path(target) as tmp:
            pq.write_table(table, tmp, compression="zstd")
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
            os.chmod(tmp, _file_mode())
        return target


def load_results(directory: str | os.PathLike[str], *, runs_columns: bool = False
                 ) -> tuple[dict[str, Any], Any]:
    """(manifest, DataFrame of every finished setting sorted by setting index).

    Raises UsageError if two chunk files hold the same setting.
    """
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    store = SweepStore(directory)
    manifest = store.read_manifest()
    tables = []
    for c in store.chunks():
        t = pq.read_table(c.path)
        if not runs_columns:
            t = t.drop_columns([n for n in ("engagement_runs", "reward_runs")
                                if n in t.column_names])
        tables.append(t)
    if tables:
        df = pa.concat_tables(tables).to_pandas()
    else:
        names = manifest["sweep"]["swept"]
        df = pd.DataFrame({k: pd.Series(dtype="float64") for k in
                           ("setting", *names, "runs", *STAT_COLUMNS)})
    df = df.sort_values("setting", kind="stable").reset_index(drop=True)
    if df["setting"].duplicated().any():
        dup = df.loc[df["setting"].duplicated(), "setting"].iloc[0]
        raise UsageError(f"{directory}: setting {dup} appears in two chunk files")
    return manifest, df
