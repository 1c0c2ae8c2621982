"""The paper's Figures 3-7 from run folders alone (matplotlib, no training code).

Fig. 3: tracking reward against training time (Table 3's cells, ours filled, the paper's hollow);
Fig. 4: training time per method; Fig. 5: learning curves with seed bands; Fig. 6: the N = 3
MAD3PG trajectories at six points of training (target in red); Fig. 7: the N = 5 trajectories.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mad3pg.algorithms.catalogue import COLOURS
from mad3pg.env.render import draw_world
from mad3pg.files import atomic_write_with, read_table
from mad3pg.reproduce.aggregate import Run, folder_learning_curve, learning_curve, select
from mad3pg.reproduce.grid import LABELS, PAPER_TABLE3, REWARDS, learns
from mad3pg.reproduce.statistics import performance_profile
from mad3pg.topology import Topology

FIGURES = {
    "fig3": "fig3_reward_vs_time.png",
    "fig4": "fig4_training_time.png",
    "fig5": "fig5_learning_curves.png",
    "fig6": "fig6_trajectories_n3.png",
    "fig7": "fig7_trajectories_n5.png",
    "profiles": "performance_profiles.png",
}
METHOD_COLOURS = COLOURS  # the catalogue's, live
REWARD_MARKERS = {"shared": "s", "private": "o"}


def _figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(figure)
    return figure


def _save(figure: Figure, path: Path) -> Path:
    # tight_layout leaves no room for a suptitle: it would overlap the top row's titles
    top = 1 - 0.4 / figure.get_figheight() if figure.get_suptitle() else 1
    figure.tight_layout(rect=(0, 0, 1, top))
    atomic_write_with(path, lambda file: figure.savefig(file, format=path.suffix[1:]))
    return path


def fig3_reward_vs_time(table: dict, rewards, path: Path) -> Path:
    """Each Table 3 cell at (mean training seconds, mean tracking reward), CI bars; the
    paper's numbers hollow, the yardsticks (which do not train) as dashed levels. Log
    time axis: the paper's runs took 30× ours. Intervals are clipped at 0."""
    figure = _figure(7, 4.5)
    ax = figure.add_subplot()
    for method, cells in table.items():
        colour = METHOD_COLOURS[method]
        for reward in rewards:
            cell = cells[reward]
            if not learns(method):  # no training time: a reference level
                if cell["reward"].n:
                    ax.axhline(cell["reward"].mean, color=colour, ls="--", lw=0.8)
                continue
            if cell["reward"].n:
                mean, half = cell["reward"].mean, np.nan_to_num(cell["reward"].half_width)
                ax.errorbar(
                    cell["seconds"].mean,
                    mean,
                    yerr=[[half], [min(half, -mean)]],  # clipped at 0: no reward is positive
                    xerr=np.nan_to_num(cell["seconds"].half_width),
                    fmt=REWARD_MARKERS[reward],
                    color=colour,
                    ms=7,
                    capsize=3,
                )
            if method in PAPER_TABLE3:
                paper_reward, paper_seconds = PAPER_TABLE3[method][reward]
                ax.plot(
                    paper_seconds,
                    paper_reward,
                    REWARD_MARKERS[reward],
                    mfc="none",
                    color=colour,
                    ms=7,
                )
    ax.set_xscale("log")
    ax.set_xlabel("training time (s), log scale")
    ax.set_ylabel("evaluation tracking reward")
    for method in table:
        style = "o" if learns(method) else "--"
        ax.plot([], [], style, color=METHOD_COLOURS[method], label=LABELS[method])
    for reward in rewards:
        ax.plot([], [], REWARD_MARKERS[reward], color="0.4", label=REWARDS[reward])
    ax.plot([], [], "o", mfc="none", color="0.4", label="paper (hollow)")
    ax.legend(fontsize=8, ncol=2)
    ax.grid(alpha=0.3)
    ax.set_title("Fig. 3: tracking reward against training time, N = 3")
    return _save(figure, path)


def fig4_training_time(table: dict, rewards, path: Path) -> Path:
    """Mean training seconds per method and reward scheme (ours), with CI bars."""
    figure = _figure(7, 4)
    ax = figure.add_subplot()
    methods = [m for m in table if learns(m)]
    width = 0.8 / max(len(rewards), 1)
    for k, reward in enumerate(rewards):
        means = [table[m][reward]["seconds"].mean for m in methods]
        errors = [np.nan_to_num(table[m][reward]["seconds"].half_width) for m in methods]
        x = np.arange(len(methods)) + (k - (len(rewards) - 1) / 2) * width
        ax.bar(
            x,
            means,
            width,
            yerr=errors,
            capsize=3,
            label=REWARDS[reward],
            color=[METHOD_COLOURS[m] for m in methods],
            alpha=0.55 + 0.45 * k,
        )
    ax.set_xticks(np.arange(len(methods)), [LABELS[m] for m in methods])
    ax.set_ylabel("training wall time (s)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    ax.set_title("Fig. 4: training time, N = 3 (the paper: 5177-6283 s per run)")
    return _save(figure, path)


def fig5_learning_curves(runs: list[Run], panels: list[tuple[str, str]], path: Path) -> Path:
    """One panel per (graph, reward): each method's training reward against episodes, the
    mean over seeds as a line and the range over seeds as a band; symlog y axis, since the
    early rewards are hundreds of times the final ones. The yardsticks, which do not learn,
    are dashed levels: their mean training reward."""
    columns = min(len(panels), 3)
    rows = (len(panels) + columns - 1) // columns
    figure = _figure(5.5 * columns, 4.2 * rows)
    for k, (graph, reward) in enumerate(panels):
        ax = figure.add_subplot(rows, columns, k + 1)
        for method in METHOD_COLOURS:
            cell = select(runs, method=method, graph=graph, reward=reward)
            if not cell:
                continue
            curves = [learning_curve(run) for run in cell]
            colour = METHOD_COLOURS[method]
            if not learns(method):
                level = np.mean(np.concatenate([values for _, values in curves]))
                ax.axhline(level, color=colour, ls=":", lw=1.2, label=f"{LABELS[method]} (level)")
                continue
            length = min(len(c[0]) for c in curves)
            episodes = curves[0][0][:length]
            values = np.stack([c[1][:length] for c in curves])
            ax.plot(
                episodes,
                values.mean(axis=0),
                color=colour,
                ls="--" if method.endswith("-tuned") else "-",
                label=f"{LABELS[method]} ({len(cell)} seed{'s' if len(cell) > 1 else ''})",
            )
            if len(cell) > 1:
                ax.fill_between(
                    episodes, values.min(axis=0), values.max(axis=0), color=colour, alpha=0.2
                )
        ax.set_yscale("symlog", linthresh=0.01)
        ax.set_xlabel("training episode")
        ax.set_ylabel("mean training reward per agent and step")
        ax.set_title(f"Fig. 5: {graph}, {REWARDS[reward]}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return _save(figure, path)


def _trajectories(run: Run) -> dict | None:
    path = run.path / "trajectories.json"
    return json.loads(path.read_text()) if path.exists() else None


def _graph(data: dict) -> Topology:
    graph = data["graph"]
    return Topology(graph["A"], graph["B"], name=graph.get("name", "custom"))


def fig6_trajectories(run: Run, path: Path) -> Path | None:
    """The run's saved policies at six points of training, one evaluation episode each."""
    data = _trajectories(run)
    if not data or not data["episodes"]:
        return None
    topology = _graph(data)
    figure = _figure(12, 8)
    for k, episode in enumerate(data["episodes"]):
        ax = figure.add_subplot(2, 3, k + 1)
        trail = np.asarray(data["positions"][str(episode)])
        draw_world(ax, trail, topology, f"after {episode} episodes")
        if k == 0:
            ax.legend(fontsize=7, loc="best")
    figure.suptitle(
        f"Fig. 6: {LABELS[run.method]} on {run.graph}, {REWARDS[run.reward]}, "
        f"seed {run.seed} (target in red)"
    )
    return _save(figure, path)


def fig7_trajectories(runs: list[Run], path: Path) -> Path | None:
    """The final policies of the N = 5 runs given, one evaluation episode each."""
    drawn = [(r, d) for r in runs if (d := _trajectories(r)) and d["episodes"]]
    if not drawn:
        return None
    columns = min(len(drawn), 2)
    rows = (len(drawn) + columns - 1) // columns
    figure = _figure(6 * columns, 5.5 * rows)
    for k, (run, data) in enumerate(drawn):
        ax = figure.add_subplot(rows, columns, k + 1)
        last = str(data["episodes"][-1])
        draw_world(
            ax,
            np.asarray(data["positions"][last]),
            _graph(data),
            f"{LABELS[run.method]}, {run.graph}, after {last} episodes",
        )
        if k == 0:
            ax.legend(fontsize=7, loc="best")
    figure.suptitle("Fig. 7: trajectories for N = 5 (target in red)")
    return _save(figure, path)


def performance_profiles(panels: dict[str, dict[str, dict]], path: Path) -> Path:
    """One panel per table: for each method, the fraction of its runs (all tasks of the table
    pooled) whose tracking reward is above τ, against τ (Agarwal et al., 2021)."""
    figure = _figure(5 * len(panels), 3.8)
    for k, (title, scores) in enumerate(panels.items()):
        ax = figure.add_subplot(1, len(panels), k + 1)
        pooled = {m: np.concatenate([np.asarray(v) for v in tasks.values()])
                  for m, tasks in scores.items()}  # fmt: skip
        every = np.concatenate(list(pooled.values()))
        margin = 0.05 * (every.max() - every.min()) or 1e-3  # start below the worst run
        thresholds = np.linspace(every.min() - margin, every.max() + margin, 400)
        for method, values in pooled.items():
            ax.step(
                thresholds,
                performance_profile(values, thresholds),
                where="post",
                color=METHOD_COLOURS.get(method, "grey"),
                label=f"{LABELS.get(method, method)} ({len(values)} runs)",
            )
        ax.set_xlabel("tracking reward τ")
        ax.locator_params(axis="x", nbins=5)
        ax.set_ylabel("fraction of runs above τ")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return _save(figure, path)


def run_curves(run_dir: Path, path: Path) -> Path:
    """One run's learning curves (``mad3pg plot RUN_DIR``): the training reward (binned) and
    the periodic evaluations against episodes, then one panel per column of ``losses.csv``
    that holds a value (a run too short to update has none, and gets no empty panels)."""
    losses = _loss_series(run_dir / "losses.csv")
    figure = _figure(6, 2.6 * (1 + len(losses)))
    ax = figure.add_subplot(1 + len(losses), 1, 1)
    ax.plot(*folder_learning_curve(run_dir, bins=100), label="training reward (binned)")
    if (run_dir / "evaluations.csv").exists():
        _, evaluations = read_table(run_dir / "evaluations.csv")
        if evaluations:
            ax.plot([int(r[0]) for r in evaluations], [float(r[1]) for r in evaluations], "o-",
                    label="evaluation tracking reward")  # fmt: skip
    ax.set_yscale("symlog", linthresh=0.01)
    ax.set_ylabel("reward")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(run_dir.name, fontsize=9)
    for k, (name, (episodes, values)) in enumerate(losses.items()):
        panel = figure.add_subplot(1 + len(losses), 1, k + 2, sharex=ax)
        panel.plot(episodes, values)
        panel.set_ylabel(name, fontsize=8)
        panel.grid(alpha=0.3)
    figure.axes[-1].set_xlabel("training episodes")
    return _save(figure, path)


def _loss_series(losses_csv: Path) -> dict[str, tuple[list[int], list[float]]]:
    """Each ``losses.csv`` column that has a value: (episodes, values)."""
    if not losses_csv.exists():
        return {}
    header, rows = read_table(losses_csv)
    series = {}
    for k, name in enumerate(header[2:], start=2):
        points = [(int(r[0]), float(r[k])) for r in rows if k < len(r) and r[k] != ""]
        points = [(e, v) for e, v in points if np.isfinite(v)]
        if points:
            series[name] = ([e for e, _ in points], [v for _, v in points])
    return series
