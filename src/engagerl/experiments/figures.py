"""Figures 1-6 of the seed paper, drawn with matplotlib (Agg) and written atomically as PNG."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from engagerl.experiments.paper import TABLE_I, TABLE_II, PaperTable
from engagerl.experiments.protocols import (
    ImpulseResult,
    StepResult,
    TcdsResult,
    TraceStats,
)
from engagerl.io import atomic_path
from engagerl.metrics import PERCENTILE_METHOD

COLORS = {"meta": "#1f4e79", "fixed": "#000000", "kalman-ql": "#e08214",
          "e": "#1f4e79", "e_hat": "#d6604d", "param": "#2e7d32", "mu": "#7f7f7f",
          "paper": "#b2182b"}


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, dpi: int) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, bbox_inches="tight")
    _plt().close(fig)
    return path


def _band(ax, x, mean, std, color, label, alpha=0.2, lw=1.2):
    """Mean line and mean +- std band (for quantities not bounded near their values)."""
    ax.plot(x, mean, color=color, lw=lw, label=label)
    ax.fill_between(x, mean - std, mean + std, color=color, alpha=alpha, lw=0)


def quartile_band(runs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """25th and 75th percentiles over runs (axis 0), MATLAB's convention."""
    q = np.percentile(np.asarray(runs, dtype=np.float64), [25.0, 75.0], axis=0,
                      method=PERCENTILE_METHOD)
    return q[0], q[1]


def _qband(ax, x, runs: np.ndarray, color, label, alpha=0.2, lw=1.2):
    """Mean line and the 25-75 % band over runs: for bounded quantities (engagement in
    [0, 10], beta >= 0, sigma >= 0.1), where mean +- std would cross the bounds."""
    runs = np.asarray(runs, dtype=np.float64)
    lo, hi = quartile_band(runs)
    ax.plot(x, runs.mean(axis=0), color=color, lw=lw, label=label)
    ax.fill_between(x, lo, hi, color=color, alpha=alpha, lw=0)


def figure1(res: TcdsResult, path: Path, dpi: int = 110) -> Path:
    """Fig. 1 (top): engagement of meta, fixed and kalman-ql on the TCDS task, mean +- std."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(10, 7.2), sharex=True,
                             gridspec_kw={"height_ratios": [2.2, 1, 1]})
    t = np.arange(res.task.steps + 1)
    ax = axes[0]
    runs = next(iter(res.traces.values()))["engagement"].shape[0]
    for m, tr in res.traces.items():
        _qband(ax, t, tr["engagement"], COLORS.get(m, None), m, lw=1.0)
    ax.set_ylabel("engagement e")
    ax.set_ylim(0, 10.2)
    ax.set_title(f"Fig. 1 - TCDS task, preset tcds-best, {runs} runs per model "
                 "(mean, 25-75 % band)")
    ax.legend(loc="lower right", ncol=3, fontsize=9)
    meta = res.traces.get("meta")
    if meta is not None:
        _qband(axes[1], t, meta["beta"], COLORS["meta"], "meta: β")
        axes[1].set_ylabel("β (meta)")
        _qband(axes[2], t, meta["sigma"], COLORS["meta"], "meta: σ")
        axes[2].set_ylabel("σ (meta)")
    for a in axes:
        for b in range(1, res.task.blocks):
            a.axvline(b * res.task.block_length, color="0.6", ls=":", lw=0.8)
    axes[-1].set_xlabel("step")
    fig.align_ylabels(axes)
    return _save(fig, path, dpi)


def _shade_mu(ax, mu: np.ndarray, base: float) -> None:
    """Grey background where mu* differs from its base value (trial t spans [t-1, t])."""
    on = np.flatnonzero(mu != base)
    if on.size == 0:
        return
    starts = on[np.r_[True, np.diff(on) > 1]]
    ends = on[np.r_[np.diff(on) > 1, True]]
    for s, e in zip(starts, ends, strict=True):
        ax.axvspan(s + 0.5, e + 1.5, color="0.85", lw=0, zorder=0)


def figure2(step: StepResult, mu_base: float, path: Path, dpi: int = 110) -> Path:
    """Fig. 2: estimated vs real engagement in one run with a step change after 100 trials."""
    plt = _plt()
    run = step.first_run
    t = np.arange(run["engagement"].shape[0])
    fig, ax = plt.subplots(figsize=(8, 4))
    _shade_mu(ax, step.mu_star, mu_base)
    ax.plot(t, run["engagement"], color=COLORS["e"], lw=1.4, label="real (simulated) e")
    ax.plot(t, run["e_hat"], color=COLORS["e_hat"], lw=1.0, ls="--", label="estimated ê")
    for y in (7.0, 9.0):
        ax.axhline(y, color="0.5", ls=":", lw=0.8)
    ax.set_xlabel("trial")
    ax.set_ylabel("engagement")
    ax.set_ylim(0, 10.2)
    ax.set_xlim(0, t[-1])
    ax.set_title("Fig. 2 - one run, μ* steps 5 → 10 after 100 trials (grey: μ* = 10)")
    ax.legend(loc="lower right")
    return _save(fig, path, dpi)


def figure3(step: StepResult, mu_base: float, path: Path, dpi: int = 110) -> Path:
    """Fig. 3: engagement (top) and executed parameter (bottom), mean +- std, step changes."""
    plt = _plt()
    st = step.stats
    runs = step.engagement.shape[0]
    t = np.arange(st.mean["engagement"].shape[0])
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    _shade_mu(a1, step.mu_star, mu_base)
    _qband(a1, t, step.engagement, COLORS["e"], "engagement e (25-75 %)")
    a1.axhline(7.0, color="0.5", ls=":", lw=0.8, label="70 %")
    a1.axhline(9.0, color="0.5", ls="--", lw=0.8, label="90 %")
    a1.set_ylabel("engagement")
    a1.set_ylim(0, 10.2)
    a1.legend(loc="lower right", fontsize=9)
    a1.set_title(f"Fig. 3 - step changes of μ* every {int(np.argmax(step.mu_star != mu_base))} "
                 f"trials, {runs} runs (engagement: mean, 25-75 %; θ: mean ± std)")
    # The parameter executed at trial t is element t - 1 of the trace's parameter row.
    tp = t[1:]
    _band(a2, tp, st.mean["param"][:-1], st.std["param"][:-1], COLORS["param"],
          "executed parameter θ")
    a2.step(tp, step.mu_star, where="mid", color=COLORS["mu"], lw=1.0, ls="--", label="μ*")
    a2.set_ylabel("action parameter")
    a2.set_xlabel("trial")
    a2.legend(loc="upper right", fontsize=9)
    return _save(fig, path, dpi)


def figure4(impulses: Mapping[int, ImpulseResult], durations: Sequence[int], onset: int,
            path: Path, dpi: int = 110) -> Path:
    """Fig. 4: impulses of 1, 2, 5 and 10 trials: engagement and parameter, mean +- std."""
    plt = _plt()
    ds = [d for d in durations if d in impulses]
    fig, axes = plt.subplots(2, len(ds), figsize=(3.3 * len(ds), 5.6), sharey="row",
                             squeeze=False)
    for j, d in enumerate(ds):
        r = impulses[d]
        st: TraceStats = r.stats
        n = st.mean["engagement"].shape[0]
        lo, hi = max(0, onset - 15), min(n - 1, onset + 60)
        t = np.arange(n)
        sl = slice(lo, hi + 1)
        a1, a2 = axes[0, j], axes[1, j]
        _shade_mu(a1, r.mu_star, r.mu_star[0])
        _qband(a1, t[sl], r.engagement[:, sl], COLORS["e"], "e")
        a1.axhline(9.0, color="0.5", ls="--", lw=0.8)
        a1.set_title(f"impulse of {d} trial{'s' if d > 1 else ''}")
        a1.set_ylim(0, 10.2)
        tp = t[1:]
        slp = slice(lo, hi)
        _band(a2, tp[slp], st.mean["param"][:-1][slp], st.std["param"][:-1][slp],
              COLORS["param"], "θ")
        a2.step(tp[slp], r.mu_star[slp], where="mid", color=COLORS["mu"], ls="--", lw=1.0,
                label="μ*")
        a2.set_xlabel("trial")
    axes[0, 0].set_ylabel("engagement")
    axes[1, 0].set_ylabel("executed parameter")
    axes[1, 0].legend(loc="upper right", fontsize=8)
    runs = next(iter(impulses.values())).engagement.shape[0]
    fig.suptitle(f"Fig. 4 - action-parameter perturbations (μ* 5 → 10), {runs} runs "
                 "(engagement: mean, 25-75 %; θ: mean ± std)")
    fig.tight_layout()
    return _save(fig, path, dpi)


def _mad_panel(ax, x, values: Sequence[np.ndarray], label: str, color: str) -> None:
    """Mean over runs, with the 25-75 % range over runs as the bar (the tables' quartiles).

    Where the mean lies outside its own quartile bar (a skewed cell: a few runs far out), the
    marker is open, so the figure shows where mean and quartiles disagree.
    """
    x = np.asarray(x, dtype=np.float64)
    means = np.array([np.mean(v) for v in values])
    q = np.array([np.percentile(v, [25.0, 75.0], method=PERCENTILE_METHOD) for v in values])
    ax.vlines(x, q[:, 0], q[:, 1], color=color, lw=1.2)
    ax.hlines(np.r_[q[:, 0], q[:, 1]], np.r_[x, x] - 0.08 * _step_of(x),
              np.r_[x, x] + 0.08 * _step_of(x), color=color, lw=1.0)
    ax.plot(x, means, color=color, lw=1.2, label=label)
    inside = (means >= q[:, 0]) & (means <= q[:, 1])
    ax.plot(x[inside], means[inside], "o", color=color, ms=4)
    if np.any(~inside):
        ax.plot(x[~inside], means[~inside], "o", mfc="white", mec=color, ms=5,
                label="mean outside its 25-75 % bar")


def _step_of(x: np.ndarray) -> float:
    return float(np.min(np.diff(x))) if x.size > 1 else 1.0


def _paper_panel(ax, table: PaperTable) -> None:
    d = np.array(table.durations)
    mean = np.array([table.cell(i, "mean") for i in d])
    q25 = np.array([table.cell(i, "q25") for i in d])
    q75 = np.array([table.cell(i, "q75") for i in d])
    ax.fill_between(d, q25, q75, color=COLORS["paper"], alpha=0.15, lw=0,
                    label="paper: 25-75 %")
    ax.plot(d, mean, color=COLORS["paper"], ls="--", marker="s", ms=3, lw=1.0,
            label="paper: mean")


def figure5(impulses: Mapping[int, ImpulseResult], path: Path, dpi: int = 110) -> Path:
    """Fig. 5: engagement MAD (left) and parameter MAD (right) vs impulse duration."""
    plt = _plt()
    ds = sorted(impulses)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    _paper_panel(a1, TABLE_I)
    _paper_panel(a2, TABLE_II)
    _mad_panel(a1, ds, [impulses[d].metrics["engagement_mad"] for d in ds],
               "measured: mean, 25-75 %", COLORS["e"])
    _mad_panel(a2, ds, [impulses[d].metrics["param_mad"] for d in ds],
               "measured: mean, 25-75 %", COLORS["param"])
    a1.set_title("engagement MAD from its maximum (10)")
    a2.set_title("action parameter MAD from its optimum (5)")
    for a in (a1, a2):
        a.set_xlabel("perturbation duration (trials)")
        a.set_xticks(ds)
        a.legend(fontsize=8, loc="upper left")
        a.set_ylim(bottom=0)
    sigma = next(iter(impulses.values())).sigma_n
    fig.suptitle(f"Fig. 5 - performance for increasing perturbation duration (σ_n = {sigma:g})")
    fig.tight_layout()
    return _save(fig, path, dpi)


def figure6(sweep: Mapping[float, ImpulseResult], path: Path, dpi: int = 110) -> Path:
    """Fig. 6: engagement and parameter MAD vs head-pose measurement noise (1-trial impulse)."""
    plt = _plt()
    xs = sorted(sweep)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    _mad_panel(a1, xs, [sweep[s].metrics["engagement_mad"] for s in xs], "mean, 25-75 %",
               COLORS["e"])
    _mad_panel(a2, xs, [sweep[s].metrics["param_mad"] for s in xs], "mean, 25-75 %",
               COLORS["param"])
    a1.set_title("engagement MAD from its maximum (10)")
    a2.set_title("action parameter MAD from its optimum (5)")
    # The paper's reading of Fig. 6 (its axis has no readable values): at sigma_n = 1 a
    # 1-trial impulse is the D = 1 cell of Tables I-II, and performance is robust up to 2.
    for a, table in ((a1, TABLE_I), (a2, TABLE_II)):
        q25, q75 = table.cell(1, "q25"), table.cell(1, "q75")
        a.errorbar([1.0], [table.cell(1, "mean")],
                   yerr=[[table.cell(1, "mean") - q25], [q75 - table.cell(1, "mean")]],
                   color=COLORS["paper"], marker="s", ms=5, capsize=4, lw=1.2, ls="none",
                   label="paper: D = 1 cell at σ_n = 1 (mean, 25-75 %)")
        a.axvspan(min(xs), 2.0, color=COLORS["paper"], alpha=0.07, lw=0,
                  label="paper: robust up to σ_n = 2")
    for a in (a1, a2):
        a.set_xlabel("head-pose measurement noise σ_n (degrees)")
        a.legend(fontsize=8, loc="upper left")
        a.set_ylim(bottom=0)
    d = next(iter(sweep.values())).duration
    fig.suptitle(f"Fig. 6 - performance for increasing measurement noise (impulse of {d} "
                 f"trial{'s' if d > 1 else ''})")
    fig.tight_layout()
    return _save(fig, path, dpi)
