"""``mad3pg robustness RUN…``: trained policies evaluated over a grid of communication settings
(``mad3pg.env.links``), written as ``OUT/robustness.csv``, a markdown table and a figure of
tracking reward and final distance against the failure rate and the range, one line per method.

Each setting changes one thing from the run's own task: a link failure rate p (ranges off), or
a communication range r (no failures). Every policy is evaluated on the same starts (its run's
evaluation seed), so the settings differ only in their links. A policy keeps the observation
layout it was trained with: one trained on the static graph sees no link flags.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from mad3pg.files import atomic_write_text, csv_text, refuse_symlink
from mad3pg.options import require_comm_range, require_link_failure
from mad3pg.reproduce.aggregate import mean_ci
from mad3pg.reproduce.statistics import margin_share, ratio_to_consensus
from mad3pg.training.evaluate import evaluate_under
from mad3pg.training.policy import load_policy

COLUMNS = ("run", "method", "graph", "seed", "trained_link_failure", "setting", "link_failure",
           "comm_range", "tracking_reward", "final_distance_mean", "episodes")  # fmt: skip


@dataclass(frozen=True)
class Setting:
    """One communication setting: ``link_failure`` p with no range limit, or ``comm_range`` r
    with no failures."""

    link_failure: float = 0.0
    comm_range: float | None = None

    @property
    def name(self) -> str:
        if self.comm_range is not None:
            return f"range {self.comm_range:g}"
        return f"p = {self.link_failure:g}"

    def options(self, failure_scope: str) -> dict:
        return {"link_failure": self.link_failure, "comm_range": self.comm_range,
                "failure_scope": failure_scope}  # fmt: skip


def settings(failures: list[float], ranges: list[float]) -> list[Setting]:
    if not failures and not ranges:
        raise ValueError("give --link-failure and/or --comm-range values to evaluate under")
    for p in failures:
        require_link_failure(p, "--link-failure values")
    for r in ranges:
        require_comm_range(r, "--comm-range values")
    return [Setting(link_failure=p) for p in failures] + [Setting(comm_range=r) for r in ranges]


def method_label(config) -> str:
    """The algorithm, marked with the failure rate it was trained under, if any."""
    p = config.env.link_failure
    return config.algo if p == 0 else f"{config.algo} (trained p = {p:g})"


def evaluate_grid(
    runs: list[Path],
    grid: list[Setting],
    *,
    failure_scope: str = "step",
    episodes: int | None = None,
    log=print,
) -> list[dict]:
    """One row per run and setting (see ``COLUMNS``)."""
    policies = [(run, load_policy(run)) for run in runs]  # every run loads before any evaluates
    rows = []
    for run, policy in policies:
        config = policy.config
        count = config.final_eval_episodes if episodes is None else episodes
        for setting in grid:
            result = evaluate_under(policy, setting.options(failure_scope), count,
                                    config.eval_seed)  # fmt: skip
            rows.append({
                "run": run.name if run.is_dir() else run.stem,
                "method": method_label(config),
                "graph": config.graph.name,
                "seed": config.seed,
                "trained_link_failure": config.env.link_failure,
                "setting": setting.name,
                "link_failure": setting.link_failure,
                "comm_range": "" if setting.comm_range is None else setting.comm_range,
                "tracking_reward": result["tracking_reward"],
                "final_distance_mean": result["final_distance_mean"],
                "episodes": count,
            })  # fmt: skip
        log(f"evaluated {run} under {len(grid)} settings")
    return rows


def summary(rows: list[dict]) -> dict:
    """(graph, method, setting) -> (tracking reward's mean and 95% t-interval over the runs,
    mean final distance)."""
    groups = defaultdict(list)
    for row in rows:
        groups[(row["graph"], row["method"], row["setting"])].append(row)
    return {
        key: (
            mean_ci(r["tracking_reward"] for r in group),
            sum(r["final_distance_mean"] for r in group) / len(group),
        )
        for key, group in groups.items()
    }


def markdown_table(rows: list[dict], grid: list[Setting]) -> str:
    """Per graph, a row per method and a column per setting: mean tracking reward (and final
    distance) over the method's runs."""
    means = summary(rows)
    lines = ["# Robustness to communication faults", "",
             "Tracking reward per setting: the mean over each method's n runs ± its 95% "
             "t-interval, and the mean final distance in brackets; every policy on its run's "
             "evaluation starts.", ""]  # fmt: skip
    for graph in sorted({r["graph"] for r in rows}):
        methods = sorted({m for g, m, _ in means if g == graph})
        lines += [f"## {graph}", "", "| method | n | " + " | ".join(s.name for s in grid) + " |",
                  "| --- | --- | " + " | ".join("---" for _ in grid) + " |"]  # fmt: skip
        for method in methods:
            cells = []
            for setting in grid:
                reward, distance = means[(graph, method, setting.name)]
                interval = "" if reward.n < 2 else f" ± {reward.half_width:.4f}"
                cells.append(f"{reward.mean:.4f}{interval} ({distance:.3f})")
            lines.append(f"| {method} | {reward.n} | " + " | ".join(cells) + " |")
        lines += ["", *_against_yardsticks(means, graph, methods, grid), ""]
    return "\n".join(lines)


def _against_yardsticks(means: dict, graph: str, methods: list[str], grid: list[Setting]):
    """Per setting, each method's mean over the consensus law's there, and its share of the
    consensus-to-MPC margin there (both yardsticks under the same links; the MPC reads the
    true state, so links do not change it). Empty without the consensus law's runs."""
    if (graph, "consensus", grid[0].name) not in means:
        return []
    lines = [
        "Against the yardsticks under the same setting: the mean over the consensus law's "
        "(rewards are costs: below 1 is better than the law) / the share of the margin from "
        "the law to the MPC, (R − R_consensus) / (R_MPC − R_consensus).",
        "",
        "| method | " + " | ".join(s.name for s in grid) + " |",
        "| --- | " + " | ".join("---" for _ in grid) + " |",
    ]
    for method in methods:
        cells = []
        for setting in grid:
            level = {y: means.get((graph, y, setting.name)) for y in ("consensus", "mpc")}
            reward = means[(graph, method, setting.name)][0].mean
            consensus = level["consensus"][0].mean
            mpc = level["mpc"][0].mean if level["mpc"] else math.nan
            share = margin_share(reward, consensus, mpc)
            cells.append(f"{ratio_to_consensus(reward, consensus):.2f} / {share:.2f}")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return lines


def draw(rows: list[dict], grid: list[Setting], path: Path) -> None:
    """Per graph: tracking reward and final distance against p, and against the range."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    means = summary(rows)
    graphs = sorted({r["graph"] for r in rows})
    axes_of = [
        (key, label)
        for key, label in (("link_failure", "link failure rate p"),
                           ("comm_range", "communication range r"))
        if any((s.comm_range is not None) == (key == "comm_range") for s in grid)
    ]  # fmt: skip
    cols = 2 * len(axes_of)
    figure, axes = plt.subplots(len(graphs), cols, figsize=(4 * cols, 3.2 * len(graphs)),
                                squeeze=False)  # fmt: skip
    for row, graph in enumerate(graphs):
        methods = sorted({m for g, m, _ in means if g == graph})
        for a, (key, label) in enumerate(axes_of):
            points = [s for s in grid if (s.comm_range is not None) == (key == "comm_range")]
            x = [s.comm_range if key == "comm_range" else s.link_failure for s in points]
            for method in methods:
                reward = [means[(graph, method, s.name)][0].mean for s in points]
                distance = [means[(graph, method, s.name)][1] for s in points]
                axes[row, 2 * a].plot(x, reward, marker="o", label=method)
                axes[row, 2 * a + 1].plot(x, distance, marker="o", label=method)
            axes[row, 2 * a].set(xlabel=label, ylabel="tracking reward", title=graph)
            axes[row, 2 * a + 1].set(xlabel=label, ylabel="final distance", title=graph)
            axes[row, 2 * a].set_yscale("symlog", linthresh=1e-3)
    axes[0, 0].legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def outputs(out: Path) -> list[Path]:
    return [out / f"robustness.{ext}" for ext in ("csv", "md", "png", "json")]


def refuse_existing(out: Path, overwrite: bool) -> None:
    """An earlier result is replaced only with ``overwrite``; a symlink never."""
    for path in outputs(out):
        refuse_symlink(path)
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} exists; pass --overwrite to replace it")


def write(out: Path, rows: list[dict], grid: list[Setting], overwrite: bool) -> list[Path]:
    """``out/robustness.csv``, ``.md``, ``.png`` and ``.json`` (the rows)."""
    refuse_existing(out, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    paths = outputs(out)
    atomic_write_text(paths[0], csv_text([list(COLUMNS)] + [[r[c] for c in COLUMNS] for r in rows]))
    atomic_write_text(paths[1], markdown_table(rows, grid) + "\n")
    draw(rows, grid, paths[2])
    atomic_write_text(paths[3], json.dumps(rows, indent=1) + "\n")
    return paths


def robustness_arguments(parser: argparse.ArgumentParser) -> None:
    from mad3pg.env.links import FAILURE_SCOPES

    parser.description = (
        "Evaluate each run's final policy (a run folder, a compact record or a policy file) on "
        "its run's evaluation starts under each link failure rate (no range limit) and each "
        "communication range (no failures); write OUT/robustness.csv, .md (mean per method), "
        ".png (tracking reward and final distance against p and r, a line per method) and "
        ".json."
    )
    add = parser.add_argument
    add("runs", nargs="+", help="run folders or policy files")
    add("--link-failure", type=_float_list, default=[], metavar="P,P,...",
        help="link failure rates to evaluate at, e.g. 0,0.1,0.2,0.4")  # fmt: skip
    add("--comm-range", type=_float_list, default=[], metavar="R,R,...",
        help="communication ranges to evaluate at, e.g. 0.5,1.0")  # fmt: skip
    add("--failure-scope", choices=FAILURE_SCOPES, default="step",
        help="failures drawn every step (default) or once per episode")  # fmt: skip
    add("--episodes", type=int, default=None,
        help="evaluation episodes per setting (default: each run's final evaluation, 1000)",
    )  # fmt: skip
    add("--out", default="robustness", help="output folder")
    add("--overwrite", action="store_true", help="replace an earlier result")


def _float_list(text: str) -> list[float]:
    try:
        return [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected numbers separated by commas, got {text!r}"
        ) from None


def robustness_command(args: argparse.Namespace) -> int:
    grid = settings(args.link_failure, args.comm_range)
    runs = [Path(run) for run in args.runs]
    missing = [str(run) for run in runs if not run.exists()]
    if missing:
        raise ValueError(f"no such run folder or policy file: {', '.join(missing)}")
    unfinished = [str(run) for run in runs if run.is_dir() and not (run / "eval.json").exists()]
    if unfinished:  # its latest snapshot is not its result
        raise ValueError(
            f"unfinished run(s) (no eval.json): {', '.join(unfinished)}; their latest snapshot "
            "is not their result: finish them first (mad3pg train --resume --out RUN)"
        )
    out = Path(args.out)
    refuse_existing(out, args.overwrite)  # before the evaluations, not after
    rows = evaluate_grid(runs, grid, failure_scope=args.failure_scope, episodes=args.episodes)
    for path in write(out, rows, grid, args.overwrite):
        print(f"wrote {path}")
    return 0
