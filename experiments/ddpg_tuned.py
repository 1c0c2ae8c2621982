"""A DDPG family that learns well (issue 12, part 4): which settings close the gap between the
paper's MAD3PG (−0.0089 on paper-n3, 5 seeds) and PPO (−0.0049) or the consensus law
(−0.0047), for all three critic views?

    python experiments/ddpg_tuned.py [--variants V ...] [--algos mad3pg ...]
        [--graphs paper-n3 ...] [--seeds 0 1] [--episodes 25000] [--jobs 2] [--report-only]

Each variant is the reproduction's run of its cell (POSG, the paper's 25,000 episodes, the
algorithm's defaults, ``mad3pg.reproduce.runner.run_config``) with a few DDPG options changed.
Runs go through the reproduction's executor into ``results/ddpg_tuned/runs/`` and are
compacted to records of a few hundred kB as they finish (commit them: a record counts as
done, so the study resumes from the repository alone). The ``default`` variant is not trained
here: its numbers are the reproduction's own records (``results/reproduction/runs``). A run
with fewer ``--episodes`` is a screen of the early curve; its record goes to
``results/ddpg_tuned/screens/`` and its own table.

``results/ddpg_tuned.md`` is drawn from the records alone, every variant tried with its seeds,
failures included: the final tracking reward (mean ± 95% t-interval), each seed's, and the
learning-curve check of the issue, the worst training-curve bin after the first 1,000 episodes
against a uniform random policy's mean reward on the same task.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import torch

from mad3pg.evaluation import evaluate_policy
from mad3pg.files import atomic_write_text, read_table
from mad3pg.reproduce.aggregate import mean_ci
from mad3pg.reproduce.grid import RunSpec
from mad3pg.reproduce.runner import run_config
from mad3pg.topology import resolve_topology
from mad3pg.training.config import TrainConfig
from mad3pg.training.executor import execute_runs

ROOT = Path(__file__).parents[1]
RECORDS = ROOT / "results" / "ddpg_tuned" / "runs"
REPRODUCTION = ROOT / "results" / "reproduction" / "runs"
SCREENS = ROOT / "results" / "ddpg_tuned" / "screens"
REPORT = ROOT / "results" / "ddpg_tuned.md"
EPISODES = 25_000
LR3 = {"lr_actor": 1e-3, "lr_critic": 1e-3}
LR3_LN = {**LR3, "critic_layer_norm": True}
TD3 = {"twin_critics": True, "target_noise": 0.2, "target_noise_clip": 0.5, "policy_delay": 2}
VARIANTS: dict[str, tuple[dict, str]] = {
    "default": ({}, "the paper's Table 2 and our clipping defaults (the reproduction's runs)"),
    "lr1e-3": (LR3, "Adam lr 1e-3 for actors and critics (Table 2: 1e-2)"),
    "lr1e-3_ln": (LR3_LN, "lr 1e-3, layer norm in the critics"),
    "lr3e-4_ln": (
        {"lr_actor": 3e-4, "lr_critic": 3e-4, "critic_layer_norm": True},
        "lr 3e-4, layer norm in the critics",
    ),  # fmt: skip
    "td3_lr1e-3": ({**LR3, **TD3}, "lr 1e-3, TD3: twin critics, target noise 0.2, delay 2"),
    "td3_lr1e-3_ln": ({**LR3, **TD3, "critic_layer_norm": True}, "the same with layer norm"),
    "lr1e-3_utd2": ({**LR3, "update_every": 50}, "lr 1e-3, twice the updates per transition"),
    "lr1e-3_n3": ({**LR3, "n_step": 3}, "lr 1e-3, 3-step returns"),
    "lr1e-3_ln_rs": (
        {**LR3_LN, "random_start": True},
        "lr 1e-3, layer norm, uniformly random actions until learning starts",
    ),
    "lr1e-3_ln_w250": (
        {**LR3_LN, "critic_warmup": 250},
        "lr 1e-3, layer norm, 250 critic-only updates first",
    ),
    "lr1e-3_ln_rs_w250": (
        {**LR3_LN, "random_start": True, "critic_warmup": 250},
        "lr 1e-3, layer norm, random actions through 250 critic-only updates",
    ),
    "lr1e-3_ln_rs_w1000": (
        {**LR3_LN, "random_start": True, "critic_warmup": 1000},
        "lr 1e-3, layer norm, random actions through 1000 critic-only updates",
    ),
    "lr1e-3_ln_rs_w750": (
        {**LR3_LN, "random_start": True, "critic_warmup": 750, "learning_starts": 6_400},
        "lr 1e-3, layer norm, learning from transition 6,400, random actions "
        "through 750 critic-only updates (the actors' first update at "
        "transition 81,400, in episodes 751-1,000)",
    ),
}


def variant_config(
    variant: str, algo: str, graph: str, seed: int, episodes: int = EPISODES
) -> TrainConfig:
    """The reproduction's config of the cell with the variant's options."""
    options, _ = VARIANTS[variant]
    config = run_config(RunSpec(algo, graph, "private", seed), episodes, None, "cpu")
    learner = dataclasses.replace(config.learner, **options)
    return dataclasses.replace(config, learner=learner)


def record(variant: str, algo: str, graph: str, seed: int, episodes: int = EPISODES) -> Path:
    name = RunSpec(algo, graph, "private", seed).name
    if episodes != EPISODES:
        return SCREENS / f"{variant}__{episodes}ep__{name}"
    if variant == "default":
        return REPRODUCTION / name
    return RECORDS / f"{variant}__{name}"


def random_reward(graph: str, episodes: int = 1000) -> float:
    """A uniform random policy's mean r_i per agent and step (the curve check's bar)."""
    generator = torch.Generator().manual_seed(0)

    def policy(obs: torch.Tensor) -> torch.Tensor:
        return torch.rand(*obs.shape[:2], 2, generator=generator) * 2 - 1

    config = TrainConfig(topology=graph)
    return evaluate_policy(policy, config.graph, config.env, episodes, 0)["tracking_reward"]


def worst_after(curve: Path, first: int = 1000) -> float:
    """The lowest training-curve reward of the bins after episode ``first``."""
    header, rows = read_table(curve)
    episode, reward = header.index("episode"), header.index("reward_mean")
    return min(float(row[reward]) for row in rows if int(row[episode]) > first)


def report(variants: list[str], algos: list[str], graphs: list[str]) -> str:
    lines = ["# DDPG-family settings beyond the paper (issue 12, part 4)", "",
             "POSG, the paper's 25,000 episodes, `python experiments/ddpg_tuned.py`. Tracking "
             "reward: the final evaluation (1000 fixed starts), mean ± 95% t-interval over "
             "seeds. Curve: the worst binned training-curve reward after episode 1,000, "
             "against a uniform random policy's mean reward (the bar it must stay above).",
             ""]  # fmt: skip
    screened = sorted({int(p.name.split("__")[1][:-2]) for p in SCREENS.glob("*ep__*")})
    for graph in graphs:
        bar = random_reward(graph)
        lines += [f"## {graph} (random policy: {bar:.4f})", ""]
        for episodes in [EPISODES, *screened]:
            rows = [_row(v, a, graph, episodes, bar) for a in algos for v in variants]
            if not any(rows):
                continue
            if episodes != EPISODES:
                lines += [f"Screens of the early curve: {episodes:,} episodes, the same "
                          "settings otherwise (`--episodes`); the reward is after "
                          f"{episodes:,} episodes, not the paper's budget.", ""]  # fmt: skip
            lines += ["| algo | variant | tracking reward | per seed | worst curve bin after 1k "
                      "| above random |", "| --- | --- | --- | --- | --- | --- |"]  # fmt: skip
            lines += [row for row in rows if row] + [""]
    return "\n".join(lines)


def _row(variant: str, algo: str, graph: str, episodes: int, bar: float) -> str | None:
    """A variant's table row: its seeds' final rewards and the curve check; None: no runs."""
    seeds = {}  # training seed -> (tracking reward, record)
    for path in sorted(_records(variant, algo, graph, episodes)):
        reward = json.loads((path / "eval.json").read_text())["tracking_reward"]
        seed = json.loads((path / "config.json").read_text())["seed"]
        seeds[seed] = (reward, path)
    if not seeds:
        return None
    rewards = [value for value, _ in seeds.values()]
    summary = mean_ci(rewards)
    worst = min(worst_after(path / "curve.csv") for _, path in seeds.values())
    per_seed = ", ".join(f"{s}: {v:.4f}" for s, (v, _) in sorted(seeds.items()))
    interval = f"{summary.mean:.4f}" + (f" ± {summary.half_width:.4f}" if len(rewards) > 1 else "")
    above = "yes" if worst > bar else "no"
    return (f"| {algo} | {variant}: {VARIANTS[variant][1]} | {interval} | {per_seed} | "
            f"{worst:.4f} | {above} |")  # fmt: skip


def _records(variant: str, algo: str, graph: str, episodes: int = EPISODES) -> list[Path]:
    """The finished records of a variant's cell, whatever seeds they have."""
    if episodes != EPISODES:
        pattern = record(variant, algo, graph, 0, episodes).name.replace("seed0", "seed*")
        folder = SCREENS
    elif variant == "default":
        pattern = RunSpec(algo, graph, "private", 0).name.replace("seed0", "seed*")
        folder = REPRODUCTION
    else:
        name = RunSpec(algo, graph, "private", 0).name.replace("seed0", "seed*")
        pattern, folder = f"{variant}__{name}", RECORDS
    return [p for p in folder.glob(pattern) if (p / "eval.json").exists()
            and (p / "curve.csv").exists()]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variants", nargs="+", default=[v for v in VARIANTS if v != "default"],
                        choices=list(VARIANTS))  # fmt: skip
    parser.add_argument("--algos", nargs="+", default=["mad3pg"],
                        choices=["mad3pg", "maddpg", "ddpg"])  # fmt: skip
    parser.add_argument("--graphs", nargs="+", default=["paper-n3"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--episodes", type=int, default=EPISODES,
                        help="fewer: a screen of the early curve, kept apart")  # fmt: skip
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--report-only", action="store_true", help="train nothing")
    args = parser.parse_args()
    for graph in args.graphs:
        resolve_topology(graph)  # an unknown graph is refused before anything runs
    if not args.report_only:
        runs = {
            record(v, a, g, s, args.episodes): variant_config(v, a, g, s, args.episodes)
            for v in args.variants if v != "default"
            for a in args.algos for g in args.graphs for s in args.seeds
        }  # fmt: skip
        execute_runs(runs, jobs=args.jobs, threads=1)
    shown = ["default", *[v for v in VARIANTS if v != "default"]]
    atomic_write_text(REPORT, report(shown, args.algos, args.graphs) + "\n")
    print(f"wrote {REPORT}")


if __name__ == "__main__":
    main()
