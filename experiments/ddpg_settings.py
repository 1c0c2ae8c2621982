"""Which DDPG-family settings the defaults use: full paper-n3 POSG runs, several seeds each.

    python experiments/ddpg_settings.py [--seeds 0 1 2] [--jobs 2] [--runs DIR]
        [--reproduction DIR] [--out FILE.md]

Each variant is a full default run (25,000 episodes, E = 50) of ``mad3pg train`` with a few
options changed, one CPU thread per run, ``jobs`` runs at a time. A variant's run folder
``RUNS/VARIANT__sSEED`` that holds an ``eval.json`` is not run again, so the script resumes
where it stopped. ``--reproduction`` adds rows read from a ``mad3pg reproduce`` folder (the
Table 3 POSG runs, made with the defaults of the time: gradients clipped per network).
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

from mad3pg.reproduce.aggregate import mean_ci

NETWORK = {"grad_clip_scope": "network", "init": "torch"}
TENSOR = {"grad_clip_scope": "tensor", "init": "torch"}
VARIANTS: dict[str, tuple[str, dict, str]] = {
    "cliptensor": ("mad3pg", TENSOR, "gradients clipped per weight and bias (MADDPG code)"),
    "glorot": ("mad3pg", {**NETWORK, "init": "glorot"}, "Glorot init, zero biases"),
    "maddpgcode": ("mad3pg", {**TENSOR, "init": "glorot"}, "both of the above"),
    "sigma02": ("mad3pg", {**NETWORK, "noise_std": 0.2}, "exploration σ = 0.2"),
    "maddpg_ct": ("maddpg", TENSOR, "gradients clipped per weight and bias"),
    "ddpg_ct": ("ddpg", TENSOR, "gradients clipped per weight and bias"),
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


def result(folder: Path) -> tuple[float, float] | None:
    """(tracking reward, wall seconds) of a finished run folder, None if unfinished."""
    path = folder / "eval.json"
    if not path.exists():
        return None
    data = json.loads(path.read_text())
    return data["tracking_reward"], data["wall_seconds"]


def row(label: str, algo: str, results: list[tuple[int, tuple[float, float]]]) -> str:
    rewards = [reward for _, (reward, _) in results]
    seconds = sum(wall for _, (_, wall) in results) / len(results)
    per_seed = ", ".join(f"{seed}: {reward:.4f}" for seed, (reward, _) in results)
    return f"| {algo} | {label} | {mean_ci(rewards).format()} | {per_seed} | {seconds:.0f} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--runs", type=Path, default=Path("runs/ddpg-settings"))
    parser.add_argument("--reproduction", type=Path, help="a `mad3pg reproduce` output folder")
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
        "# DDPG-family settings: paper-n3, POSG, 25,000 episodes, E = 50",
        "",
        f"`python experiments/ddpg_settings.py --seeds {' '.join(map(str, args.seeds))}` on "
        f"{platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{args.jobs} runs at a time, 1 thread each. Tracking reward: the final evaluation "
        "(1000 fixed starts), mean ± 95% CI over seeds (Student t). Wall: mean seconds per run.",
        "",
        "| algo | variant | tracking reward | per seed | wall s |",
        "| --- | --- | --- | --- | --- |",
    ]
    if args.reproduction:
        for algo in ("mad3pg", "maddpg", "ddpg"):
            folder = args.reproduction / "runs" / f"paper-n3__private__{algo}__seed"
            found = [(s, r) for s in args.seeds if (r := result(Path(f"{folder}{s}")))]
            if found:
                lines.append(row("gradients clipped per network (reproduction runs)", algo, found))
    for name in VARIANTS:
        found = [(s, r) for s in args.seeds if (r := result(args.runs / f"{name}__s{s}"))]
        if found:
            lines.append(row(VARIANTS[name][2], VARIANTS[name][0], found))
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
