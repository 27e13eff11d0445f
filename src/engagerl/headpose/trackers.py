"""Head-yaw samples from real trackers, cut into the trials of a session.

Readers turn a tracker's file into :class:`YawSamples` (time in seconds, yaw in degrees,
confidence); the rest are pure functions on arrays: dropping unreliable frames
(:func:`reliable`), cutting samples into trials between decision times (:func:`cut_trials`,
:func:`fixed_windows`), the yaw of each object from a scene description (:func:`cube_yaws`)
and the per-trial engagement estimates (:func:`estimate_trials`), which
:class:`engagerl.headpose.estimator.EngagementEstimator` computes ("Head-pose channel" in
``docs/model.md``).

Formats (samples in ``docs/examples/``, described in ``docs/robot.md``, "Trackers"):

* OpenFace 2.x ``FeatureExtraction`` CSV: columns ``timestamp`` (s from the start of the
  recording), ``confidence`` (0..1), ``success`` (0/1) and the head rotation ``pose_Rx``,
  ``pose_Ry``, ``pose_Rz`` in radians; the names carry a leading space (``" pose_Ry"``),
  which is ignored. The yaw is ``pose_Ry`` in degrees.
* plain CSV with a header ``timestamp,yaw_deg[,confidence]``;
* JSON lines, one object per sample: ``{"timestamp": t, "yaw_deg": y, "confidence": c}``
  (``confidence`` optional).
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
from array import array
from collections.abc import Generator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from engagerl.errors import UsageError
from engagerl.headpose.estimator import EngagementEstimator
from engagerl.limits import YAW_LIMIT, check_memory

FORMATS = ("auto", "openface", "csv", "jsonl")
"""Tracker file formats :func:`read_tracker` knows ("auto": from the name and header)."""
OPENFACE_COLUMNS = ("timestamp", "confidence", "success", "pose_Rx", "pose_Ry", "pose_Rz")
DEFAULT_MIN_CONFIDENCE = 0.8
"""Frames whose tracker confidence is below this are dropped (OpenFace reports 0..1)."""
TRIAL_BYTES = 1024
"""Memory one trial takes from cutting to the written row (its boundaries, sample indices,
:class:`TrialEstimate` and output columns; 0.56 KiB measured), for the size check."""


@dataclass(frozen=True)
class YawSamples:
    """One recording: per sample its time (s), head yaw (degrees), confidence and success."""

    time: np.ndarray
    yaw: np.ndarray
    confidence: np.ndarray
    """1.0 where the format has no confidence"""
    success: np.ndarray
    """bool; True where the format has no success flag"""

    def __len__(self) -> int:
        return int(self.time.size)

    def take(self, mask: np.ndarray) -> YawSamples:
        return YawSamples(self.time[mask], self.yaw[mask], self.confidence[mask],
                          self.success[mask])


# ---------------------------------------------------------------------------------------
# Pure functions.
def reliable(samples: YawSamples, min_confidence: float = DEFAULT_MIN_CONFIDENCE) -> np.ndarray:
    """Mask of the frames to keep: tracked (success) with confidence >= ``min_confidence``."""
    return samples.success & (samples.confidence >= min_confidence)


def cut_trials(times: np.ndarray, boundaries: Sequence[float] | np.ndarray) -> list[np.ndarray]:
    """Indices of the samples of each trial: trial i holds the times in
    [boundaries[i], boundaries[i + 1]) (``times`` sorted; len(boundaries) - 1 trials)."""
    b = np.asarray(boundaries, dtype=np.float64)
    if b.ndim != 1 or b.size < 2 or np.any(np.diff(b) < 0):
        raise UsageError("trial boundaries must be at least two non-decreasing times")
    cuts = np.searchsorted(np.asarray(times), b, side="left")
    return [np.arange(cuts[i], cuts[i + 1]) for i in range(b.size - 1)]


def fixed_windows(times: np.ndarray, seconds: float) -> np.ndarray:
    """Boundaries of consecutive windows of ``seconds`` from the first sample on, covering
    every sample (the last window may be partly empty)."""
    if not (math.isfinite(seconds) and seconds > 0):
        raise UsageError(f"--trial-seconds must be a positive number of seconds, not {seconds}")
    t = np.asarray(times, dtype=np.float64)
    if t.size == 0:
        raise UsageError("the recording has no samples to cut into windows")
    length = float(t[-1]) - float(t[0])
    span = length / seconds  # Python floats: inf for a tiny window, without a warning
    if not span < 2**62:
        raise UsageError(f"--trial-seconds {seconds:g} cuts {length:g} s into more than 2^62 "
                         "windows; choose longer windows")
    n = int(math.floor(span)) + 1
    # By arithmetic, before the boundaries or a trial is made (1e-9 s windows of a minute's
    # recording would ask for terabytes).
    check_memory(n * TRIAL_BYTES, f"--trial-seconds {seconds:g}: {n} windows of {length:g} s",
                 hint="choose longer windows")
    return t[0] + seconds * np.arange(n + 1)


def yaw_towards(head: Sequence[float], target: Sequence[float]) -> float:
    """Head yaw (degrees) of a person at ``head`` facing ``target``, both in the camera's
    frame (x right in the image, y down, z away from the camera, as OpenFace's pose_T).

    Yaw 0 faces the camera (direction -z); a rotation by yaw about the vertical axis turns
    the facing direction (0, 0, -1) into (-sin yaw, 0, -cos yaw), so
    yaw = atan2(-(x_t - x_h), -(z_t - z_h)). The height (y) does not enter.
    """
    dx = float(target[0]) - float(head[0])
    dz = float(target[2]) - float(head[2])
    if dx == 0.0 and dz == 0.0:
        raise UsageError("an object is straight above or below the head: its yaw is undefined")
    return math.degrees(math.atan2(-dx, -dz))


@dataclass(frozen=True)
class CubeLayout:
    """Where the objects the robot points at are, as yaws seen from the person's head."""

    yaws: Mapping[int, float]
    """action number (1-based) -> yaw (degrees) of its object"""
    yaw_sign: float = 1.0
    """multiplies the tracker's yaws (-1 where the tracker counts yaw the other way)"""

    def target(self, action: int) -> float:
        try:
            return self.yaws[action]
        except KeyError:
            raise UsageError(f"the scene has no object for action {action} (it has "
                             f"{', '.join(map(str, sorted(self.yaws)))})") from None


def cube_yaws(scene: Mapping[str, Any]) -> CubeLayout:
    """The :class:`CubeLayout` of a parsed scene description (see ``docs/robot.md``, "Scene
    files"): ``head = [x, y, z]`` and ``[[cube]]`` tables with ``action`` and either
    ``position = [x, y, z]`` (camera frame, any one length unit) or ``yaw`` (degrees)."""
    cubes = scene.get("cube")
    if not isinstance(cubes, list) or not cubes:
        raise UsageError("the scene needs [[cube]] tables, one per action, each with "
                         "'action' and 'position' or 'yaw'")
    unknown = set(scene) - {"head", "cube", "yaw_sign"}
    if unknown:
        raise UsageError(f"unknown scene key(s) {', '.join(sorted(unknown))}; valid: head, "
                         "cube, yaw_sign")
    head = scene.get("head")
    sign = scene.get("yaw_sign", 1)
    if sign not in (1, -1) or isinstance(sign, bool):
        raise UsageError("scene yaw_sign must be 1 or -1")
    yaws: dict[int, float] = {}
    for i, c in enumerate(cubes, start=1):
        if not isinstance(c, Mapping):
            raise UsageError(f"scene cube {i} must be a table")
        bad = set(c) - {"action", "position", "yaw", "name"}
        if bad:
            raise UsageError(f"scene cube {i}: unknown key(s) {', '.join(sorted(bad))}; valid: "
                             "action, position, yaw, name")
        a = c.get("action")
        if not isinstance(a, int) or isinstance(a, bool) or a < 1:
            raise UsageError(f"scene cube {i} needs 'action', a whole number >= 1")
        if a in yaws:
            raise UsageError(f"scene cube {i}: action {a} has two objects")
        if ("position" in c) == ("yaw" in c):
            raise UsageError(f"scene cube {i} (action {a}) needs exactly one of 'position' "
                             "and 'yaw'")
        if "yaw" in c:
            yaws[a] = _yaw(_finite(c["yaw"], f"scene cube {i} yaw"), f"scene cube {i}", "yaw")
        else:
            if head is None:
                raise UsageError("the scene gives cube positions but no 'head = [x, y, z]' "
                                 "(the person's head in the camera's frame)")
            yaws[a] = yaw_towards(_point(head, "scene head"),
                                  _point(c["position"], f"scene cube {i} position"))
    return CubeLayout(yaws, float(sign))


def _finite(x: object, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise UsageError(f"{what} must be a finite number, not {x!r}")
    return float(x)


def _point(p: object, what: str) -> tuple[float, float, float]:
    if not isinstance(p, list) or len(p) != 3:
        raise UsageError(f"{what} must be a list of three numbers [x, y, z]")
    x, y, z = (_finite(v, what) for v in p)
    return x, y, z


@dataclass(frozen=True)
class TrialEstimate:
    trial: int
    start: float
    end: float
    target_yaw: float
    n_samples: int
    """samples used (reliable frames inside the trial)"""
    n_dropped: int
    """frames of the trial dropped as unreliable"""
    msd: float
    h_hat: float
    e_hat: float
    e_hat_low: float
    e_hat_high: float


def estimate_trials(estimator: EngagementEstimator, samples: YawSamples, keep: np.ndarray,
                    boundaries: Sequence[float] | np.ndarray, targets: Sequence[float],
                    yaw_sign: float = 1.0) -> list[TrialEstimate]:
    """One :class:`TrialEstimate` per trial, the estimator updated trial by trial.

    A trial with too few reliable samples (none; one with ``msd_reference='mean'``) leaves
    the estimate where it was and has NaN ``msd``, ``h_hat`` and interval.
    """
    trials = cut_trials(samples.time, boundaries)
    if len(targets) != len(trials):
        raise UsageError(f"{len(trials)} trials but {len(targets)} target yaws")
    need = 2 if estimator.msd_reference == "mean" else 1
    b = np.asarray(boundaries, dtype=np.float64)
    out = []
    for i, idx in enumerate(trials):
        k = idx[keep[idx]]
        if k.size >= need:
            estimator.update(yaw_sign * samples.yaw[k], targets[i])
            msd, h, lo, hi = estimator.msd, estimator.h_hat, *estimator.interval
        else:
            msd = h = lo = hi = math.nan
        out.append(TrialEstimate(i + 1, float(b[i]), float(b[i + 1]), float(targets[i]),
                                 int(k.size), int(idx.size - k.size), msd, h,
                                 estimator.e_hat, lo, hi))
    return out


# ---------------------------------------------------------------------------------------
# Readers (the only functions here that touch files).
def _number(text: str, where: str, column: str) -> float:
    try:
        x = float(text)
    except (TypeError, ValueError):
        raise UsageError(f"{where}: {column}={text!r} is not a number") from None
    if not math.isfinite(x):
        raise UsageError(f"{where}: {column} is not finite")
    return x


def _yaw(x: float, where: str, column: str) -> float:
    if abs(x) > YAW_LIMIT:
        raise UsageError(f"{where}: {column}={x:g} is not a yaw in degrees "
                         f"[-{YAW_LIMIT:g}, {YAW_LIMIT:g}]")
    return x


def _finish(path: Path, t: array, y: array, c: array, s: Sequence[bool] | bytearray
            ) -> YawSamples:
    if not t:
        raise UsageError(f"tracker file {str(path)!r} has no samples")
    time = np.asarray(t)
    back = np.flatnonzero(np.diff(time) < 0)
    if back.size:
        raise UsageError(f"tracker file {str(path)!r}: timestamps go back at sample "
                         f"{int(back[0]) + 2} ({time[back[0]]} then {time[back[0] + 1]}); "
                         "samples must be in time order")
    return YawSamples(time, np.asarray(y), np.asarray(c), np.asarray(s, dtype=bool))


def _lines(path: Path) -> Generator[str, None, None]:
    """The file's lines one at a time (memory bounded by the line limit; a BOM dropped; a
    binary file, a huge line or bytes that are not UTF-8 refused in one line)."""
    from engagerl.io import iter_text_lines

    return iter_text_lines(path, what="tracker file")


def read_openface(path: str | os.PathLike[str]) -> YawSamples:
    """An OpenFace 2.x FeatureExtraction CSV (column names with or without their leading
    spaces); yaw = pose_Ry in degrees."""
    p = Path(path)
    t, y, c, s = array("d"), array("d"), array("d"), bytearray()  # 8 bytes a number
    with contextlib.closing(_lines(p)) as fh:
        reader = csv.reader(fh)
        header = [h.strip() for h in next(reader, [])]
        missing = [h for h in OPENFACE_COLUMNS if h not in header]
        if missing:
            raise UsageError(f"{str(p)!r} is not an OpenFace FeatureExtraction CSV: no "
                             f"column(s) {', '.join(missing)}")
        col = {h: header.index(h) for h in OPENFACE_COLUMNS}
        for line, row in enumerate(reader, start=2):
            if not row or all(not f.strip() for f in row):
                continue
            where = f"{str(p)!r} line {line}"
            if len(row) != len(header):
                raise UsageError(f"{where}: {len(row)} fields, the header has {len(header)}")
            vals = {h: _number(row[i].strip(), where, h) for h, i in col.items()}
            if vals["success"] not in (0.0, 1.0):
                raise UsageError(f"{where}: success must be 0 or 1")
            t.append(vals["timestamp"])
            y.append(_yaw(math.degrees(vals["pose_Ry"]), where, "pose_Ry in degrees"))
            c.append(vals["confidence"])
            s.append(vals["success"] == 1.0)
    return _finish(p, t, y, c, s)


def read_yaw_csv(path: str | os.PathLike[str]) -> YawSamples:
    """A plain CSV with header ``timestamp,yaw_deg[,confidence]``."""
    p = Path(path)
    t, y, c = array("d"), array("d"), array("d")
    with contextlib.closing(_lines(p)) as fh:
        reader = csv.DictReader(fh, skipinitialspace=True)
        header = [h.strip() for h in (reader.fieldnames or [])]
        reader.fieldnames = header
        missing = [h for h in ("timestamp", "yaw_deg") if h not in header]
        if missing:
            raise UsageError(f"{str(p)!r}: no column(s) {', '.join(missing)}; a yaw CSV has "
                             "the header timestamp,yaw_deg[,confidence]")
        has_conf = "confidence" in header
        for line, row in enumerate(reader, start=2):
            if all(v in (None, "") for v in row.values()):
                continue
            where = f"{str(p)!r} line {line}"
            if None in row or any(v is None for v in row.values()):
                raise UsageError(f"{where}: the row does not have the header's "
                                 f"{len(header)} fields")
            t.append(_number(row["timestamp"], where, "timestamp"))
            y.append(_yaw(_number(row["yaw_deg"], where, "yaw_deg"), where, "yaw_deg"))
            c.append(_number(row["confidence"], where, "confidence") if has_conf else 1.0)
    return _finish(p, t, y, c, bytearray(b"\x01") * len(t))


def read_yaw_jsonl(path: str | os.PathLike[str]) -> YawSamples:
    """JSON lines: one object per sample, ``timestamp``, ``yaw_deg``, optional
    ``confidence``."""
    p = Path(path)
    t, y, c = array("d"), array("d"), array("d")
    with contextlib.closing(_lines(p)) as fh:
        for line, text in enumerate(fh, start=1):
            if not text.strip():
                continue
            where = f"{str(p)!r} line {line}"
            try:
                obj = json.loads(text)
            except json.JSONDecodeError as exc:
                raise UsageError(f"{where}: not JSON ({exc.msg})") from None
            except RecursionError:  # [[[[...]]]]: the parser's recursion limit, not a sample
                raise UsageError(f"{where}: JSON nested too deeply (a sample is one flat "
                                 "object)") from None
            if not isinstance(obj, dict):
                raise UsageError(f"{where}: each line must be a JSON object")
            for key in ("timestamp", "yaw_deg"):
                if key not in obj:
                    raise UsageError(f"{where}: no {key!r} (a sample is "
                                     '{"timestamp": s, "yaw_deg": deg, "confidence": c})')
            vals = {}
            for key in ("timestamp", "yaw_deg", "confidence"):
                if key in obj:
                    v = obj[key]
                    if isinstance(v, bool) or not isinstance(v, (int, float)) \
                            or not math.isfinite(v):
                        raise UsageError(f"{where}: {key} must be a finite number, not {v!r}")
                    vals[key] = float(v)
            t.append(vals["timestamp"])
            y.append(_yaw(vals["yaw_deg"], where, "yaw_deg"))
            c.append(vals.get("confidence", 1.0))
    return _finish(p, t, y, c, bytearray(b"\x01") * len(t))


def detect_format(path: str | os.PathLike[str]) -> str:
    """'jsonl' for .jsonl/.ndjson names or a first line starting with '{'; 'openface' for a
    CSV header with a ``success`` or ``pose_*`` column; else 'csv'."""
    p = Path(path)
    if p.suffix.lower() in (".jsonl", ".ndjson"):
        return "jsonl"
    with contextlib.closing(_lines(p)) as fh:
        first = next(fh, "")
    if first.lstrip().startswith("{"):
        return "jsonl"
    names = {h.strip() for h in first.split(",")}
    if "success" in names or any(n.startswith("pose_") for n in names):
        return "openface"
    return "csv"


def read_tracker(path: str | os.PathLike[str], fmt: str = "auto") -> YawSamples:
    """The samples of a tracker file in one of :data:`FORMATS`."""
    if fmt not in FORMATS:
        raise UsageError(f"unknown tracker format {fmt!r}; valid: {', '.join(FORMATS)}")
    if fmt == "auto":
        fmt = detect_format(path)
    reader = {"openface": read_openface, "csv": read_yaw_csv, "jsonl": read_yaw_jsonl}[fmt]
    return reader(path)


def read_scene(path: str | os.PathLike[str]) -> CubeLayout:
    """A scene TOML file (see :func:`cube_yaws`)."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    from engagerl.io import read_text

    p = Path(path)
    if not p.is_file():
        raise UsageError(f"scene file {str(p)!r} does not exist")
    try:
        data = tomllib.loads(read_text(p, what="scene file"))
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"scene file {str(p)!r} is not valid TOML: {exc}") from None
    try:
        return cube_yaws(data)
    except UsageError as exc:
        raise UsageError(f"scene file {str(p)!r}: {exc}") from None
