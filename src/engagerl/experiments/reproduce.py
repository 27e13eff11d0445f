"""``engagerl reproduce``: every artefact of the seed paper from one command.

Fig. 1 (TCDS task, three models), Fig. 2 (one run, estimated vs real engagement), Fig. 3 (step
changes), Fig. 4 (impulses of 1, 2, 5, 10 trials), Tables I-IV and Fig. 5 (impulses of 1..10
trials), Fig. 6 (noise sweep), then ``report.md`` with the tables beside the paper's and the
claims checked.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from engagerl.experiments import claims as claims_mod
from engagerl.experiments import figures
from engagerl.experiments.report import ReportInputs, write_report
from engagerl.experiments.seeds import (
    SeedOutcome,
    SeedsSummary,
    cell_stats,
    check_claims,
    distribution_score,
    run_protocols,
    score_seeds,
)
from engagerl.experiments.settings import HeadposeExperiment
from engagerl.experiments.tables import (
    TableScore,
    measured_tables,
    score_means,
    table_means,
    write_tables,
)
from engagerl.io import write_csv_atomic

TCDS_RUNS = 10  # seed paper, Fig. 1: 10 simulations per algorithm
QUICK_RUNS = 10
QUICK_TCDS_RUNS = 3
QUICK_NOISE_LEVELS = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)

SEED_SCORES_FILE = "seed_scores.csv"
FIGURE_FILES = {
    "Fig. 1": "figures/fig1_tcds.png",
    "Fig. 2": "figures/fig2_estimate_vs_real.png",
    "Fig. 3": "figures/fig3_step_changes.png",
    "Fig. 4": "figures/fig4_impulses.png",
    "Fig. 5": "figures/fig5_mad_vs_duration.png",
    "Fig. 6": "figures/fig6_mad_vs_noise.png",
}


@dataclass
class Reproduction:
    out: Path
    exp: HeadposeExperiment
    score: TableScore
    claims: list[claims_mod.ClaimCheck]
    files: list[Path]
    seconds: float
    seeds: SeedsSummary | None = None


class _Progress:
    """A tqdm bar on stderr (or nothing)."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc="reproduce", unit="step", file=sys.stderr,
                            leave=True, dynamic_ncols=True)

    def step(self, label: str) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(label, refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def reproduce(exp: HeadposeExperiment, out: Path, *, seed: int = 0, quick: bool = False,
              progress: bool = True, seeds: Sequence[int] | None = None) -> Reproduction:
    """Run every protocol of the paper under ``exp`` and write figures, tables and report.

    ``seeds``: also score the reproduction at each of these seeds (figures and tables are those
    of ``seeds[0]``, which replaces ``seed``), report the distribution of the score beside the
    spread that the sampling alone explains, and write ``tables/seed_scores.csv``.
    """
    t0 = time.perf_counter()
    out = Path(out)
    runs = QUICK_RUNS if quick else exp.runs
    tcds_runs = QUICK_TCDS_RUNS if quick else TCDS_RUNS
    if quick:
        exp = replace(exp, noise_levels=QUICK_NOISE_LEVELS)
    dpi = 60 if quick else 110
    n_resamples = 200 if quick else 2000
    if seeds is not None:
        seeds = list(seeds)
        seed = seeds[0]
    bar = _Progress(12 + (len(seeds) if seeds else 0), progress)
    summary: SeedsSummary | None = None
    try:
        pr = run_protocols(exp, seed=seed, runs=runs, tcds_runs=tcds_runs)
        tcds, fig2, step, impulses, sweep = pr.tcds, pr.fig2, pr.step, pr.impulses, pr.sweep
        for label in ("Fig. 1 runs", "Figs. 2-3 runs", "Tables I-IV runs", "Fig. 6 runs"):
            bar.step(label)
        tables = measured_tables(impulses, seed=seed, n_resamples=n_resamples)
        files = write_tables(tables, out / "tables")
        score = score_means(table_means(tables), [r.duration for r in tables["engagement_mad"]])
        bar.step("tables")
        paths = {k: out / v for k, v in FIGURE_FILES.items()}
        figures.figure1(tcds, paths["Fig. 1"], dpi)
        bar.step("Fig. 1")
        figures.figure2(fig2, exp.mu_base, paths["Fig. 2"], dpi)
        bar.step("Fig. 2")
        figures.figure3(step, exp.mu_base, paths["Fig. 3"], dpi)
        bar.step("Fig. 3")
        figures.figure4(impulses, exp.figure_durations, exp.onset, paths["Fig. 4"], dpi)
        bar.step("Fig. 4")
        figures.figure5(impulses, paths["Fig. 5"], dpi)
        bar.step("Fig. 5")
        figures.figure6(sweep, paths["Fig. 6"], dpi)
        bar.step("Fig. 6")
        checks = check_claims(exp, pr)
        durations = sorted(impulses)
        cells = cell_stats(impulses)
        dist = distribution_score(cells, durations)
        if seeds is not None:
            first = SeedOutcome(seed, cells, score, dist, tuple(checks))
            summary = score_seeds(exp, seeds, runs=runs, tcds_runs=tcds_runs,
                                  first=(first, pr), progress=bar.step)
            seed_csv = out / "tables" / SEED_SCORES_FILE
            write_csv_atomic(seed_csv, summary.csv_columns())
            files.append(seed_csv)
        seconds = time.perf_counter() - t0
        report = write_report(ReportInputs(exp, seed, quick, runs, tcds_runs, tables, score,
                                           checks, paths, seconds, out, dist, summary),
                              out / "report.md")
        bar.step("report")
    finally:
        bar.close()
    return Reproduction(out, exp, score, checks, [*files, *paths.values(), report],
                        time.perf_counter() - t0, summary)
