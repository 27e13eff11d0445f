"""Video of a scene session and its summary plot.

``scene.mp4`` is the overview camera, with the current trial's numbers drawn in its top-left
corner (trial, cube, theta, mu*, e, e_hat, reward), written with ``imageio`` through the ffmpeg
that ``imageio-ffmpeg`` ships. Frames are taken every ``frame_every`` control steps, so at the
default 40 ms the video plays in real (simulated) time at 25 frames per second.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from engagerl.io import atomic_path


def annotate(frame: np.ndarray, lines: Sequence[str]) -> np.ndarray:
    """The frame with ``lines`` of text on a dark band in its top-left corner."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    line_h = 11
    width = max((int(draw.textlength(t)) for t in lines), default=0) + 8
    draw.rectangle((0, 0, width, 4 + line_h * len(lines)), fill=(0, 0, 0))
    for i, text in enumerate(lines):
        draw.text((4, 2 + line_h * i), text, fill=(255, 255, 255))
    return np.asarray(img)


class VideoWriter:
    """An MP4 file written atomically: it appears at ``path`` only once closed without error."""

    def __init__(self, path: str | os.PathLike[str], fps: float) -> None:
        self.path = Path(path)
        self.fps = float(fps)
        self.frames = 0
        self._ctx: Any = None
        self._writer: Any = None

    def __enter__(self) -> VideoWriter:
        import imageio.v2 as imageio

        self._ctx = atomic_path(self.path)
        self._tmp = self._ctx.__enter__()
        # ffmpeg picks the container from the name's suffix: write beside the temporary file
        # under a name ending in .mp4, then move it onto the temporary file on success
        self._tmp_mp4 = self._tmp.with_name(self._tmp.name + ".mp4")
        self._writer = imageio.get_writer(
            str(self._tmp_mp4), format="FFMPEG", mode="I", fps=self.fps, codec="libx264",
            quality=7, pixelformat="yuv420p", macro_block_size=8, ffmpeg_log_level="error")
        return self

    def append(self, frame: np.ndarray) -> None:
        self._writer.append_data(frame)
        self.frames += 1

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            self._writer.close()
            if exc_type is None:
                os.replace(self._tmp_mp4, self._tmp)
        except BaseException as err:
            exc_type, exc, tb = type(err), err, err.__traceback__
            raise
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self._tmp_mp4)
            if exc_type is None:
                self._ctx.__exit__(None, None, None)
            else:
                self._ctx.__exit__(exc_type, exc, tb)


def trial_lines(row: Mapping[str, float]) -> list[str]:
    """The numbers drawn on a frame of the trial in progress."""
    return [f"trial {int(row['trial'])}  cube {int(row['action'])}  "
            f"(expected {int(row['a_star'])})",
            f"theta {row['param']:6.2f}   mu* {row['mu_star']:6.2f}",
            f"e {row['engagement']:5.2f}   e_hat {row['e_hat']:5.2f}   r {row['reward']:+.3f}"]


def summary_plot(columns: Mapping[str, np.ndarray], path: str | os.PathLike[str], *,
                 title: str = "") -> None:
    """``summary.png``: engagement and its estimate, theta and mu*, against trials."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(columns["trial"])[1:]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    ax1.plot(t, columns["engagement"][1:], label="engagement e", color="tab:blue")
    ax1.plot(t, columns["e_hat"][1:], label="estimate ê (head pose)", color="tab:orange",
             lw=0.9)
    ax1.set_ylabel("engagement")
    ax1.set_ylim(-0.2, 10.2)
    ax1.legend(loc="lower right", fontsize=8)
    ax2.plot(t, columns["prev_param"][1:], label="θ executed", color="tab:green", lw=0.9)
    ax2.plot(t, columns["mu_star"][1:], label="μ* (optimal)", color="k", ls="--", lw=1)
    ax2.set_ylabel("parameter θ")
    ax2.set_xlabel("trial")
    ax2.legend(loc="upper right", fontsize=8)
    if title:
        ax1.set_title(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
