"""Drawing the tracking world with matplotlib: RGB frames and trajectory plots.

Trackers are blue, the target red (as in the paper's Figures 6 and 7); grey arrows are the
graph's links, pointing from the agent whose information is received to the receiver.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mad3pg.files import atomic_write_with
from mad3pg.topology import Topology

TRACKER_COLOURS = (
    "tab:blue",
    "tab:green",
    "tab:purple",
    "tab:orange",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
    "tab:gray",
)
TARGET_COLOUR = "red"


def draw_world(ax, trail: np.ndarray, topology: Topology, title: str | None = None) -> None:
    """Trajectories so far and the current links.  trail  # [T, N+1, 2]"""
    n = topology.num_agents
    now = trail[-1]
    for i in range(n):
        for j in topology.neighbours(i):
            _arrow(ax, now[j], now[i])
        if topology.sees_target(i):
            _arrow(ax, now[n], now[i])
    for i in range(n):
        colour = TRACKER_COLOURS[i % len(TRACKER_COLOURS)]
        ax.plot(trail[:, i, 0], trail[:, i, 1], color=colour, lw=1.2, alpha=0.8)
        ax.plot(*now[i], "o", color=colour, ms=7, label=f"tracker {i}")
    ax.plot(trail[:, n, 0], trail[:, n, 1], color=TARGET_COLOUR, lw=1.5)
    ax.plot(*now[n], "*", color=TARGET_COLOUR, ms=12, label="target")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)


def _arrow(ax, source: np.ndarray, receiver: np.ndarray) -> None:
    ax.annotate(
        "", xy=receiver, xytext=source, arrowprops={"arrowstyle": "->", "color": "0.6", "lw": 0.8}
    )


class FrameRenderer:
    """Reuses one figure to turn world states into RGB arrays."""

    def __init__(self, topology: Topology, size_px: int = 400) -> None:
        self.topology = topology
        self.figure = Figure(figsize=(size_px / 100, size_px / 100), dpi=100)
        self.canvas = FigureCanvasAgg(self.figure)
        self.ax = self.figure.add_subplot()

    def draw(self, trail: np.ndarray) -> np.ndarray:
        """trail  # [T, N+1, 2]  ->  frame  # [H, W, 3] uint8"""
        self.ax.clear()
        draw_world(self.ax, trail, self.topology)
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        self.figure.clear()


def save_trajectory_plot(
    trail: np.ndarray, topology: Topology, path: str | Path, title: str | None = None
) -> Path:
    """One episode's trajectories as a PNG.  trail  # [T, N+1, 2]"""
    figure = Figure(figsize=(6, 6), dpi=100)
    FigureCanvasAgg(figure)
    ax = figure.add_subplot()
    # a long title (a run, its graph, seed and reward) would run past the figure's edges
    wrapped = "\n".join(textwrap.fill(line, 56) for line in (title or "").splitlines())
    draw_world(ax, trail, topology, wrapped or None)
    ax.title.set_fontsize(11)
    ax.legend(loc="best", fontsize=8)
    figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path)
    return path


def save_trajectory_gif(
    trail: np.ndarray,
    topology: Topology,
    path: str | Path,
    title: str | None = None,
    every: int = 2,
    frame_ms: int = 80,
) -> Path:
    """One episode as an animated GIF, a frame every ``every`` steps.  trail  # [T, N+1, 2]"""
    from PIL import Image  # Pillow, matplotlib's own image dependency

    renderer = FrameRenderer(topology, size_px=480)
    limits = trail.reshape(-1, 2)
    low, high = limits.min(axis=0) - 0.2, limits.max(axis=0) + 0.2
    frames = []
    for t in [*range(1, len(trail), every), len(trail)]:
        renderer.ax.clear()
        draw_world(renderer.ax, trail[:t], topology, title)
        # fixed limits keep the frames aligned; with the aspect kept by adjusting the data
        # limits, matplotlib would ignore them and warn on every frame
        renderer.ax.set_aspect("equal", adjustable="box")
        renderer.ax.set_xlim(low[0], high[0])
        renderer.ax.set_ylim(low[1], high[1])
        renderer.ax.title.set_fontsize(8)
        renderer.canvas.draw()
        frames.append(Image.fromarray(np.asarray(renderer.canvas.buffer_rgba())[..., :3].copy()))
    renderer.close()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_with(
        path,
        lambda file: frames[0].save(
            file, format="GIF", save_all=True, append_images=frames[1:], duration=frame_ms, loop=0
        ),
    )
    return path
