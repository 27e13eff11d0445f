"""``report.md``: the measured tables beside the paper's, cell by cell, and the claims checked."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from engagerl.experiments.claims import ClaimCheck
from engagerl.experiments.paper import TABLE_FILES, TABLES
from engagerl.experiments.seeds import TABLE_LABELS, DistributionScore, SeedsSummary
from engagerl.experiments.settings import HeadposeExperiment
from engagerl.experiments.tables import TableRow, TableScore, in_iqr
from engagerl.io import atomic_open

TICK, CROSS = "yes", "no"
REPORT_SECTIONS = ("## Configuration", "## Calibration", "## Tables I-IV beside the paper",
                   "## Claims", "## Figures")


@dataclass(frozen=True)
class ReportInputs:
    exp: HeadposeExperiment
    seed: int
    quick: bool
    runs: int
    tcds_runs: int
    tables: Mapping[str, Sequence[TableRow]]
    score: TableScore
    claims: Sequence[ClaimCheck]
    figures: Mapping[str, Path]
    seconds: float
    out: Path
    dist: DistributionScore | None = None
    seeds: SeedsSummary | None = None


def _f(x: float, digits: int = 3) -> str:
    return f"{x:.{digits}f}"


def _settings_rows(exp: HeadposeExperiment) -> list[str]:
    fitted = set(exp.fitted)
    task = exp.task([exp.mu_base])
    params = exp.params()
    rows = ["| setting | value | chosen by |", "|---|---|---|"]
    person_keys = ["width", "hp_width", "hp_k", "hp_noise_correction", "hp_msd_reference",
                   "hp_map", "hp_n_obs", "sigma_n", "hp_wrong_spread", "sampling", "n_actions"]
    for k in person_keys:
        name = f"person.{k}"
        rows.append(f"| `{name}` | {getattr(task, k)!s} | "
                    f"{'calibration' if name in fitted else 'fixed'} |")
    rows.append(f"| `meta_sigma` | {exp.meta_sigma} | "
                f"{'calibration' if 'meta_sigma' in fitted else 'fixed'} |")
    for k in ("gamma", "alpha_c", "alpha_a", "alpha_q", "tau1", "tau2", "mu", "gain"):
        name = f"agent.{k}"
        rows.append(f"| `{name}` | {params[k]:.4g} | "
                    f"{'calibration' if name in fitted else 'fixed'} |")
    for k in ("onset", "window"):
        name = f"protocol.{k}"
        rows.append(f"| `{name}` | {getattr(exp, k)} | "
                    f"{'calibration' if name in fitted else 'fixed'} |")
    return rows


def render(inp: ReportInputs) -> str:
    exp, score = inp.exp, inp.score
    n_pass = sum(c.passed for c in inp.claims)
    medians = sum(in_iqr(r.summary.median, pt, r.duration) for pt in TABLES
                  for r in inp.tables[pt.key] if r.duration <= len(pt.rows))
    lines: list[str] = [
        "# Reproduction of the seed paper's head-pose experiments",
        "",
        f"Written by `engagerl reproduce` (configuration `{exp.name}`, seed {inp.seed}"
        f"{', --quick' if inp.quick else ''}) in {inp.seconds:.1f} s.",
        "",
        f"**Tables I-IV: {score.hits}/{score.cells} measured means inside the paper's "
        f"interquartile range. Claims: {n_pass}/{len(inp.claims)} pass.**",
        "",
        f"For comparison of the distributions, not only the means: {medians}/{score.cells} "
        "measured medians lie inside the paper's interquartile range (compare the std and "
        "quartile columns below).",
        "",
    ]
    if inp.quick:
        lines += ["> `--quick`: fewer runs than the paper; the numbers are a smoke test, not the "
                  "reproduction.", ""]
    lines += [
        "## Configuration", "",
        exp.description or "(no description)", "",
        f"Head-pose experiments: model `{exp.model}`, {inp.runs} runs per condition, impulse "
        f"after trial {exp.onset} (mu* {exp.mu_base:g} -> {exp.mu_perturbed:g}), metric window of "
        f"{exp.window} trials from the onset; Fig. 1: {inp.tcds_runs} runs per model on the TCDS "
        "task (preset `tcds-best`).", "",
        *_settings_rows(exp), "",
        "## Calibration", "",
    ]
    if exp.fitted:
        lines += [
            "Settings fitted: " + ", ".join(f"`{k}`" for k in exp.fitted) + ".", "",
            "Fitted against: the means of the 40 cells of Tables I-IV (4 metrics x durations "
            "1..10), scored by how many lie inside the paper's interquartile range and by a "
            "loss that measures how far the others lie outside it, plus points for each "
            "head-pose claim that holds (the search and its constraints: "
            "`docs/reproduction.md`, Calibration).", "",
            f"How: {exp.provenance}", "",
            "The table cells and the claims are the calibration's targets: a reproduction "
            "scores the fit on what it was fitted to, not out of sample. The calibration ran on "
            "other seeds, so only the random streams here are new. "
            f"In this reproduction (seed {inp.seed}): {score.hits}/{score.cells} means inside "
            f"the paper's IQR (normalised distance {score.distance:.3f}); `--seeds` shows how "
            "much of that is the seed.", "",
            "Other readings of the paper's Section III.B, each calibrated with one budget and "
            "scored on held-out seeds (`engagerl readings`; `docs/reproduction.md`, Readings): "
            "none reaches Table IV >= 7/10 with >= 34/40 cells in all.", "",
        ]
    else:
        lines += ["No setting of this configuration was fitted.", ""]
    if inp.seeds is not None:
        lines += inp.seeds.render(inp.runs)
    lines += ["## Tables I-IV beside the paper", "",
              "Measured: mean [95 % bootstrap CI of the mean], std, 25th percentile, median and "
              "75th percentile over runs. Paper: the seed paper's cell. `in IQR`: the measured "
              "mean lies inside the paper's 25-75 % range.", ""]
    for pt in TABLES:
        rows = inp.tables[pt.key]
        hits = sum(in_iqr(r.summary.mean, pt, r.duration) for r in rows
                   if r.duration <= len(pt.rows))
        lines += [f"### Table {pt.number} - {pt.title} (`tables/{TABLE_FILES[pt.key]}`)", "",
                  "| D | mean [95 % CI] | std | q25 | median | q75 | paper mean | paper std "
                  "| paper q25 | paper q75 | in IQR |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            s, d = r.summary, r.duration
            if d > len(pt.rows):
                continue
            flag = TICK if in_iqr(s.mean, pt, d) else CROSS
            cens = f" ({r.censored} censored)" if r.censored else ""
            lines.append(
                f"| {d} | {_f(s.mean)} [{_f(s.ci_low)}, {_f(s.ci_high)}]{cens} | {_f(s.std)} | "
                f"{_f(s.q25)} | {_f(s.median)} | {_f(s.q75)} | {pt.cell(d, 'mean'):g} | "
                f"{pt.cell(d, 'std'):g} | "
                f"{pt.cell(d, 'q25'):g} | {pt.cell(d, 'q75'):g} | {flag} |")
        lines += ["", f"Inside the paper's IQR: {hits}/{len(rows)}.", ""]
    if inp.dist is not None:
        lines += _distribution_lines(inp.dist, score)
    lines += ["## Claims", "",
              "| id | claim | criterion | measured | result |", "|---|---|---|---|---|"]
    for c in inp.claims:
        lines.append(f"| {c.id} | {c.claim} | {c.criterion} | {c.measured} | "
                     f"{'PASS' if c.passed else 'FAIL'} |")
    lines += ["", C3_NOTE, ""]
    lines += ["## Figures", ""]
    captions = figure_captions(inp)
    for label, path in inp.figures.items():
        rel = path.relative_to(inp.out) if path.is_relative_to(inp.out) else path
        lines += [f"### {label}", "", f"![{label}]({rel.as_posix()})", "",
                  captions.get(label, ""), ""]
    return "\n".join(lines)


C3_NOTE = (
    "C3 and the published code. The authors' own code, run under GNU Octave with the stored "
    "parameters of `kalman-ql` (20 runs), alternates between block types (block means 4.97, "
    "1.35, 6.40, 3.03, 5.70) rather than declining, and about a fifth of its runs collapse to "
    "zero engagement for good; this project's `kalman-ql` agrees with it block by block. So C3 "
    "as the paper words it (\"progressively decreased\") is not a property of the published code "
    "at those parameters: its FAIL here is a failure of the paper's sentence, not of the engine.")


def _distribution_lines(dist: DistributionScore, score: TableScore) -> list[str]:
    lines = ["### Distributions, not only means", "",
             "Per table: means and medians inside the paper's IQR; the overlap of our "
             "interquartile range with the paper's (length of the intersection over that of the "
             "union, mean over the 10 cells); our std over the paper's (median over the cells, and "
             "its range).", "",
             "| table | means in IQR | medians in IQR | IQR overlap | std ratio ours / paper |",
             "|---|---|---|---|---|"]
    per = score.per_table()
    for key, label in TABLE_LABELS.items():
        sr = dist.std_ratio[key]
        lines.append(f"| {label} | {per[key]}/10 | {dist.medians_in_iqr[key]}/10 | "
                     f"{dist.mean_overlap(key):.2f} | {dist.std_ratio_median(key):.2f} "
                     f"({min(sr):.2f}-{max(sr):.2f}) |")
    return [*lines, ""]


def figure_captions(inp: ReportInputs) -> dict[str, str]:
    """One line per figure: what is plotted, and from how many runs."""
    exp, n = inp.exp, inp.runs
    nd = len(exp.durations)
    return {
        "Fig. 1": f"Engagement (top), beta and sigma of meta on the TCDS task, {inp.tcds_runs} "
                  "runs per model (preset `tcds-best`): mean over runs, band 25-75 % of runs.",
        "Fig. 2": "One run of the step protocol (mu* 5 -> 10 after 100 trials): the real "
                  "(simulated) engagement and its estimate from head pose.",
        "Fig. 3": f"Step changes of mu* every {exp.step_period} trials, {n} runs: engagement "
                  "(mean, band 25-75 % of runs) and executed parameter (mean +- std).",
        "Fig. 4": f"Impulses of {', '.join(map(str, exp.figure_durations))} trials after trial "
                  f"{exp.onset}, {n} runs each: engagement (mean, band 25-75 %) and executed "
                  "parameter (mean +- std).",
        "Fig. 5": f"Engagement MAD and parameter MAD against impulse duration, {n} runs per "
                  f"duration ({nd} durations): mean with the 25-75 % bar of runs, beside the "
                  "paper's Tables I-II (mean, IQR band); open markers: means outside our own "
                  "quartile bar (skewed cells).",
        "Fig. 6": f"Engagement MAD and parameter MAD against the head-pose noise sigma_n, a "
                  f"{exp.noise_duration}-trial impulse, {n} runs per level "
                  f"({len(exp.noise_levels)} levels): mean with the 25-75 % bar, beside the "
                  "paper's reading (its D = 1 cell of Tables I-II at sigma_n = 1, and robust "
                  "up to sigma_n = 2); open markers: means outside our own quartile bar.",
    }


def write_report(inp: ReportInputs, path: Path) -> Path:
    with atomic_open(path) as fh:
        fh.write(render(inp))
    return path
