"""From a sweep to numbered settings, their parameter values, chunks and work units.

Setting ``i`` (0 <= i < n_settings) decomposes as ``i = (g * n_list + l) * n_random + s``:
g indexes the grid (C order over the [grid] axes, the last fastest), l the row of [list],
s the random sample. Its random values come from block ``b = i // RANDOM_BLOCK`` of the
sampler: ``Generator(PCG64(SeedSequence(seed, spawn_key=(SAMPLER_KEY, b))))`` draws a
``RANDOM_BLOCK x n_ranges`` array of uniforms ``u`` in [0, 1) in one go, and row
``i % RANDOM_BLOCK`` maps to ``x = high - (high - low) u`` (or the same in log space), a
value in (low, high]. Its runs use ``seed`` and ``run_ids = i * runs + r``. Nothing
here depends on the chunk size, so neither do the results.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from engagerl.engine import AgentOptions
from engagerl.models import N_PARAMS
from engagerl.sweep.spec import SweepSpec
from engagerl.task import TaskConfig

RANDOM_BLOCK = 1 << 16
SAMPLER_KEY = 0x5EED  # spawn-key tag of the parameter sampler (the engine's streams are separate)
TARGET_CHUNK_STEPS = 10_000_000  # agent-steps per chunk by default: a few seconds on one core
MIN_CHUNKS = 16  # small sweeps are still split, so that several workers share them


@dataclass(frozen=True)
class WorkUnit:
    """One chunk, self-contained: everything a worker needs to run it (picklable)."""

    model: str
    params: dict[str, float]
    """values of the parameters that are not swept"""
    names: tuple[str, ...]
    values: np.ndarray
    """(stop - start) x len(names): the swept values of each setting"""
    start: int
    stop: int
    runs: int
    seed: int
    task: TaskConfig
    agent: AgentOptions
    digest: str
    """hash of the chunk's resolved settings and the sweep's identity"""
    precision: str = "float64"
    """the engine's arithmetic (engine.simulate's ``precision``)"""

    @property
    def n_settings(self) -> int:
        return self.stop - self.start

    @property
    def agent_steps(self) -> int:
        return self.n_settings * self.runs * self.task.steps

    def run_ids(self) -> np.ndarray:
        """``setting * runs + r`` for each run of each setting, setting-major."""
        settings = np.arange(self.start, self.stop, dtype=np.uint64)
        r = np.arange(self.runs, dtype=np.uint64)
        return (settings[:, None] * np.uint64(self.runs) + r[None, :]).ravel()

    def run_params(self) -> dict[str, object]:
        """The engine's params: the fixed ones as scalars, the swept ones one value per run."""
        out: dict[str, object] = dict(self.params)
        for j, name in enumerate(self.names):
            out[name] = np.repeat(self.values[:, j], self.runs)
        return out


class Plan:
    """The settings of a sweep, addressable by index without materialising them all."""

    def __init__(self, spec: SweepSpec, *, identity: str | None = None) -> None:
        """``identity`` replaces ``spec.identity()`` when the spec was rebuilt from a
        manifest (which only needs to lay out the settings, see ``store.manifest_plan``)."""
        self.spec = spec
        self.identity = identity or spec.identity()
        self.names = spec.swept_names
        self.n_settings = spec.n_settings
        self._grid_values = [np.asarray(a.values, dtype=np.float64) for a in spec.grid]
        self._list_values = (np.column_stack([a.values for a in spec.listed])
                             if spec.listed else np.empty((1, 0)))
        self._low = np.array([r.low for r in spec.random], dtype=np.float64)
        self._high = np.array([r.high for r in spec.random], dtype=np.float64)
        self._log = np.array([r.log for r in spec.random], dtype=bool)
        self._fixed = {k: float(v) for k, v in spec.params.items() if k not in self.names}
        self._agent = spec.agent_options()

    # -- values -------------------------------------------------------------------------
    def values(self, start: int, stop: int) -> np.ndarray:
        """Swept values of settings start..stop-1, (stop - start) x len(names), float64."""
        if not 0 <= start <= stop <= self.n_settings:
            raise IndexError(f"settings {start}..{stop} outside 0..{self.n_settings}")
        idx = np.arange(start, stop, dtype=np.int64)
        spec = self.spec
        cols: list[np.ndarray] = []
        if spec.grid:
            g = idx // (spec.n_list * spec.n_random)
            coords = np.unravel_index(g, spec.grid_shape)
            cols.extend(v[c] for v, c in zip(self._grid_values, coords, strict=True))
        if spec.listed:
            row = (idx // spec.n_random) % spec.n_list
            cols.extend(self._list_values[row, j] for j in range(self._list_values.shape[1]))
        if spec.random:
            u = self._uniforms(start, stop)
            cols.extend(self._map_uniforms(u).T)
        if not cols:
            return np.empty((stop - start, 0), dtype=np.float64)
        return np.ascontiguousarray(np.column_stack(cols), dtype=np.float64)

    def _uniforms(self, start: int, stop: int) -> np.ndarray:
        k = len(self.spec.random)
        out = np.empty((stop - start, k), dtype=np.float64)
        pos = start
        while pos < stop:
            block, offset = divmod(pos, RANDOM_BLOCK)
            take = min(stop - pos, RANDOM_BLOCK - offset)
            out[pos - start: pos - start + take] = _uniform_block(self.spec.seed, block, k)[
                offset: offset + take]
            pos += take
        return out

    def _map_uniforms(self, u: np.ndarray) -> np.ndarray:
        low, high = self._low, self._high
        lin = high - (high - low) * u
        with np.errstate(divide="ignore", invalid="ignore"):
            llow = np.log(np.where(self._log, low, 1.0))
            lhigh = np.log(np.where(self._log, high, 1.0))
            logv = np.exp(lhigh - (lhigh - llow) * u)
        x = np.where(self._log, logv, lin)
        return np.clip(x, low, high)

    # -- chunks -------------------------------------------------------------------------
    def default_chunk_size(self) -> int:
        """About 10^7 agent-steps per chunk, and at least MIN_CHUNKS chunks when possible.

        It depends on the sweep alone (not on the workers), so that re-running the same
        command on another machine finds the same chunk files.
        """
        per_setting = self.spec.runs * self.spec.steps
        by_steps = TARGET_CHUNK_STEPS // max(per_setting, 1)
        spread = -(-self.n_settings // MIN_CHUNKS)
        return int(max(1, min(by_steps, spread)))

    def n_chunks(self, chunk_size: int) -> int:
        """Number of nominal chunks, by arithmetic."""
        if chunk_size < 1:
            raise ValueError("chunk_size must be >= 1")
        return -(-self.n_settings // chunk_size)

    def chunks(self, chunk_size: int) -> Iterator[tuple[int, int]]:
        """The nominal chunks, lazily: [k * size, (k + 1) * size) clipped to the settings."""
        return self.pending([], chunk_size)

    def pending(self, covered: list[tuple[int, int]], chunk_size: int
                ) -> Iterator[tuple[int, int]]:
        """The nominal chunks minus the settings already covered by finished chunk files.

        With an unchanged chunk size this is the unfinished chunks; after a change it also
        yields the uncovered parts of partly covered chunks, so nothing runs twice. Lazy:
        a plan of 10^11 settings costs nothing until its chunks are taken.
        """
        if chunk_size < 1:
            raise ValueError("chunk_size must be >= 1")
        for g0, g1 in gaps(covered, self.n_settings):
            for k in range(g0 // chunk_size, (g1 - 1) // chunk_size + 1):
                yield max(g0, k * chunk_size), min(g1, (k + 1) * chunk_size)

    def pending_counts(self, covered: list[tuple[int, int]], chunk_size: int
                       ) -> tuple[int, int]:
        """(chunks, settings) that :meth:`pending` yields, by arithmetic."""
        if chunk_size < 1:
            raise ValueError("chunk_size must be >= 1")
        chunks = settings = 0
        for g0, g1 in gaps(covered, self.n_settings):
            chunks += (g1 - 1) // chunk_size - g0 // chunk_size + 1
            settings += g1 - g0
        return chunks, settings

    def chunk_bytes(self, chunk_size: int) -> int:
        """Memory one chunk of `chunk_size` settings takes, by arithmetic: its work unit
        (values and per-run parameters), the engine's batch (parameter matrix, run ids,
        outputs, the task's schedule and grid) and the table written from it."""
        spec = self.spec
        settings = min(chunk_size, max(self.n_settings, 1))
        runs = settings * spec.runs
        swept = len(self.names)
        per_run = 8 * (N_PARAMS + 2 * swept + 6) + (32 if spec.store_runs else 0)
        per_setting = 8 * (2 * swept + 8)
        task = spec.task
        n_grid = (task.param_max - task.param_min) / task.grid_step + 1
        return int(runs * per_run + settings * per_setting + 32 * task.steps + 8 * n_grid)

    def digest(self, start: int, stop: int, values: np.ndarray | None = None) -> str:
        """Hash of a chunk: the sweep identity, its settings' indices and their values."""
        if values is None:
            values = self.values(start, stop)
        h = hashlib.sha256()
        h.update(self.identity.encode())
        h.update(f"|{start}|{stop}|{','.join(self.names)}|".encode())
        h.update(np.ascontiguousarray(values, dtype="<f8").tobytes())
        return h.hexdigest()[:16]

    def unit(self, start: int, stop: int) -> WorkUnit:
        values = self.values(start, stop)
        return WorkUnit(model=self.spec.model, params=dict(self._fixed), names=self.names,
                        values=values, start=start, stop=stop, runs=self.spec.runs,
                        seed=self.spec.seed, task=self.spec.task, agent=self._agent,
                        digest=self.digest(start, stop, values), precision=self.spec.precision)


@lru_cache(maxsize=4)
def _uniform_block(seed: int, block: int, k: int) -> np.ndarray:
    ss = np.random.SeedSequence(seed, spawn_key=(SAMPLER_KEY, block))
    u = np.random.Generator(np.random.PCG64(ss)).random((RANDOM_BLOCK, k))
    u.setflags(write=False)
    return u


def gaps(covered: list[tuple[int, int]], n: int) -> Iterator[tuple[int, int]]:
    """The maximal parts of [0, n) that no covered half-open interval touches, in order."""
    pos = 0
    for a, b in sorted((max(a, 0), min(b, n)) for a, b in covered if b > a):
        if a > pos:
            yield pos, a
        pos = max(pos, b)
    if pos < n:
        yield pos, n


def subtract_intervals(intervals: list[tuple[int, int]], covered: list[tuple[int, int]]
                       ) -> list[tuple[int, int]]:
    """Parts of each half-open interval not inside any covered interval, in order."""
    cov = sorted((a, b) for a, b in covered if b > a)
    out: list[tuple[int, int]] = []
    j = 0
    for a, b in intervals:
        while j < len(cov) and cov[j][1] <= a:
            j += 1
        pos = a
        k = j
        while pos < b and k < len(cov) and cov[k][0] < b:
            ca, cb = cov[k]
            if ca > pos:
                out.append((pos, ca))
            pos = max(pos, cb)
            k += 1
        if pos < b:
            out.append((pos, b))
    return out
