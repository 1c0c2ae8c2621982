"""Learning at scale (issue 11): does the neighbour critic beat the all-agent critic once the
all-agent critic has 10 or 20 agents' inputs, and how much faster is it?

    python experiments/scaling.py [--jobs 2] [--runs runs/scaling] [--report-only]

The study: POSG (private rewards), the paper's 25,000 episodes, each algorithm's defaults,
on ``tree-10`` and ``chain-20``: MAD3PG and MADDPG with seeds 0-2, DDPG, PPO and the two
yardsticks (the consensus law, and the MPC on its own 1000 episodes) with seed 0; and
``paper-n3`` beside them (MAD3PG with seeds 0-4, the check that the gathered critic still
learns as before, the others with seed 0). Each run is an ordinary ``mad3pg train`` run
in ``RUNS/GRAPH__ALGO__sSEED`` (checkpoints there, not committed), one CPU thread, ``jobs``
runs at a time, in the order of ``priority``.

As each run finishes, a compact record of it goes to ``results/scaling/runs/NAME/``:
``eval.json``, ``evaluations.csv``, the training curve binned to 250 rows (``curve.csv``),
the final actors (``actor.pt``) and ``config.json``; kilobytes, meant to be committed. A run
with a record counts as done, so the study resumes from the repository alone, on any
machine. ``results/scaling.md`` and ``results/scaling.png`` are drawn from the records alone.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

from mad3pg.algorithms.catalogue import get_method
from mad3pg.machine import machine_description
from mad3pg.reproduce.aggregate import mean_ci
from mad3pg.reproduce.statistics import (
    margin_share,
    probability_of_improvement,
    ratio_text,
    ratio_to_consensus,
)
from mad3pg.training.studies import cli, run_all, train_to_end, write_record

ROOT = Path(__file__).parents[1]
RECORDS = ROOT / "results" / "scaling" / "runs"
REPORT = ROOT / "results" / "scaling.md"
GRAPHS = ("paper-n3", "tree-10", "chain-20")
SEEDS = {"mad3pg": (0, 1, 2), "maddpg": (0, 1, 2), "ddpg": (0,), "ppo": (0,), "consensus": (0,),
         "mpc": (0,)}  # fmt: skip
SEEDS_AT = {"paper-n3": {**SEEDS, "mad3pg": (0, 1, 2, 3, 4), "maddpg": (0,)}}
EPISODES = 25_000
# rough cost of a run relative to MAD3PG's
COST = {"maddpg": 2.0, "mad3pg": 1.0, "ddpg": 0.9, "ppo": 0.8, "consensus": 0.05, "mpc": 0.1}


@dataclass(frozen=True)
class Run:
    graph: str
    algo: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.graph}__{self.algo}__s{self.seed}"

    @property
    def agents(self) -> int:
        return agents(self.graph)


def agents(graph: str) -> int:
    return int(graph.split("-")[1].lstrip("n"))


def seeds(graph: str, algo: str) -> tuple[int, ...]:
    return SEEDS_AT.get(graph, SEEDS)[algo]


def study() -> list[Run]:
    return [Run(g, a, s) for g in GRAPHS for a in SEEDS for s in seeds(g, a)]


def priority(run: Run) -> tuple:
    """paper-n3 first (the 5-seed check), then every graph's seed 0, then the other seeds;
    within each, smaller graphs first, MAD3PG and MADDPG (the comparison) before the others,
    cheaper runs first, so an interrupted study has answered as much as it could."""
    others = run.algo not in ("mad3pg", "maddpg")
    return (run.graph != "paper-n3", run.seed > 0, run.agents, others, COST[run.algo])


def train_command(run: Run, runs: Path) -> list[str]:
    command = [cli(), "train", "--algo", run.algo, "--topology", run.graph]
    method = get_method(run.algo)  # a yardstick plays its own short budget: it does not learn
    episodes = EPISODES if method.learns else min(EPISODES, method.episodes)
    command += ["--seed", str(run.seed), "--episodes", str(episodes), "--reward", "private"]
    return [*command, "--out", str(runs / run.name)]


def execute(run: Run, runs: Path) -> None:
    """Train (or resume) the run, then write its compact record."""
    train_to_end(runs / run.name, lambda: train_command(run, runs))
    write_record(runs / run.name, RECORDS / run.name)
    print(f"{run.name}: done", flush=True)


def finished(run: Run) -> dict | None:
    path = RECORDS / run.name / "eval.json"
    return json.loads(path.read_text()) if path.exists() else None


def results_of(graph: str, algo: str) -> list[tuple[int, dict]]:
    """(seed, eval.json) of the finished runs of one method on one graph."""
    return [(r.seed, e) for r in study() if (r.graph, r.algo) == (graph, algo)
            if (e := finished(r))]  # fmt: skip


def mean_reward(graph: str, algo: str) -> float:
    """The mean tracking reward of a method's finished runs on a graph (NaN: none)."""
    return mean_ci(e["tracking_reward"] for _, e in results_of(graph, algo)).mean


# -- the report -------------------------------------------------------------------------------
def report() -> str:
    lines = [
        "# Learning at scale: paper-n3, tree-10 and chain-20 (issue 11)",
        "",
        "`python experiments/scaling.py` (records in `results/scaling/runs/`). POSG, the "
        f"paper's {EPISODES:,} episodes (the MPC, which does not learn: its default "
        f"{get_method('mpc').episodes:,}), each algorithm's defaults (the DDPG family with "
        "E = 250 env copies), one CPU thread per run, two runs at a time on "
        f"{machine_description()}. "
        "Tracking reward: the final evaluation (1000 fixed starts), mean ± 95% CI over seeds "
        "(Student t). Wall time: the training run's own seconds, mean over seeds; runs shared "
        "the 2-core machine with one other run, so compare times within this table. Seeds 1-2 "
        "of tree-10 and chain-20 also shared it with test runs and other work (not so seed 0), "
        "so their times are inflated; the seed-0 ratio is given beside the mean one.",
        "",
        "÷ consensus: the mean tracking reward over the consensus law's (rewards are costs: "
        "below 1 is better than the law); share of margin: (R − R_consensus) / "
        "(R_MPC − R_consensus), 1 at the full-information MPC, negative below the law.",
        "",
        "| graph | N | method | critic sees | seeds | tracking reward | ÷ consensus "
        "| share of margin | per seed | wall s per run |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    sees = {"mad3pg": "self + neighbours", "maddpg": "all N", "ddpg": "self", "ppo": "self",
            "mpc": "(plans on all N)"}  # fmt: skip
    for graph in GRAPHS:
        levels = {y: mean_reward(graph, y) for y in ("consensus", "mpc")}
        for algo in SEEDS:
            results = results_of(graph, algo)
            if not results:
                continue
            reward = mean_ci(e["tracking_reward"] for _, e in results)
            seconds = mean_ci(e["wall_seconds"] for _, e in results)
            per_seed = ", ".join(f"{s}: {e['tracking_reward']:.4f}" for s, e in results)
            ratio = ratio_to_consensus(reward.mean, levels["consensus"])
            share = margin_share(reward.mean, levels["consensus"], levels["mpc"])
            lines.append(
                f"| {graph} | {agents(graph)} | {algo} | {sees.get(algo, '–')} | "
                f"{len(results)}/{len(seeds(graph, algo))} | {reward.format()} | "
                f"{ratio_text(ratio)} | {ratio_text(share)} | {per_seed} | {seconds.mean:,.0f} |"
            )
    lines += ["", "MAD3PG against MADDPG, read off the rows above:", ""]
    for graph in GRAPHS:
        mine, theirs = ([e for _, e in results_of(graph, algo)] for algo in ("mad3pg", "maddpg"))
        if mine and theirs:
            ours, other = (mean_ci(e["tracking_reward"] for e in x) for x in (mine, theirs))
            speed = (
                mean_ci(e["wall_seconds"] for e in theirs).mean
                / mean_ci(e["wall_seconds"] for e in mine).mean
            )
            seed0 = theirs[0]["wall_seconds"] / mine[0]["wall_seconds"]
            better = "better" if ours.mean > other.mean else "worse"
            chance = probability_of_improvement(
                {graph: [e["tracking_reward"] for e in mine]},
                {graph: [e["tracking_reward"] for e in theirs]},
            )
            lines.append(
                f"- {graph}: MAD3PG {ours.format()} against MADDPG {other.format()} "
                f"({len(mine)} and {len(theirs)} seeds: {better} on the mean; a MAD3PG run "
                f"beats a MADDPG run with probability {chance:.2f}); MADDPG's wall time per "
                f"run over MAD3PG's: {speed:.2f}× ({seed0:.2f}× on seed 0)"
            )
    missing = [r.name for r in study() if not finished(r)]
    lines += ["", f"Runs still to do: {', '.join(missing) if missing else 'none'}.", ""]
    lines.append("Figure: [scaling.png](scaling.png), tracking reward and wall time against N.")
    return "\n".join(lines) + "\n"


def figure(path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.6))
    for algo in SEEDS:
        points = []
        for graph in GRAPHS:
            results = [e for _, e in results_of(graph, algo)]
            if results:
                n = agents(graph)
                reward = mean_ci(e["tracking_reward"] for e in results)
                seconds = mean_ci(e["wall_seconds"] for e in results)
                points.append((n, reward, seconds))
        if not points:
            continue
        ns = [p[0] for p in points]
        line = left.plot(ns, [p[1].mean for p in points], "o-", label=algo)[0]
        for graph in GRAPHS:  # every seed as a dot: 3 seeds and one outlier make a t-interval
            seeds = [e["tracking_reward"] for _, e in results_of(graph, algo)]  # misleading
            left.plot([agents(graph)] * len(seeds), seeds, ".", color=line.get_color(), alpha=0.6)
        right.plot(ns, [p[2].mean for p in points], "o-", label=algo)
    left.set(xlabel="trackers N", ylabel="tracking reward (symlog)", yscale="symlog",
             title="final evaluation: mean (line), seeds (dots)")  # fmt: skip
    left.set_yscale("symlog", linthresh=0.01)
    right.set(xlabel="trackers N", ylabel="wall seconds per run", yscale="log",
              title="training time")  # fmt: skip
    for ax in (left, right):
        ax.set_xticks([agents(g) for g in GRAPHS])
        ax.grid(alpha=0.3)
    left.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--runs", type=Path, default=ROOT / "runs" / "scaling")
    parser.add_argument("--only", nargs="+", help="run names (GRAPH__ALGO__sSEED) to run")
    parser.add_argument("--report-only", action="store_true", help="tabulate, run nothing")
    args = parser.parse_args()
    todo = [] if args.report_only else [r for r in study() if not finished(r)]
    if args.only:
        todo = [r for r in todo if r.name in args.only]
    todo.sort(key=priority)
    args.runs.mkdir(parents=True, exist_ok=True)
    failed = run_all(todo, lambda run: execute(run, args.runs), args.jobs)
    REPORT.write_text(report())
    figure(REPORT.with_suffix(".png"))
    print(REPORT.read_text())
    if failed:
        raise SystemExit(f"{len(failed)} run(s) failed; rerun to retry them")


if __name__ == "__main__":
    main()
