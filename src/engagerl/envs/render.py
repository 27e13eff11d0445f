"""A picture of an episode so far, for ``render_mode="rgb_array"``."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from engagerl.task import TaskConfig


def episode_plot(history: Sequence[tuple[float, int, float]], a_star: np.ndarray,
                 mu_star: np.ndarray, task: TaskConfig, size: tuple[int, int] = (640, 400),
                 estimate: Sequence[float] | None = None) -> np.ndarray:
    """An (H, W, 3) uint8 image: engagement (and its ``estimate``, when given) above, the
    chosen parameter (coloured by whether the action was the optimal one) and mu* below,
    against the step."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    e = np.array([h[0] for h in history])
    acts = np.array([h[1] for h in history[1:]], dtype=np.int64)
    theta = np.array([h[2] for h in history[1:]])
    t = np.arange(1, len(acts) + 1)
    fig = Figure(figsize=(size[0] / 100, size[1] / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(np.arange(len(e)), e, color="tab:blue", lw=1, label="engagement")
    if estimate is not None:
        ax1.plot(np.arange(len(estimate)), estimate, color="tab:orange", lw=1,
                 label="estimate")
        ax1.legend(loc="upper right", fontsize=7)
    ax1.set_ylim(task.e_min, task.e_max)
    ax1.set_ylabel("engagement")
    if len(acts):
        ok = acts == a_star[: len(acts)]
        ax2.scatter(t[ok], theta[ok], s=3, color="tab:green", label="optimal action")
        ax2.scatter(t[~ok], theta[~ok], s=3, color="tab:red", label="other action")
        ax2.step(t, mu_star[: len(acts)], where="post", color="k", lw=1, label="mu*")
        ax2.legend(loc="upper right", fontsize=7)
    ax2.set_ylim(task.param_min, task.param_max)
    ax2.set_ylabel("parameter")
    ax2.set_xlabel("step")
    fig.tight_layout()
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return rgba[..., :3].copy()
