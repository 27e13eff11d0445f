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
    ax.plot(x, mean, color=color, lw=lw, label=label)
    ax.fill_between(x, mean - std, mean + std, color=color, alpha=alpha, lw=0)


def figure1(res: TcdsResult, path: Path, dpi: int = 110) -> Path:
    """Fig. 1 (top): engagement of meta, fixed and kalman-ql on the TCDS task, mean +- std."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(10, 7.2), sharex=True,
                             gridspec_kw={"height_ratios": [2.2, 1, 1]})
    t = np.arange(res.task.steps + 1)
    ax = axes[0]
    runs = next(iter(res.traces.values()))["engagement"].shape[0]
    for m, st in res.stats.items():
        _band(ax, t, st.mean["engagement"], st.std["engagement"], COLORS.get(m, None),
              m, lw=1.0)
    ax.set_ylabel("engagement e")
    ax.set_ylim(0, 10.2)
    ax.set_title(f"Fig. 1 - TCDS task, preset tcds-best, {runs} runs per model (mean ± std)")
    ax.legend(loc="lower right", ncol=3, fontsize=9)
    meta = res.stats.get("meta")
    if meta is not None:
        _band(axes[1], t, meta.mean["beta"], meta.std["beta"], COLORS["meta"], "meta: β")
        axes[1].set_ylabel("β (meta)")
        _band(axes[2], t, meta.mean["sigma"], meta.std["sigma"], COLORS["meta"], "meta: σ")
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
    _band(a1, t, st.mean["engagement"], st.std["engagement"], COLORS["e"], "engagement e")
    a1.axhline(7.0, color="0.5", ls=":", lw=0.8, label="70 %")
    a1.axhline(9.0, color="0.5", ls="--", lw=0.8, label="90 %")
    a1.set_ylabel("engagement")
    a1.set_ylim(0, 10.2)
    a1.legend(loc="lower right", fontsize=9)
    a1.set_title(f"Fig. 3 - step changes of μ* every {int(np.argmax(step.mu_star != mu_base))} "
                 f"trials, {runs} runs (mean ± std)")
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
        _band(a1, t[sl], st.mean["engagement"][sl], st.std["engagement"][sl], COLORS["e"], "e")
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
                 "(mean ± std)")
    fig.tight_layout()
    return _save(fig, path, dpi)


def _mad_panel(ax, x, values: Sequence[np.ndarray], label: str, color: str) -> None:
    """Mean over runs, with the 25-75 % range over runs as the bar (the tables' quartiles)."""
    means = np.array([np.mean(v) for v in values])
    q = np.array([np.percentile(v, [25.0, 75.0], method=PERCENTILE_METHOD) for v in values])
    yerr = np.vstack([np.maximum(means - q[:, 0], 0.0), np.maximum(q[:, 1] - means, 0.0)])
    ax.errorbar(x, means, yerr=yerr, color=color, marker="o", ms=4, capsize=3, lw=1.2,
                label=label)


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
    for a in (a1, a2):
        a.axvline(2.0, color="0.5", ls=":", lw=0.9, label="σ_n = 2")
        a.set_xlabel("head-pose measurement noise σ_n (degrees)")
        a.legend(fontsize=8, loc="upper left")
        a.set_ylim(bottom=0)
    d = next(iter(sweep.values())).duration
    fig.suptitle(f"Fig. 6 - performance for increasing measurement noise (impulse of {d} "
                 f"trial{'s' if d > 1 else ''})")
    fig.tight_layout()
    return _save(fig, path, dpi)
