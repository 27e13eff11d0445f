"""Tables I-IV in the scene beside the abstract head-pose channel's (``engagerl scene --tables``).

Both sides run the same experiment configuration, durations and number of runs; the abstract
side is :func:`engagerl.experiments.protocols.run_impulses` (the batched kernel), the scene side
:func:`engagerl.scene.session.scene_impulses`. Each cell is summarised by
:func:`engagerl.experiments.tables.measured_tables` (mean, std, quartiles, a 95 % bootstrap CI of
the mean). Two cells *match* when their 95 % confidence intervals overlap; the Welch statistic
``z = (m_scene - m_abstract) / sqrt(se_scene^2 + se_abstract^2)`` is given beside, so a reader
can see how far apart they are.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

from engagerl.experiments.paper import TABLES
from engagerl.experiments.protocols import run_impulses
from engagerl.experiments.settings import HeadposeExperiment
from engagerl.experiments.tables import TableRow, measured_tables
from engagerl.scene.session import scene_impulses
from engagerl.scene.sim import SceneSettings


@dataclass(frozen=True)
class CellComparison:
    table: str
    duration: int
    scene: TableRow
    abstract: TableRow

    @property
    def overlap(self) -> bool:
        a, b = self.scene.summary, self.abstract.summary
        return a.ci_low <= b.ci_high and b.ci_low <= a.ci_high

    @property
    def z(self) -> float:
        a, b = self.scene.summary, self.abstract.summary
        se = math.sqrt(a.std ** 2 / a.n + b.std ** 2 / b.n)
        return (a.mean - b.mean) / se if se > 0 else (0.0 if a.mean == b.mean else math.inf)


def compare_tables(exp: HeadposeExperiment, *, runs: int, seed: int, settings: SceneSettings,
                   durations: Sequence[int] | None = None,
                   progress: Callable[[Iterable[int]], Iterable[int]] | None = None,
                   workers: int = 1) -> list[CellComparison]:
    """Tables I-IV of the scene and of the abstract channel, cell by cell.

    ``workers``: processes for the scene's runs (the result does not depend on it).
    """
    ds = list(durations or exp.durations)
    scene = measured_tables(scene_impulses(exp, ds, runs=runs, seed=seed, settings=settings,
                                           progress=progress, workers=workers), seed=seed)
    abstract = measured_tables(run_impulses(exp, ds, runs=runs, seed=seed), seed=seed)
    out = []
    for t in TABLES:
        for rs, ra in zip(scene[t.key], abstract[t.key], strict=True):
            out.append(CellComparison(t.key, rs.duration, rs, ra))
    return out


def _fmt(row: TableRow, key: str) -> str:
    s = row.summary
    digits = 1 if key == "trials_to_90" else 2
    return f"{s.mean:.{digits}f} [{s.ci_low:.{digits}f}, {s.ci_high:.{digits}f}]"


def markdown(cells: Sequence[CellComparison], *, title: str) -> str:
    """The comparison as Markdown: one table per paper table, and the match counts."""
    lines = [f"### {title}", ""]
    by: Mapping[str, list[CellComparison]] = {t.key: [c for c in cells if c.table == t.key]
                                              for t in TABLES}
    for t in TABLES:
        rows = by[t.key]
        if not rows:
            continue
        lines += [f"Table {t.number} ({t.title}): mean [95 % CI]", "",
                  "| D | scene | abstract | z | CIs overlap |", "|---|---|---|---|---|"]
        for c in rows:
            cens = ""
            if t.key == "trials_to_90" and (c.scene.censored or c.abstract.censored):
                cens = f" (censored {c.scene.censored} / {c.abstract.censored})"
            lines.append(f"| {c.duration} | {_fmt(c.scene, t.key)} | {_fmt(c.abstract, t.key)} "
                         f"| {c.z:+.2f} | {'yes' if c.overlap else 'no'}{cens} |")
        lines.append("")
    n_ok = sum(c.overlap for c in cells)
    n_z = sum(abs(c.z) < 1.96 for c in cells)
    per = ", ".join(f"{t.number} {sum(c.overlap for c in by[t.key])}/{len(by[t.key])}"
                    for t in TABLES if by[t.key])
    lines.append(f"CIs overlap in {n_ok} of {len(cells)} cells (Tables {per}); "
                 f"|z| < 1.96 in {n_z} of {len(cells)}.")
    return "\n".join(lines) + "\n"
