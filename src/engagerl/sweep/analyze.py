"""Analysis of a results directory: the best settings, a plot, a re-evaluation sweep.

Performance of a setting: mean over runs of each run's mean engagement (docs/model.md#performance)
or mean reward. The confidence interval of that mean is Student's t (from the stored mean,
std and run count) or, when the per-run values were stored, a BCa bootstrap (scipy).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import numpy as np

from engagerl.engine import SIGMA2Q_INIT
from engagerl.errors import UsageError
from engagerl.io import atomic_path
from engagerl.models import PARAM_NAMES, get_model, stored_results
from engagerl.task import TaskConfig

METRICS = ("engagement", "reward")
CI_METHODS = ("t", "bootstrap")
MAX_EXACT_GROUPS = 30  # a parameter with at most this many distinct values is not binned


def t_interval(mean: np.ndarray, std: np.ndarray, n: np.ndarray, level: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """Student's t interval of a mean: mean -+ t_{(1+level)/2, n-1} std / sqrt(n)."""
    from scipy import stats

    n = np.asarray(n, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        half = stats.t.ppf(0.5 + level / 2, np.maximum(n - 1, 1)) * std / np.sqrt(n)
    half = np.where(n > 1, half, np.nan)
    return mean - half, mean + half


def bootstrap_interval(x: np.ndarray, level: float, seed: int = 0) -> tuple[float, float]:
    """BCa bootstrap interval of the mean of `x` (scipy.stats.bootstrap, 4000 resamples)."""
    from scipy import stats

    x = np.asarray(x, dtype=np.float64)
    if x.size < 2 or np.all(x == x[0]):
        return (float("nan"), float("nan")) if x.size < 2 else (float(x[0]), float(x[0]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = stats.bootstrap((x,), np.mean, confidence_level=level, n_resamples=4000,
                              method="BCa", rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def best_table(df: Any, manifest: dict[str, Any], *, metric: str = "engagement",
               top: int = 10, level: float = 0.95, ci: str = "t") -> Any:
    """The `top` settings by mean performance, with std and a `level` confidence interval."""
    if metric not in METRICS:
        raise UsageError(f"unknown metric {metric!r}; valid: {', '.join(METRICS)}")
    if ci not in CI_METHODS:
        raise UsageError(f"unknown interval method {ci!r}; valid: {', '.join(CI_METHODS)}")
    if not 0 < level < 1:
        raise UsageError(f"--level={level} must lie in (0, 1)")
    if top < 1:
        raise UsageError(f"--top={top} must be >= 1")
    names = list(manifest["sweep"]["swept"])
    mean_col, std_col = f"{metric}_mean", f"{metric}_std"
    order = np.lexsort((df["setting"].to_numpy(), -df[mean_col].to_numpy()))
    best = df.iloc[order[:top]].copy()
    lo, hi = t_interval(best[mean_col].to_numpy(), best[std_col].to_numpy(),
                        best["runs"].to_numpy(), level)
    if ci == "bootstrap":
        runs_col = f"{metric}_runs"
        if runs_col not in best.columns:
            raise UsageError("--ci bootstrap needs the per-run values; this sweep did not store "
                             "them (set store_runs = true in [sweep])")
        pairs = [bootstrap_interval(np.asarray(x), level, seed=int(s))
                 for x, s in zip(best[runs_col], best["setting"], strict=True)]
        lo = np.array([p[0] for p in pairs])
        hi = np.array([p[1] for p in pairs])
    out = best[["setting", *names, "runs", mean_col, std_col]].copy()
    out.insert(0, "rank", np.arange(1, len(out) + 1))
    out["ci_low"] = lo
    out["ci_high"] = hi
    return out.reset_index(drop=True)


def _fmt(x: float) -> str:
    if not math.isfinite(x):
        return "n/a"
    return f"{x:.4g}"


def format_table(table: Any, manifest: dict[str, Any], *, metric: str, level: float,
                 ci: str, done: int) -> str:
    sweep = manifest["sweep"]
    names = list(sweep["swept"])
    mean_col, std_col = f"{metric}_mean", f"{metric}_std"
    head = ["rank", "setting", *names, "runs", f"{metric} mean ± std",
            f"{level:.0%} CI ({ci})"]
    rows = []
    for _, r in table.iterrows():
        rows.append([str(int(r["rank"])), str(int(r["setting"])),
                     *(_fmt(float(r[n])) for n in names), str(int(r["runs"])),
                     f"{r[mean_col]:.4f} ± {_fmt(float(r[std_col]))}",
                     (f"[{r['ci_low']:.4f}, {r['ci_high']:.4f}]"
                      if math.isfinite(r["ci_low"]) else "n/a")])
    widths = [max(len(h), *(len(row[i]) for row in rows)) if rows else len(h)
              for i, h in enumerate(head)]
    lines = [f"sweep {sweep.get('name')!r}: model {sweep['model']}, {done}/{sweep['n_settings']}"
             f" settings done, {sweep['runs']} run(s) x {sweep['steps']} steps each, "
             f"seed {sweep['seed']}"]
    lines.append("  ".join(h.rjust(w) for h, w in zip(head, widths, strict=True)))
    lines.extend("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True))
                 for row in rows)
    return "\n".join(lines)


def is_tcds_task(manifest: dict[str, Any]) -> bool:
    """Whether the sweep ran the original TCDS task (so bestModels100.csv is comparable).

    A setting missing from an older manifest counts as its default.
    """
    import json

    ref = asdict(TaskConfig())
    ref.pop("a_star")
    ref.pop("mu_star")
    ref = json.loads(json.dumps(ref))
    task = manifest["sweep"]["task"]
    return all(task.get(k, v) == v for k, v in ref.items())


def stored_comparison(table: Any, manifest: dict[str, Any], level: float) -> str | None:
    """One line comparing the best setting with the model's row of bestModels100.csv."""
    agent = manifest["sweep"].get("agent", {})
    if table.empty or not is_tcds_task(manifest) or agent.get("cacla"):
        return None
    model = manifest["sweep"]["model"]
    ref = stored_results()[model]
    m, s = float(table["engagement_mean"].iloc[0]), float(table["engagement_std"].iloc[0])
    n = int(table["runs"].iloc[0])
    line = (f"bestModels100.csv, model {model}: {ref['mean_engagement']:.4f} ± "
            f"{ref['std_engagement']:.4f} (100 runs); best here: {m:.4f} ± {_fmt(s)} "
            f"({n} run{'s' if n != 1 else ''}); difference {m - ref['mean_engagement']:+.4f}")
    if n > 1 and math.isfinite(s):
        lo, hi = welch_interval(m, s, n, ref["mean_engagement"], ref["std_engagement"], 100,
                                level)
        line += f", Welch {level:.0%} CI [{lo:+.4f}, {hi:+.4f}]"
    return line


def welch_interval(m1: float, s1: float, n1: int, m2: float, s2: float, n2: int, level: float
                   ) -> tuple[float, float]:
    """Welch's interval for the difference of two means from their summary statistics."""
    from scipy import stats

    v1, v2 = s1 * s1 / n1, s2 * s2 / n2
    se = math.sqrt(v1 + v2)
    dof = (v1 + v2) ** 2 / (v1 * v1 / (n1 - 1) + v2 * v2 / (n2 - 1)) if se > 0 else 1.0
    half = float(stats.t.ppf(0.5 + level / 2, dof)) * se
    return m1 - m2 - half, m1 - m2 + half


# ---------------------------------------------------------------------------------------
# Plot.
def _groups(values: np.ndarray, log: bool, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """(group index of each value, group centres): distinct values, or bins when many."""
    uniq = np.unique(values)
    if uniq.size <= MAX_EXACT_GROUPS:
        return np.searchsorted(uniq, values), uniq
    lo, hi = float(values.min()), float(values.max())
    if log and lo > 0:
        edges = np.geomspace(lo, hi, bins + 1)
        centres = np.sqrt(edges[:-1] * edges[1:])
    else:
        edges = np.linspace(lo, hi, bins + 1)
        centres = 0.5 * (edges[:-1] + edges[1:])
    idx = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, bins - 1)
    return idx, centres


def plot_performance(df: Any, manifest: dict[str, Any], path: str | Path, *,
                     params: list[str] | None = None, metric: str = "engagement") -> Path:
    """Performance across one parameter per panel, or a heat map over two (``params``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sweep = manifest["sweep"]
    swept = list(sweep["swept"])
    if not swept:
        raise UsageError("this sweep varies no parameter; there is nothing to plot")
    if df.empty:
        raise UsageError("no finished settings to plot yet")
    params = params or swept
    for p in params:
        if p not in swept:
            raise UsageError(f"{p!r} is not a swept parameter of this sweep; swept: "
                             f"{', '.join(swept)}")
    logs = _log_flags(sweep)
    perf = df[f"{metric}_mean"].to_numpy()
    label = f"mean {metric} per run"
    title = (f"{sweep.get('name')}: model {sweep['model']}, {len(df)} settings × "
             f"{sweep['runs']} runs")
    best = int(np.argmax(perf))
    if len(params) == 2 and params[0] != params[1]:
        px, py = params
        x, y = df[px].to_numpy(), df[py].to_numpy()
        ix, cx = _groups(x, logs[px], 15)
        iy, cy = _groups(y, logs[py], 15)
        grid = np.full((cy.size, cx.size), np.nan)
        sums = np.zeros_like(grid)
        counts = np.zeros_like(grid)
        np.add.at(sums, (iy, ix), perf)
        np.add.at(counts, (iy, ix), 1)
        with np.errstate(invalid="ignore"):
            grid = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
        fig, ax = plt.subplots(figsize=(6.4, 5.0))
        mesh = ax.pcolormesh(np.arange(cx.size + 1) - 0.5, np.arange(cy.size + 1) - 0.5, grid,
                             cmap="viridis", shading="flat")
        fig.colorbar(mesh, ax=ax, label=f"{label} (mean over the cell's settings)")
        ax.set_xticks(np.arange(cx.size), [f"{v:.3g}" for v in cx], rotation=60, fontsize=7)
        ax.set_yticks(np.arange(cy.size), [f"{v:.3g}" for v in cy], fontsize=7)
        ax.plot(ix[best], iy[best], marker="*", color="red", markersize=14,
                label=f"best: {perf[best]:.3f}")
        ax.legend(loc="upper right", fontsize=8)
        ax.set_xlabel(px)
        ax.set_ylabel(py)
        ax.set_title(title, fontsize=9)
    else:
        n = len(dict.fromkeys(params))
        cols = min(3, n)
        rows = math.ceil(n / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.3 * rows), squeeze=False)
        for k, p in enumerate(dict.fromkeys(params)):
            ax = axes[k // cols][k % cols]
            _panel_1d(ax, df, p, perf, logs[p], metric, sweep)
        for k in range(n, rows * cols):
            axes[k // cols][k % cols].set_visible(False)
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    target = Path(path)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return target


def _panel_1d(ax: Any, df: Any, p: str, perf: np.ndarray, log: bool, metric: str,
              sweep: dict[str, Any]) -> None:
    x = df[p].to_numpy()
    idx, centres = _groups(x, log, 20)
    k = centres.size
    counts = np.bincount(idx, minlength=k)
    present = counts > 0
    means = np.bincount(idx, weights=perf, minlength=k) / np.maximum(counts, 1)
    maxs = np.full(k, -np.inf)
    np.maximum.at(maxs, idx, perf)
    if counts.max() == 1 and sweep["runs"] > 1:
        # One setting per value: show that setting's confidence interval instead.
        order = np.argsort(idx)
        lo, hi = t_interval(perf[order], df[f"{metric}_std"].to_numpy()[order],
                            df["runs"].to_numpy()[order], 0.95)
        on_grid = p in {a["name"] for a in sweep.get("grid", [])}
        ax.errorbar(centres[idx[order]], perf[order], yerr=[perf[order] - lo, hi - perf[order]],
                    marker="o", ms=3, capsize=2, ls="-" if on_grid else "none",
                    label="mean, 95% CI")
    else:
        q25 = np.full(k, np.nan)
        q75 = np.full(k, np.nan)
        for g in np.flatnonzero(present):
            q25[g], q75[g] = np.percentile(perf[idx == g], [25, 75])
        c = centres[present]
        ax.fill_between(c, q25[present], q75[present], alpha=0.25, label="25-75 %")
        ax.plot(c, means[present], marker="o", ms=3, label="mean")
        ax.plot(c, maxs[present], ls="--", lw=1, label="max")
    if log:
        ax.set_xscale("log")
    ax.set_xlabel(p)
    ax.set_ylabel(f"mean {metric}")
    ax.legend(fontsize=7)


def _log_flags(sweep: dict[str, Any]) -> dict[str, bool]:
    out = {a["name"]: bool(a.get("log", False)) for a in sweep.get("grid", [])}
    out.update({a["name"]: False for a in sweep.get("list", [])})
    out.update({r["name"]: bool(r["log"]) for r in sweep.get("random", {}).get("ranges", [])})
    return out


# ---------------------------------------------------------------------------------------
# Re-evaluation sweep of the best settings.
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


def _task_overrides(task: dict[str, Any]) -> dict[str, str | int | float | bool]:
    """The task settings that differ from the TCDS defaults, in sweep-file form."""
    out: dict[str, str | int | float | bool] = {}
    ref = TaskConfig()
    for f in fields(TaskConfig):
        if f.name in ("a_star", "mu_star") or f.name not in task:
            continue
        value = task[f.name]
        default = getattr(ref, f.name)
        if f.name == "schedule":
            if [list(x) for x in default] != value:
                out[f.name] = "/".join(f"{int(a)}:{float(m)!r}" for a, m in value)
        elif f.name == "cube_yaws":
            if list(default) != value:
                out[f.name] = "/".join(repr(float(x)) for x in value)
        elif value != default:
            out[f.name] = value
    return out


def export_top(table: Any, manifest: dict[str, Any], path: str | Path, *, runs: int,
               seed: int) -> Path:
    """Write a sweep file that runs the settings of `table` again, `runs` runs each."""
    if table.empty:
        raise UsageError("no finished settings to export")
    if runs < 1:
        raise UsageError(f"--export-runs={runs} must be >= 1")
    sweep = manifest["sweep"]
    agent = sweep.get("agent", {})
    names = list(sweep["swept"])
    chosen = ", ".join(str(int(s)) for s in table["setting"])
    lines = [f"# Re-evaluation of the {len(table)} best settings of sweep "
             f"{sweep.get('name')!r} (settings {chosen}).",
             "[sweep]",
             f"name = {_toml_value(str(sweep.get('name')) + f'-top{len(table)}')}",
             f"model = {_toml_value(sweep['model'])}",
             f"seed = {seed}",
             f"runs = {runs}",
             f"cacla = {_toml_value(bool(agent.get('cacla', False)))}",
             f"sigma2q_init = {float(agent.get('sigma2q_init', SIGMA2Q_INIT))!r}",
             ""]
    overrides = _task_overrides(sweep["task"])
    if overrides:
        lines.append("[task]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in overrides.items())
        lines.append("")
    # The fixed parameters the model uses (the others change nothing, and a sweep file
    # refuses them).
    uses = set(get_model(str(sweep["model"])).uses)
    lines.append("[params]")
    lines.extend(f"{k} = {float(sweep['params'][k])!r}" for k in PARAM_NAMES
                 if k not in names and k in uses and k in sweep["params"])
    if names:
        lines.append("")
        lines.append("[list]")
        for n in names:
            lines.append(f"{n} = [{', '.join(repr(float(v)) for v in table[n])}]")
    target = Path(path)
    with atomic_path(target) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return target
