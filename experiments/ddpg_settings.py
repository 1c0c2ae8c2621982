"""Which DDPG-family settings the defaults use: full paper-n3 POSG runs, several seeds each.

    python experiments/ddpg_settings.py [--seeds 0 1 2] [--jobs 2] [--runs DIR]
        [--only VARIANT ...] [--report-only] [--out FILE.md]

Each variant is a full default run (25,000 episodes, E = 50) of ``mad3pg train`` with a few
options changed, one CPU thread per run, ``jobs`` runs at a time. A variant's run folder
``RUNS/VARIANT__sSEED`` that holds an ``eval.json`` is not run again, so the script resumes
where it stopped; ``--report-only`` tabulates the folders there without running anything.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import torch

from mad3pg.env.tracking import TrackingEnv
from mad3pg.reproduce.aggregate import mean_ci
from mad3pg.training import build_learner
from mad3pg.training.config import TrainConfig

NETWORK = {"grad_clip_scope": "network", "init": "torch", "num_envs": 50}
TENSOR = {"grad_clip_scope": "tensor", "init": "torch", "num_envs": 50}
DEFAULT = {**TENSOR, "num_envs": 250}
VARIANTS: dict[str, tuple[str, dict, str]] = {
    "network": ("mad3pg", NETWORK, "per network, E = 50 (the first defaults)"),
    "cliptensor": ("mad3pg", TENSOR, "per weight and bias, E = 50"),
    "glorot": ("mad3pg", {**NETWORK, "init": "glorot"}, "per network, Glorot init, E = 50"),
    "maddpgcode": ("mad3pg", {**TENSOR, "init": "glorot"}, "per weight and bias, Glorot, E = 50"),
    "sigma02": ("mad3pg", {**NETWORK, "noise_std": 0.2}, "per network, σ = 0.2, E = 50"),
    "e250": ("mad3pg", DEFAULT, "per weight and bias, E = 250 (the defaults)"),
    "maddpg_network": ("maddpg", NETWORK, "per network, E = 50 (the first defaults)"),
    "maddpg_ct": ("maddpg", TENSOR, "per weight and bias, E = 50"),
    "maddpg_e250": ("maddpg", DEFAULT, "per weight and bias, E = 250 (the defaults)"),
    "ddpg_network": ("ddpg", NETWORK, "per network, E = 50 (the first defaults)"),
    "ddpg_ct": ("ddpg", TENSOR, "per weight and bias, E = 50"),
    "ddpg_e250": ("ddpg", DEFAULT, "per weight and bias, E = 250 (the defaults)"),
}


def train_command(name: str, seed: int, runs: Path) -> list[str]:
    algo, options, _ = VARIANTS[name]
    mad3pg = Path(sys.executable).parent / "mad3pg"  # the CLI installed beside this Python
    command = [str(mad3pg), "train", "--algo", algo, "--seed", str(seed)]
    command += ["--topology", "paper-n3", "--threads", "1", "--no-progress"]
    command += ["--checkpoint-every", "25000", "--out", str(runs / f"{name}__s{seed}")]
    for key, value in options.items():
        command += [f"--{key.replace('_', '-')}", str(value)]
    return command


def run(name: str, seed: int, runs: Path) -> None:
    if (runs / f"{name}__s{seed}" / "eval.json").exists():
        return
    subprocess.run(train_command(name, seed, runs), check=True, capture_output=True)
    print(f"{name} seed {seed}: done", flush=True)


def tracking_reward(folder: Path) -> float | None:
    """The final evaluation's tracking reward of a finished run folder, None if unfinished."""
    path = folder / "eval.json"
    return json.loads(path.read_text())["tracking_reward"] if path.exists() else None


@torch.no_grad()
def alive_units(folder: Path, samples: int = 10_000) -> list[float] | None:
    """Share of the critics' ReLU units (per hidden layer, mean over agents) active on at
    least one of ``samples`` replay transitions, from the run's final checkpoint."""
    path = folder / "checkpoint.pt"
    if not path.exists():
        return None
    state = torch.load(path, map_location="cpu")
    config = TrainConfig.load(folder / "config.json")
    learner = build_learner(config)
    buffer = state["buffer"]
    index = torch.randint(buffer["size"], (samples,), generator=torch.Generator().manual_seed(0))
    obs = buffer["obs"][index]
    if obs.shape[1] == config.graph.num_agents + 1:  # env states (issue 11): rebuild eq. (8)
        obs = TrackingEnv(config.graph, config=config.env).observe_states(obs)
    h = learner.critic_input(obs, buffer["actions"][index])
    shares = []
    for weight, bias in learner.critic.layers(state["learner"]["critic"])[:-1]:
        h = torch.baddbmm(bias, h, weight).relu_()  # [N, samples, hidden]
        shares.append((h > 0).any(dim=1).float().mean().item())
    return shares


def row(name: str, runs: Path, results: list[tuple[int, float]]) -> str:
    algo, _, label = VARIANTS[name]
    summary = mean_ci([reward for _, reward in results]).format()
    per_seed = ", ".join(f"{seed}: {reward:.4f}" for seed, reward in results)
    alive = [a for seed, _ in results if (a := alive_units(runs / f"{name}__s{seed}"))]
    units = " / ".join(f"{sum(layer) / len(alive):.0%}" for layer in zip(*alive)) or "–"
    return f"| {algo} | {label} | {summary} | {per_seed} | {units} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--runs", type=Path, default=Path("runs/ddpg-settings"))
    parser.add_argument("--only", nargs="+", choices=sorted(VARIANTS), help="variants to run")
    parser.add_argument("--report-only", action="store_true", help="tabulate, run nothing")
    parser.add_argument("--out", type=Path, default=Path("results/ddpg_settings.md"))
    args = parser.parse_args()
    names = [] if args.report_only else args.only or list(VARIANTS)
    args.runs.mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(args.jobs) as pool:  # each job is a process of its own
        for future in [pool.submit(run, n, s, args.runs) for n in names for s in args.seeds]:
            future.result()

    lines = [
        "# DDPG-family settings: paper-n3, POSG, 25,000 episodes",
        "",
        f"`python experiments/ddpg_settings.py --seeds {' '.join(map(str, args.seeds))}` on "
        f"{platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{args.jobs} runs at a time, 1 thread each. Tracking reward: the final evaluation "
        "(1000 fixed starts), mean ± 95% CI over seeds (Student t). Variant: the gradient "
        "clipping (grad_clip_scope), E (num_envs) and any other change; options not named "
        "are the defaults (Table 2; exploration σ = 0.1; nn.Linear init). Critic units "
        "alive: the share of the critics' ReLU units (hidden layer 1 / 2) active on at least "
        "one of 10,000 replay transitions at the end of the run, mean over agents and seeds. "
        "A run's numbers do not depend on its thread count or checkpoint period (checked bit "
        "for bit), so the per-network runs, made alone with 2 threads before the options "
        "existed, compare.",
        "",
        "| algo | variant: gradients clipped | tracking reward | per seed | critic units alive |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name in VARIANTS:
        found = [(s, r) for s in args.seeds if (r := tracking_reward(args.runs / f"{name}__s{s}"))]
        if found:
            lines.append(row(name, args.runs, found))
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
