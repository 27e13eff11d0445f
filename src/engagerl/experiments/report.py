"""``report.md``: the measured tables beside the paper's, cell by cell, and the claims checked."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from engagerl.experiments.claims import ClaimCheck
from engagerl.experiments.paper import TABLE_FILES, TABLES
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
            f"In this reproduction (seed {inp.seed}, runs the calibration did not see): "
            f"{score.hits}/{score.cells} means inside the paper's IQR "
            f"(normalised distance {score.distance:.3f}).", "",
        ]
    else:
        lines += ["No setting of this configuration was fitted.", ""]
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
    lines += ["## Claims", "",
              "| id | claim | criterion | measured | result |", "|---|---|---|---|---|"]
    for c in inp.claims:
        lines.append(f"| {c.id} | {c.claim} | {c.criterion} | {c.measured} | "
                     f"{'PASS' if c.passed else 'FAIL'} |")
    lines += ["", "## Figures", ""]
    for label, path in inp.figures.items():
        rel = path.relative_to(inp.out) if path.is_relative_to(inp.out) else path
        lines += [f"### {label}", "", f"![{label}]({rel.as_posix()})", ""]
    return "\n".join(lines)


def write_report(inp: ReportInputs, path: Path) -> Path:
    with atomic_open(path) as fh:
        fh.write(render(inp))
    return path
