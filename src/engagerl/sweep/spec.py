"""Sweep files: TOML parsing and validation into a :class:`SweepSpec`.

A sweep file has up to six tables (every key is described in docs/sweeps.md)::

    [sweep]   model, seed, runs, name, description, base, chunk_size, store_runs, cacla,
              sigma2q_init, precision
    [task]    task settings (any name of engagerl.task.task_setting_names())
    [params]  parameters held fixed (override the `base` preset)
    [grid]    parameters on a grid: a list of values or {start, stop, num, log}
    [list]    parameters given as explicit settings: equal-length lists, taken row by row
    [random]  samples = N and ranges: [low, high] or {low, high, log}

The settings are the Cartesian product grid x list rows x random samples. Every mistake is
reported as one :class:`~engagerl.errors.UsageError` naming the file, the key and what is valid.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from engagerl.engine import SIGMA2Q_INIT, AgentOptions
from engagerl.errors import UsageError
from engagerl.io import read_text
from engagerl.models import (
    MODELS,
    PARAM_NAMES,
    PRESETS,
    SEL_SOFTMAX,
    check_params,
    get_model,
    preset_params,
)
from engagerl.task import TaskConfig, task_setting_names

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised only on Python 3.10
    import tomli as tomllib

SECTIONS = ("sweep", "task", "params", "grid", "list", "random")
SWEEP_KEYS = ("model", "seed", "runs", "name", "description", "base", "chunk_size",
              "store_runs", "cacla", "sigma2q_init", "precision")
PRECISIONS = ("float64", "float32")
"""values of [sweep] precision (engine.simulate's ``precision``)"""
GRID_TABLE_KEYS = ("start", "stop", "num", "log")
RANGE_TABLE_KEYS = ("low", "high", "log")
MAX_GRID_POINTS = 10_000_000
MAX_LISTED_VALUES = 1_000_000
"""grid-axis and list values in all (each is stored in the manifest and hashed)"""
MAX_RUN_IDS = 2**64
"""run ids ``setting * runs + r`` are 64-bit: n_settings * runs must stay below this"""
SPEC_FORMAT = 1  # bump when the meaning of a resolved sweep changes (it is part of the identity)


@dataclass(frozen=True)
class Axis:
    """A swept parameter with explicit values (a grid axis or a column of the list)."""

    name: str
    values: tuple[float, ...]
    log: bool = False
    """only a hint for plots: the values were laid out geometrically"""


@dataclass(frozen=True)
class Range:
    """A randomly sampled parameter: uniform or log-uniform on (low, high]."""

    name: str
    low: float
    high: float
    log: bool = False


@dataclass(frozen=True)
class SweepSpec:
    """A resolved sweep: what to run. Constructors only store; see :func:`parse_spec`."""

    model: str
    seed: int
    runs: int
    """runs per setting"""
    params: Mapping[str, float]
    """every parameter's value where it is not swept (base preset + [params])"""
    task: TaskConfig
    grid: tuple[Axis, ...] = ()
    listed: tuple[Axis, ...] = ()
    random: tuple[Range, ...] = ()
    samples: int = 0
    """random samples (0 when there are no ranges)"""
    name: str = "sweep"
    description: str = ""
    base: str = "default"
    chunk_size: int | None = None
    """settings per chunk (None: chosen from the work per setting); not part of the identity"""
    store_runs: bool = False
    """also store every run's engagement and reward (list columns)"""
    cacla: bool = False
    sigma2q_init: float = SIGMA2Q_INIT
    """initial running variance of the TD errors (engine.AgentOptions.sigma2q_init)"""
    precision: str = "float64"
    """the engine's arithmetic (float32: the lockstep path only, opt-in; docs/sweeps.md)"""
    source: str | None = field(default=None, compare=False)

    # -- derived --------------------------------------------------------------------------
    @property
    def swept_names(self) -> tuple[str, ...]:
        return (*(a.name for a in self.grid), *(a.name for a in self.listed),
                *(r.name for r in self.random))

    @property
    def grid_shape(self) -> tuple[int, ...]:
        return tuple(len(a.values) for a in self.grid)

    @property
    def n_grid(self) -> int:
        return math.prod(self.grid_shape)

    @property
    def n_list(self) -> int:
        return len(self.listed[0].values) if self.listed else 1

    @property
    def n_random(self) -> int:
        return self.samples if self.random else 1

    @property
    def n_settings(self) -> int:
        return self.n_grid * self.n_list * self.n_random

    @property
    def steps(self) -> int:
        return self.task.steps

    @property
    def agent_steps(self) -> int:
        return self.n_settings * self.runs * self.steps

    def log_scaled(self) -> dict[str, bool]:
        """Which swept parameters were laid out or sampled on a log scale."""
        out = {a.name: a.log for a in (*self.grid, *self.listed)}
        out.update({r.name: r.log for r in self.random})
        return out

    def agent_options(self) -> AgentOptions:
        return AgentOptions(cacla=self.cacla, sigma2q_init=self.sigma2q_init)

    def agent_options_dict(self) -> dict[str, Any]:
        """Every field of the engine's AgentOptions (defaults included: they can change)."""
        return _jsonable(asdict(self.agent_options()))

    def resolved(self) -> dict[str, Any]:
        """Everything that determines the results, as plain JSON data (``precision`` only
        where it is not float64, so that float64 sweeps keep the identity they had before
        the key existed)."""
        task = asdict(self.task)
        task.pop("a_star")
        task.pop("mu_star")
        extra = {} if self.precision == "float64" else {"precision": self.precision}
        return {
            "format": SPEC_FORMAT,
            "model": self.model,
            "seed": self.seed,
            "runs": self.runs,
            "steps": self.steps,
            "agent": self.agent_options_dict(),
            "store_runs": self.store_runs,
            "params": {k: float(self.params[k]) for k in PARAM_NAMES
                       if k not in self.swept_names},
            "task": _jsonable(task),
            "grid": [{"name": a.name, "values": list(a.values), "log": a.log} for a in self.grid],
            "list": [{"name": a.name, "values": list(a.values)} for a in self.listed],
            "random": {"samples": self.samples,
                       "ranges": [{"name": r.name, "low": r.low, "high": r.high, "log": r.log}
                                  for r in self.random]},
            "n_settings": self.n_settings,
            "swept": list(self.swept_names),
            **extra,
        }

    def identity(self) -> str:
        """A hash of :meth:`resolved` (hex): two sweeps with equal identity give equal results."""
        return identity_of(self.resolved())

    def describe(self) -> dict[str, Any]:
        """The resolved sweep plus the descriptive keys (for the manifest)."""
        out = self.resolved()
        out.update(name=self.name, description=self.description, base=self.base,
                   chunk_size=self.chunk_size, source=self.source)
        return out


DESCRIPTIVE_KEYS = ("name", "description", "base", "chunk_size", "source")
"""keys of :meth:`SweepSpec.describe` that are not part of the identity"""


def identity_of(resolved: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of a resolved sweep (:meth:`SweepSpec.resolved`, or a manifest's
    ``sweep`` table less :data:`DESCRIPTIVE_KEYS`): the sweep's identity."""
    data = {k: v for k, v in resolved.items() if k not in DESCRIPTIVE_KEYS}
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


# ---------------------------------------------------------------------------------------
# Loading.
def shipped_sweeps() -> dict[str, str]:
    """Names (file stems) of the sweep files shipped in engagerl/sweeps, with descriptions."""
    out: dict[str, str] = {}
    folder = resources.files("engagerl").joinpath("sweeps")
    if not folder.is_dir():
        return out
    for entry in sorted(folder.iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".toml"):
            try:
                data = tomllib.loads(entry.read_text())
                desc = str(data.get("sweep", {}).get("description", ""))
            except tomllib.TOMLDecodeError:
                desc = "(unreadable)"
            out[entry.name[: -len(".toml")]] = desc
    return out


def load_spec(path_or_name: str | Path) -> SweepSpec:
    """Read a sweep file, or a shipped sweep by name (e.g. ``meta-random``)."""
    p = Path(path_or_name)
    name = str(path_or_name)
    if "\x00" in name:
        raise UsageError(f"sweep file name {name!r} contains a NUL byte")
    if p.is_dir():
        raise UsageError(f"sweep file {name} is a directory; give a .toml file or the name of "
                         "a shipped sweep (engagerl sweep --list)")
    if p.is_file():
        return parse_spec_text(read_text(p, what="sweep file"), source=str(p),
                               default_name=p.stem)
    stem = name[: -len(".toml")] if name.endswith(".toml") else name
    shipped = shipped_sweeps()
    if "/" not in stem and stem in shipped:
        text = resources.files("engagerl").joinpath(f"sweeps/{stem}.toml").read_text()
        return parse_spec_text(text, source=f"engagerl:sweeps/{stem}.toml", default_name=stem)
    raise UsageError(f"sweep file {name!r} does not exist and is not a shipped sweep; "
                     f"shipped sweeps: {', '.join(shipped) or '(none)'}")


def parse_spec_text(text: str, *, source: str = "<sweep>", default_name: str = "sweep"
                    ) -> SweepSpec:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{source}: not valid TOML: {exc}") from None
    return parse_spec(data, source=source, default_name=default_name)


# ---------------------------------------------------------------------------------------
# Validation helpers: each error names the file, the key and what is valid.
class _Ctx:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, message: str) -> UsageError:
        return UsageError(f"{self.source}: {key}: {message}")

    def number(self, key: str, value: object) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, got {value!r}")
        x = float(value)
        if not math.isfinite(x):
            raise self.fail(key, f"{value!r} must be finite")
        return x

    def integer(self, key: str, value: object, minimum: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"expected a whole number, got {value!r}")
        if value < minimum:
            raise self.fail(key, f"{value} must be >= {minimum}")
        return value

    def boolean(self, key: str, value: object) -> bool:
        if not isinstance(value, bool):
            raise self.fail(key, f"expected true or false, got {value!r}")
        return value

    def string(self, key: str, value: object) -> str:
        if not isinstance(value, str):
            raise self.fail(key, f"expected a string, got {value!r}")
        return value

    def table(self, key: str, value: object) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table, got {value!r}")
        return value

    def keys(self, where: str, table: Mapping[str, object], valid: tuple[str, ...]) -> None:
        for k in table:
            if k not in valid:
                raise UsageError(f"{self.source}: unknown key {k!r} in {where}; "
                                 f"valid keys: {', '.join(valid)}")

    def check_value(self, key: str, name: str, x: float, model: str | None = None) -> None:
        """The engine's own check (range; with `model`, that the model uses it)."""
        try:
            check_params({name: x}, model)
        except UsageError as exc:
            raise self.fail(key, str(exc)) from None


def _param_name(ctx: _Ctx, section: str, name: str, model: str, swept: bool) -> None:
    if name not in PARAM_NAMES:
        raise UsageError(f"{ctx.source}: unknown parameter {name!r} in [{section}]; "
                         f"valid parameters: {', '.join(PARAM_NAMES)}")
    uses = get_model(model).uses
    if swept and name not in uses:
        raise UsageError(f"{ctx.source}: [{section}] {name}: parameter {name!r} does not affect "
                         f"model {model!r}; its parameters: {', '.join(uses)}")


def _grid_axis(ctx: _Ctx, name: str, spec: object) -> Axis:
    key = f"[grid] {name}"
    if isinstance(spec, list):
        if not spec:
            raise ctx.fail(key, "the list of values is empty")
        values = tuple(ctx.number(key, v) for v in spec)
        log = False
    elif isinstance(spec, dict):
        ctx.keys(key, spec, GRID_TABLE_KEYS)
        for k in ("start", "stop", "num"):
            if k not in spec:
                raise ctx.fail(key, f"a grid table needs start, stop and num (missing {k!r})")
        start = ctx.number(f"{key}.start", spec["start"])
        stop = ctx.number(f"{key}.stop", spec["stop"])
        num = ctx.integer(f"{key}.num", spec["num"], 1)
        log = ctx.boolean(f"{key}.log", spec.get("log", False))
        if log:
            if start <= 0 or stop <= 0:
                raise ctx.fail(key, f"log = true needs start > 0 and stop > 0 "
                                    f"(got {start}, {stop})")
            arr = np.geomspace(start, stop, num)
        else:
            arr = np.linspace(start, stop, num)
        values = tuple(float(v) for v in arr)
    else:
        raise ctx.fail(key, "expected a list of values or a table {start, stop, num, log}")
    if len(set(values)) != len(values):
        raise ctx.fail(key, "the grid values must be distinct")
    for v in values:
        ctx.check_value(key, name, v)
    return Axis(name, values, log)


def _axis_length(value: object) -> int:
    """Values of a [grid] or [list] entry, read off the TOML without making them."""
    if isinstance(value, list):
        return len(value)
    if isinstance(value, dict):
        num = value.get("num")
        if isinstance(num, int) and not isinstance(num, bool):
            return num
    return 0  # malformed: the entry's own check says how


def _check_sizes(ctx: _Ctx, grid: Mapping[str, object], listed: Mapping[str, object]) -> None:
    """Refuse an oversized grid by arithmetic, before any axis is laid out."""
    lengths = [_axis_length(v) for v in grid.values()]
    points = math.prod(lengths)
    if points > MAX_GRID_POINTS:
        raise ctx.fail("[grid]", f"{' x '.join(map(str, lengths))} = {points:.4g} grid points, "
                                 f"more than the limit of {MAX_GRID_POINTS:.0e}; use fewer "
                                 "points, or a [random] search")
    stored = sum(lengths) + sum(_axis_length(v) for v in listed.values())
    if stored > MAX_LISTED_VALUES:
        raise ctx.fail("[grid]" if sum(lengths) > MAX_LISTED_VALUES else "[list]",
                       f"{stored:.4g} values in all, more than the limit of "
                       f"{MAX_LISTED_VALUES:.0e} (each is stored in the manifest); use a "
                       "[random] search for so many settings")


def _range(ctx: _Ctx, name: str, spec: object) -> Range:
    key = f"[random] {name}"
    if isinstance(spec, list):
        if len(spec) != 2:
            raise ctx.fail(key, f"a range is [low, high], got {spec!r}")
        low, high = (ctx.number(key, v) for v in spec)
        log = False
    elif isinstance(spec, dict):
        ctx.keys(key, spec, RANGE_TABLE_KEYS)
        if "low" not in spec or "high" not in spec:
            raise ctx.fail(key, "a range table needs low and high")
        low = ctx.number(f"{key}.low", spec["low"])
        high = ctx.number(f"{key}.high", spec["high"])
        log = ctx.boolean(f"{key}.log", spec.get("log", False))
    else:
        raise ctx.fail(key, "expected [low, high] or a table {low, high, log}")
    if not low < high:
        raise ctx.fail(key, f"bad range: low={low} must be < high={high} "
                            "(hold a parameter fixed in [params] instead)")
    if log and low <= 0:
        raise ctx.fail(key, f"log = true needs low > 0 (got {low})")
    # Samples lie in (low, high]: the low end itself is never drawn.
    ctx.check_value(key, name, high)
    ctx.check_value(key, name, float(np.nextafter(low, high)))
    return Range(name, low, high, log)


def _task(ctx: _Ctx, table: dict[str, Any]) -> TaskConfig:
    valid = tuple(task_setting_names())
    overrides: dict[str, str] = {}
    for key, value in table.items():
        if key not in valid:
            raise UsageError(f"{ctx.source}: unknown task setting {key!r} in [task]; "
                             f"valid settings: {', '.join(valid)}")
        if key == "schedule" and isinstance(value, list):
            try:
                text = "/".join(f"{int(a)}:{float(m)}" for a, m in value)
            except (TypeError, ValueError):
                raise ctx.fail("[task] schedule", "expected [[action, mu], ...] or "
                                                  "'action:mu/action:mu'") from None
        elif key == "cube_yaws" and isinstance(value, list):
            text = "/".join(str(ctx.number("[task] cube_yaws", v)) for v in value)
        elif isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, (int, float, str)):
            text = str(value)
        else:
            raise ctx.fail(f"[task] {key}", f"unsupported value {value!r}")
        overrides[key] = text
    try:
        return TaskConfig().with_overrides(overrides)
    except UsageError as exc:
        raise UsageError(f"{ctx.source}: [task]: {exc}") from None


def parse_spec(data: Mapping[str, Any], *, source: str = "<sweep>", default_name: str = "sweep"
               ) -> SweepSpec:
    """Validate the parsed TOML of a sweep file (see the module docstring)."""
    ctx = _Ctx(source)
    ctx.keys("the sweep file (top-level tables)", data, SECTIONS)
    sweep = ctx.table("[sweep]", data.get("sweep", {}))
    ctx.keys("[sweep]", sweep, SWEEP_KEYS)
    if "model" not in sweep:
        raise ctx.fail("[sweep]", f"'model' is required; valid models: {', '.join(MODELS)}")
    model_name = ctx.string("[sweep] model", sweep["model"])
    if model_name not in MODELS:
        raise ctx.fail("[sweep] model", f"unknown model {model_name!r}; "
                                        f"valid models: {', '.join(MODELS)}")
    seed = ctx.integer("[sweep] seed", sweep.get("seed", 0), 0)
    if seed >= 2**63:
        raise ctx.fail("[sweep] seed", "must be < 2**63")
    runs = ctx.integer("[sweep] runs", sweep.get("runs", 1), 1)
    name = ctx.string("[sweep] name", sweep.get("name", default_name))
    if not name or any(c in name for c in "/\\") or name.startswith("."):
        raise ctx.fail("[sweep] name", f"{name!r} must be a plain, non-empty file name")
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        raise ctx.fail("[sweep] name", f"{name!r} must not contain control characters "
                                       "(newline, tab, NUL, ...): it names files and lines")
    description = ctx.string("[sweep] description", sweep.get("description", ""))
    base = ctx.string("[sweep] base", sweep.get("base", "default"))
    if base not in PRESETS:
        raise ctx.fail("[sweep] base", f"unknown preset {base!r}; valid: {', '.join(PRESETS)}")
    chunk_size = (ctx.integer("[sweep] chunk_size", sweep["chunk_size"], 1)
                  if "chunk_size" in sweep else None)
    store_runs = ctx.boolean("[sweep] store_runs", sweep.get("store_runs", runs > 1))
    cacla = ctx.boolean("[sweep] cacla", sweep.get("cacla", False))
    sigma2q_init = ctx.number("[sweep] sigma2q_init", sweep.get("sigma2q_init", SIGMA2Q_INIT))
    if sigma2q_init < 0:
        raise ctx.fail("[sweep] sigma2q_init", f"{sigma2q_init} must be >= 0 (a variance)")

    precision = ctx.string("[sweep] precision", sweep.get("precision", "float64"))
    if precision not in PRECISIONS:
        raise ctx.fail("[sweep] precision", f"{precision!r}; valid: {', '.join(PRECISIONS)}")

    task = _task(ctx, ctx.table("[task]", data.get("task", {})))
    if precision != "float64":
        _check_precision(model_name, task, cacla, sigma2q_init, f"{source}: [sweep] precision")

    params = preset_params(model_name, base)
    seen: dict[str, str] = {}

    def claim(section: str, pname: str, swept: bool) -> None:
        _param_name(ctx, section, pname, model_name, swept)
        if pname in seen:
            raise UsageError(f"{source}: parameter {pname!r} appears in both [{seen[pname]}] "
                             f"and [{section}]; give it in one place")
        seen[pname] = section

    for pname, value in ctx.table("[params]", data.get("params", {})).items():
        claim("params", pname, swept=False)
        x = ctx.number(f"[params] {pname}", value)
        ctx.check_value(f"[params] {pname}", pname, x, model_name)
        params[pname] = x

    grid_table = ctx.table("[grid]", data.get("grid", {}))
    list_table = ctx.table("[list]", data.get("list", {}))
    _check_sizes(ctx, grid_table, list_table)
    grid: list[Axis] = []
    for pname, value in grid_table.items():
        claim("grid", pname, swept=True)
        grid.append(_grid_axis(ctx, pname, value))

    listed: list[Axis] = []
    for pname, value in list_table.items():
        claim("list", pname, swept=True)
        key = f"[list] {pname}"
        if not isinstance(value, list) or not value:
            raise ctx.fail(key, "expected a non-empty list of values")
        values = tuple(ctx.number(key, v) for v in value)
        for v in values:
            ctx.check_value(key, pname, v)
        if listed and len(values) != len(listed[0].values):
            raise ctx.fail(key, f"has {len(values)} values but [list] {listed[0].name} has "
                                f"{len(listed[0].values)}: the lists are read row by row")
        listed.append(Axis(pname, values))

    random_table = dict(ctx.table("[random]", data.get("random", {})))
    samples = 0
    if "samples" in random_table:
        samples = ctx.integer("[random] samples", random_table.pop("samples"), 1)
    ranges: list[Range] = []
    for pname, value in random_table.items():
        if pname not in PARAM_NAMES:
            raise UsageError(f"{source}: unknown key {pname!r} in [random]; valid keys: "
                             f"samples and parameter names ({', '.join(PARAM_NAMES)})")
        claim("random", pname, swept=True)
        ranges.append(_range(ctx, pname, value))
    if ranges and samples == 0:
        raise ctx.fail("[random]", "'samples' (the number of random settings) is required")
    if samples and not ranges:
        raise ctx.fail("[random]", "'samples' is given but no parameter ranges")

    n_settings = (math.prod(len(a.values) for a in grid)
                  * (len(listed[0].values) if listed else 1) * (samples if ranges else 1))
    if n_settings * runs >= MAX_RUN_IDS:
        raise ctx.fail("[sweep] runs", f"{n_settings} settings x {runs} runs = "
                                       f"{n_settings * runs:.3g} runs: more than the 2^64 run "
                                       "ids of the engine's random streams; use fewer")
    return SweepSpec(model=model_name, seed=seed, runs=runs, params=params, task=task,
                     grid=tuple(grid), listed=tuple(listed), random=tuple(ranges),
                     samples=samples, name=name, description=description, base=base,
                     chunk_size=chunk_size, store_runs=store_runs, cacla=cacla,
                     sigma2q_init=sigma2q_init, precision=precision, source=source)


def _check_precision(model: str, task: TaskConfig, cacla: bool, sigma2q_init: float,
                     where: str) -> None:
    """float32 runs on the lockstep path only: refuse it for what that path does not cover."""
    from engagerl.engine import option_vector, sparse_features
    from engagerl.kernels import layout
    from engagerl.kernels.lockstep import softmax as lockstep_softmax

    agent = AgentOptions(cacla=cacla, sigma2q_init=sigma2q_init)
    opts = option_vector(get_model(model), task, agent)
    softmax = opts[layout.O_SELECT] == SEL_SOFTMAX and not opts[layout.O_KALMAN]
    if not (softmax and lockstep_softmax.supports(opts, task.n_actions,
                                                  len(sparse_features(agent.features)[0]))):
        raise UsageError(f"{where}: float32 covers fixed, sigma2q, hybrid, meta and meta-2 on "
                         f"the lockstep path, not {model} on this task; use precision float64")


def with_overrides(spec: SweepSpec, *, samples: int | None = None, runs: int | None = None,
                   seed: int | None = None, precision: str | None = None) -> SweepSpec:
    """A copy with the command line's overrides (each changes the sweep's identity)."""
    new: dict[str, Any] = {}
    if precision is not None and precision != spec.precision:
        if precision not in PRECISIONS:
            raise UsageError(f"--precision={precision}; valid: {', '.join(PRECISIONS)}")
        if precision != "float64":
            _check_precision(spec.model, spec.task, spec.cacla, spec.sigma2q_init,
                             "--precision")
        new["precision"] = precision
    if samples is not None:
        if not spec.random:
            raise UsageError("--samples needs a sweep with [random] ranges")
        if samples < 1:
            raise UsageError(f"--samples={samples} must be >= 1")
        new["samples"] = samples
    if runs is not None:
        if runs < 1:
            raise UsageError(f"--runs={runs} must be >= 1")
        new["runs"] = runs
    if seed is not None:
        if not 0 <= seed < 2**63:
            raise UsageError(f"--seed={seed} must lie in 0..2**63-1")
        new["seed"] = seed
    if not new:
        return spec
    out = replace(spec, **new)
    if out.n_settings * out.runs >= MAX_RUN_IDS:
        raise UsageError(f"{out.n_settings} settings x {out.runs} runs = "
                         f"{out.n_settings * out.runs:.3g} runs: more than the 2^64 run ids of "
                         "the engine's random streams; use fewer")
    return out
