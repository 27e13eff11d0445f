"""The comparison's files: compare.md, compare.csv, compare_tables.csv, figures, manifest."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from engagerl.compare.run import (
    CSV_COLUMNS,
    QUICK_WARNING,
    REFERENCE,
    TABLE_METRICS,
    Comparison,
    manifest,
    to_json,
)
from engagerl.io import atomic_open, atomic_path, write_csv_atomic

OUTPUT_FILES = ("compare.md", "compare.csv", "compare_tables.csv", "manifest.json",
                "curves.png", "profiles.png")
METRIC_TITLES = {"engagement_mad": "Table I: engagement MAD (lower is better)",
                 "param_mad": "Table II: parameter MAD (lower is better)",
                 "max_deviation": "Table III: max deviation (lower is better)",
                 "trials_to_90": "Table IV: trials to 90 % (lower is better)"}
TABLE_COLUMNS = ("protocol", "agent", "metric", "duration", "n", "mean", "std", "q25", "q75",
                 "ci_low", "ci_high", "median", "censored")


def _f(x: float, digits: int = 2) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{digits}f}"


def write_csv(cmp: Comparison, path: Path) -> None:
    rows = cmp.rows()
    write_csv_atomic(path, {c: [r[c] for r in rows] for c in CSV_COLUMNS})


def write_tables_csv(cmp: Comparison, path: Path) -> None:
    cols: dict[str, list[Any]] = {c: [] for c in TABLE_COLUMNS}
    for protocol, by_agent in cmp.results.items():
        for agent, r in by_agent.items():
            for metric, rows in r.tables.items():
                for row in rows:
                    values = {"protocol": protocol, "agent": agent, "metric": metric, **row}
                    for c in TABLE_COLUMNS:
                        cols[c].append(values[c])
    write_csv_atomic(path, cols)


def markdown(cmp: Comparison, command: str) -> str:
    s = cmp.settings
    rows = cmp.rows()
    lines = ([f"> **Warning: {QUICK_WARNING}.**", ""] if s.quick else [])
    lines += ["# Baselines beside meta", "",
             f"`{command}`: {', '.join(s.protocols)}; {s.runs} runs per kernel agent and "
             f"protocol, seed {s.seed}{' (quick)' if s.quick else ''}; "
             f"{cmp.seconds:.0f} s.", "",
             "Score of a run: its mean engagement (0..10). IQM: interquartile mean over runs, "
             "[95 % percentile-bootstrap interval]. P(meta > X): probability that a random run "
             "of meta scores above a random run of X (ties 1/2), [95 % bootstrap interval]; "
             "above 0.5 meta is better. 'all': every protocol's runs together, stratified "
             "bootstrap. Kernel agents at their `tuned` preset (TCDS) and `tuned-headpose` "
             "preset (head pose): the same tuning budget for each (docs/baselines.md).", ""]
    protocols = list(dict.fromkeys(r["protocol"] for r in rows))
    for protocol in protocols:
        sub = sorted((r for r in rows if r["protocol"] == protocol), key=lambda r: -r["iqm"])
        lines += [f"## {protocol}", "",
                  "| agent | runs | mean | IQM [95 % CI] | P(meta > X) [95 % CI] |",
                  "|---|---|---|---|---|"]
        for r in sub:
            p = ("" if r["agent"] == REFERENCE else
                 f"{_f(r['p_meta_beats'])} [{_f(r['p_ci_low'])}, {_f(r['p_ci_high'])}]")
            lines.append(f"| {r['agent']} | {r['runs']} | {_f(r['mean'])} | {_f(r['iqm'])} "
                         f"[{_f(r['iqm_ci_low'])}, {_f(r['iqm_ci_high'])}] | {p} |")
        lines.append("")
    # Where meta wins and where it does not, from the intervals.
    lines += ["## Where meta wins", ""]
    for protocol in protocols:
        sub = [r for r in rows if r["protocol"] == protocol and r["agent"] != REFERENCE
               and math.isfinite(r["p_meta_beats"])]
        if not sub:
            continue
        better = [r["agent"] for r in sub if r["p_ci_low"] > 0.5]
        worse = [r["agent"] for r in sub if r["p_ci_high"] < 0.5]
        tied = [r["agent"] for r in sub if r["p_ci_low"] <= 0.5 <= r["p_ci_high"]]
        few = [r["agent"] for r in sub if not math.isfinite(r["p_ci_low"])]
        lines.append(f"* **{protocol}**: meta better than {', '.join(better) or 'none'}; "
                     f"worse than {', '.join(worse) or 'none'}; not distinguishable from "
                     f"{', '.join(tied) or 'none'} (P(meta > X) interval on either side of 0.5 "
                     "or containing it)"
                     + (f"; too few runs for an interval: {', '.join(few)}." if few else "."))
    lines.append("")
    imp = cmp.results.get("headpose-impulse", {})
    if imp:
        lines += ["## Tables I-IV (head-pose impulse protocol)", "",
                  "Mean over runs for each perturbation duration D (trials); full rows with "
                  "the spread and bootstrap intervals in `compare_tables.csv`.", ""]
        for metric in TABLE_METRICS:
            agents = [a for a, r in imp.items() if metric in r.tables]
            if not agents:
                continue
            durations = [int(row["duration"]) for row in imp[agents[0]].tables[metric]]
            lines += [f"### {METRIC_TITLES[metric]}", "",
                      "| agent | " + " | ".join(f"D={d}" for d in durations) + " | mean |",
                      "|---|" + "---|" * (len(durations) + 1)]
            for a in agents:
                vals = [row["mean"] for row in imp[a].tables[metric]]
                lines.append(f"| {a} | " + " | ".join(_f(v) for v in vals)
                             + f" | {_f(float(np.mean(vals)))} |")
            lines.append("")
    lines += ["Figures: `curves.png` (mean engagement per step, band: 95 % bootstrap interval "
              "of the mean; TCDS averaged over 50-step bins), `profiles.png` (performance "
              "profiles: share of runs scoring above tau).", ""]
    return "\n".join(lines)


def _bands(e: np.ndarray, seed: int, n_boot: int = 200) -> tuple[np.ndarray, np.ndarray,
                                                               np.ndarray]:
    """Mean over runs and a 95 % bootstrap band of the mean, per step."""
    rng = np.random.default_rng(seed)
    mean = e.mean(axis=0)
    if e.shape[0] < 2:
        return mean, mean, mean
    idx = rng.integers(0, e.shape[0], size=(n_boot, e.shape[0]))
    boots = np.stack([e[i].mean(axis=0) for i in idx])
    lo, hi = np.percentile(boots, [2.5, 97.5], axis=0)
    return mean, lo, hi


def _bin(e: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    n = e.shape[1] // width
    if n < 2 or width == 1:
        return np.arange(1, e.shape[1] + 1), e
    b = e[:, : n * width].reshape(e.shape[0], n, width).mean(axis=2)
    return (np.arange(n) + 0.5) * width, b


def plot_curves(cmp: Comparison, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    protocols = list(cmp.results)
    fig, axes = plt.subplots(len(protocols), 1, figsize=(10, 3.3 * len(protocols)),
                             squeeze=False)
    cmap = plt.get_cmap("tab20")
    for ax, protocol in zip(axes[:, 0], protocols, strict=True):
        for j, (agent, r) in enumerate(cmp.results[protocol].items()):
            width = 50 if protocol == "tcds" else 1
            x, e = _bin(r.curve, width)
            mean, lo, hi = _bands(e, j)
            style = dict(lw=2.2, color="k") if agent == REFERENCE else dict(lw=1.1,
                                                                             color=cmap(j % 20))
            ax.plot(x, mean, label=agent, **style)
            ax.fill_between(x, lo, hi, alpha=0.2, color=style["color"], lw=0)
        what = {"tcds": "TCDS task (6 actions, optimum moves every 1000 steps)",
                "headpose-step": "head pose: step changes of mu*",
                "headpose-impulse": "head pose: impulse (longest duration)",
                "headpose-noise": "head pose: 1-trial impulse, highest noise level"}[protocol]
        ax.set_title(what)
        ax.set_ylabel("engagement")
        ax.set_xlabel("step" if protocol == "tcds" else "trial")
        ax.set_ylim(0, 10.2)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=7, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / len(protocols)))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)


def plot_profiles(cmp: Comparison, path: Path) -> None:
    """Performance profiles (Agarwal et al. 2021): share of runs whose score exceeds tau."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    protocols = list(cmp.results)
    fig, axes = plt.subplots(1, len(protocols), figsize=(4.2 * len(protocols), 3.6),
                             squeeze=False)
    tau = np.linspace(0, 10, 201)
    cmap = plt.get_cmap("tab20")
    for ax, protocol in zip(axes[0], protocols, strict=True):
        for j, (agent, r) in enumerate(cmp.results[protocol].items()):
            frac = (r.scores[None, :] > tau[:, None]).mean(axis=1)
            style = dict(lw=2.2, color="k") if agent == REFERENCE else dict(lw=1.1,
                                                                             color=cmap(j % 20))
            ax.plot(tau, frac, label=agent, **style)
        ax.set_title(protocol)
        ax.set_xlabel("tau (run's mean engagement)")
        ax.set_ylabel("share of runs > tau")
        ax.set_ylim(-0.02, 1.02)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="center right", fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0, 0.87, 1))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)


def write_all(cmp: Comparison, out: Path, command: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / n for n in OUTPUT_FILES]
    write_csv(cmp, paths[1])
    write_tables_csv(cmp, paths[2])
    with atomic_open(paths[3]) as fh:
        fh.write(to_json(manifest(cmp, command)) + "\n")
    plot_curves(cmp, paths[4])
    plot_profiles(cmp, paths[5])
    with atomic_open(paths[0]) as fh:  # last: its presence says the rest is there
        fh.write(markdown(cmp, command))
    return paths
