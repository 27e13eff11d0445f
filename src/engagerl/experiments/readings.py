"""The readings of the seed paper's Section III.B, each a named setting of the calibration.

The head-pose estimator and its protocol were never published, so a reproduction is a search
over readings of the text. :data:`READINGS` names each one: settings it fixes (applied to the
base configuration) and dimensions it adds to or replaces in the calibration's search space
(:data:`engagerl.experiments.calibration.SEARCH_SPACE`). :func:`run_readings` calibrates each
reading with the same (small) budget, then scores the best candidate of each on held-out seeds
(:func:`engagerl.experiments.seeds.score_seeds`), and writes ``readings.csv``, ``readings.md``
and the Table III / Table IV trade-off figure. ``engagerl readings`` is its command line.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from engagerl.errors import UsageError
from engagerl.experiments import calibration as cal
from engagerl.experiments.seeds import TABLE_LABELS, SeedsSummary, score_seeds
from engagerl.experiments.settings import HeadposeExperiment
from engagerl.io import atomic_open, atomic_path, write_csv_atomic


@dataclass(frozen=True)
class Reading:
    name: str
    what: str
    fixed: Mapping[str, Any] = field(default_factory=dict)
    """candidate-style settings (``person.*``, ``rule.*``, ``protocol.*``) applied to the base"""
    dims: tuple[cal.Dimension, ...] = ()
    """dimensions added to the search space (replacing any of the same name)"""

    def space(self, base: Sequence[cal.Dimension] = cal.SEARCH_SPACE
              ) -> tuple[cal.Dimension, ...]:
        names = {d.name for d in self.dims} | set(self.fixed)
        return tuple(d for d in base if d.name not in names) + self.dims

    def base(self, exp: HeadposeExperiment) -> HeadposeExperiment:
        return cal.apply(exp, dict(self.fixed), name=f"{exp.name}+{self.name}")


READINGS: tuple[Reading, ...] = (
    Reading("as-calibrated", "the calibration's own space: eta1 0.1, eta2 0.05, one action, "
                             "reward on e_hat and its change, e_hat from the dynamics, n = 5, "
                             "Table IV on e >= 9"),
    Reading("eta-free", "the engagement rates of III.B searched (eta1 0.05-0.5, eta2 0.02-0.2; "
                        "the paper gives none for III.B)",
            dims=(cal.Dimension("person.eta1", "log", 0.05, 0.5, why="re-engagement rate"),
                  cal.Dimension("person.eta2", "log", 0.02, 0.2, why="forgetting rate"))),
    Reading("six-actions", "six actions (cubes at +-10, +-30, +-50 degrees), pointing among "
                           "them, instead of one", fixed={"person.n_actions": 6}),
    Reading("instant-estimate", "MSD mapped to e_hat directly (e_hat = 5 (H_hat + 1)) instead "
                                "of through the dynamics on H_hat",
            fixed={"person.hp_map": "instant"}),
    Reading("reward-true-delta", "the reward's change term from the real engagement, "
                                 "lam * 2 (e - e_prev), its level term from e_hat, instead of "
                                 "both from e_hat", fixed={"person.hp_reward_delta": "true"}),
    Reading("obs-window", "the observation window n searched (3, 5, 10, 20 samples a trial)",
            dims=(cal.Dimension("person.hp_n_obs", "choice", choices=(3, 5, 10, 20),
                                why="head-pose samples per trial"),)),
    Reading("protocol-wide", "learning before the perturbation 50-1000 trials, metric window "
                             "20-150 trials",
            dims=(cal.Dimension("protocol.onset", "choice",
                                choices=(50, 100, 200, 300, 500, 1000)),
                  cal.Dimension("protocol.window", "choice",
                                choices=(20, 30, 50, 75, 100, 150)))),
    Reading("t90-pre-level", "Table IV: back at 90 % of the run's own level before the "
                             "perturbation", fixed={"rule.recovery": "pre-level"}),
    Reading("t90-estimate", "Table IV: the estimate e_hat back at 9",
            fixed={"rule.recovery": "estimate"}),
    Reading("eta-free+t90-pre-level", "eta-free and t90-pre-level together",
            fixed={"rule.recovery": "pre-level"},
            dims=(cal.Dimension("person.eta1", "log", 0.05, 0.5, why="re-engagement rate"),
                  cal.Dimension("person.eta2", "log", 0.02, 0.2, why="forgetting rate"))),
)
READING_NAMES = tuple(r.name for r in READINGS)


def get_reading(name: str) -> Reading:
    for r in READINGS:
        if r.name == name:
            return r
    raise UsageError(f"unknown reading {name!r}; valid: {', '.join(READING_NAMES)}")


@dataclass(frozen=True)
class Budget:
    """The calibration budget given to every reading (``engagerl calibrate``'s options)."""

    samples: int = 80
    agents: int = 6
    runs: int = 50
    generations: int = 10
    children: int = 8
    elite: int = 4
    refine_runs: int = 100
    validate: int = 4
    validate_runs: int = 200

    def evaluations(self) -> int:
        return cal.total_evaluations(self.samples, self.agents, self.generations,
                                     self.children, self.elite, self.validate)

    def flags(self) -> str:
        return (f"--samples {self.samples} --agents {self.agents} --runs {self.runs} "
                f"--generations {self.generations} --children {self.children} "
                f"--elite {self.elite} --refine-runs {self.refine_runs} "
                f"--validate {self.validate} --validate-runs {self.validate_runs}")


@dataclass
class ReadingResult:
    reading: Reading
    best: cal.Evaluated
    experiment: HeadposeExperiment
    held_out: SeedsSummary
    seconds: float

    def row(self) -> dict[str, Any]:
        b, h = self.best, self.held_out
        r: dict[str, Any] = {"reading": self.reading.name, "validation_hits": b.score.hits}
        for key, label in TABLE_LABELS.items():
            r[f"validation_{label}"] = b.score.per_table()[key]
        r["validation_claims"] = b.claims_passed
        r["validation_meta_active"] = int(b.meta_active)
        r["heldout_median_hits"] = float(np.median(h.hits()))
        for key, label in TABLE_LABELS.items():
            r[f"heldout_median_{label}"] = float(np.median(
                [o.score.per_table()[key] for o in h.outcomes]))
        r["heldout_median_medians_in_iqr"] = float(np.median(h.medians()))
        r["heldout_median_claims"] = float(np.median(h.claims()))
        r["heldout_seeds"] = " ".join(map(str, h.seeds))
        r["seconds"] = round(self.seconds, 1)
        r["candidate"] = json.dumps(b.candidate, sort_keys=True, default=str)
        return r


def run_readings(base: HeadposeExperiment, readings: Sequence[Reading], budget: Budget, *,
                 seed: int, held_out: Sequence[int], runs: int = 50, tcds_runs: int = 10,
                 progress: Callable[[int], None] | None = None,
                 log: Callable[[str], None] | None = None) -> list[ReadingResult]:
    """Calibrate each reading (same budget and search seed), then score its best on
    ``held_out`` seeds at the paper's 50 runs."""
    import time

    out = []
    for rd in readings:
        t0 = time.perf_counter()
        rbase = rd.base(base)
        res = cal.calibrate(rbase, space=rd.space(), samples=budget.samples,
                            agents_per_sample=budget.agents, runs=budget.runs,
                            generations=budget.generations, children=budget.children,
                            elite=budget.elite, refine_runs=budget.refine_runs,
                            validate=budget.validate, validate_runs=budget.validate_runs,
                            seed=seed, progress=progress)
        best = res.best
        exp = res.best_experiment(name=f"reading-{rd.name}")
        summary = score_seeds(exp, held_out, runs=runs, tcds_runs=tcds_runs)
        rr = ReadingResult(rd, best, exp, summary, time.perf_counter() - t0)
        out.append(rr)
        if log is not None:
            log(f"{rd.name}: validation {best.score.hits}/40, held-out median "
                f"{np.median(summary.hits()):g}/40 ({rr.seconds:.0f} s)")
    return out


def render(results: Sequence[ReadingResult], budget: Budget, *, seed: int, command: str
           ) -> str:
    lines = [
        "# Readings of Section III.B", "",
        f"Written by `{command}`.", "",
        f"Every reading was calibrated with the same budget ({budget.flags()}, "
        f"{budget.evaluations()} candidates each, search seed {seed}) from the `calibrated` "
        "configuration, then its selected candidate was scored on held-out seeds at 50 runs. "
        "Validation: the calibration's own last stage. Held-out: median over the seeds "
        "(the cells are still the calibration's targets; only the seeds are new).", "",
        "| reading | what | validation: means in IQR (I/II/III/IV), claims of 6 | held-out "
        "median: means in IQR | I | II | III | IV | medians in IQR | claims of 10 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        row = r.row()
        per = "/".join(str(row[f"validation_{lb}"]) for lb in TABLE_LABELS.values())
        lines.append(
            f"| `{r.reading.name}` | {r.reading.what} | {row['validation_hits']} ({per}), "
            f"{row['validation_claims']} | {row['heldout_median_hits']:g} | "
            + " | ".join(f"{row[f'heldout_median_{lb}']:g}" for lb in TABLE_LABELS.values())
            + f" | {row['heldout_median_medians_in_iqr']:g} | {row['heldout_median_claims']:g} |")
    goal = [r for r in results if r.row()["heldout_median_IV"] >= 7
            and r.row()["heldout_median_hits"] >= 34]
    lines += ["", "Goal (Table IV >= 7/10 with >= 34/40 in all, as the held-out median): "
              + ("reached by " + ", ".join(f"`{r.reading.name}`" for r in goal) if goal
                 else "not reached by any reading at this budget."), ""]
    return "\n".join(lines)


def tradeoff_figure(rows: Sequence[Mapping[str, Any]], path: Path, dpi: int = 110) -> Path:
    """Table III against Table IV (held-out median means inside the IQR), one point per
    reading (readings that land on the same point share it); ``rows``: :meth:`ReadingResult.
    row` dictionaries, or the rows of ``readings.csv``."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    points: dict[tuple[float, float], list[int]] = {}
    key = []
    for i, row in enumerate(rows, start=1):
        xy = (float(row["heldout_median_III"]), float(row["heldout_median_IV"]))
        points.setdefault(xy, []).append(i)
        key.append(f"{i}  {row['reading']} ({float(row['heldout_median_hits']):g}/40)")
    fig, ax = plt.subplots(figsize=(8.5, 5))
    for k, ((x, y), ids) in enumerate(sorted(points.items())):
        ax.plot(x, y, "o", color="#1f4e79")
        ax.annotate(",".join(map(str, ids)), (x, y), textcoords="offset points",
                    xytext=(4, 5 + 12 * (k % 2)), fontsize=8)  # neighbours: one up, one down
    ax.text(1.03, 1.0, "held-out median of\nall 40 means in IQR:\n\n" + "\n".join(key),
            transform=ax.transAxes, va="top", fontsize=8)
    ax.axhline(7, color="#b2182b", ls=":", lw=0.9, label="goal: Table IV >= 7")
    ax.set_xlim(-0.5, 10.5)
    ax.set_ylim(-0.5, 10.5)
    ax.set_xlabel("Table III means inside the paper's IQR (held-out median, of 10)")
    ax.set_ylabel("Table IV means inside the paper's IQR (held-out median, of 10)")
    ax.set_title("Readings of III.B: the Table III / Table IV trade-off")
    ax.legend(loc="upper left", fontsize=8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path


def write_readings(results: Sequence[ReadingResult], budget: Budget, directory: Path, *,
                   seed: int, command: str) -> dict[str, Path]:
    directory.mkdir(parents=True, exist_ok=True)
    rows = [r.row() for r in results]
    csv_path = directory / "readings.csv"
    write_csv_atomic(csv_path, {k: [row[k] for row in rows] for k in rows[0]})
    md_path = directory / "readings.md"
    with atomic_open(md_path) as fh:
        fh.write(render(results, budget, seed=seed, command=command))
    fig = tradeoff_figure(rows, directory / "tradeoff_table3_table4.png")
    return {"csv": csv_path, "md": md_path, "figure": fig}
