"""Robustness to communication faults (issue 13): which method copes when links drop or are
range-limited, and does training under faults buy robustness?

    python experiments/robustness.py [--jobs 2] [--seeds 3] [--eval-only]

On ``paper-n3`` and ``paper-n5-a1`` (POSG, the paper's 25,000 episodes, each algorithm's
defaults):

- MAD3PG, MADDPG, DDPG, PPO and the yardsticks (the consensus law and the MPC, which do
  not learn) on the static graph: the
  reproduction's own runs, read from their committed records in
  ``results/reproduction/runs`` (run ``mad3pg reproduce`` for any that are missing);
- MAD3PG and PPO trained with every link down with probability p = 0.2 per step, trained here
  into ``results/robustness/runs`` by the reproduction's executor (compact records, committed;
  a record counts as done, so the study resumes from the repository alone);

each evaluated on its run's 1000 evaluation starts at p ∈ {0, 0.1, 0.2, 0.4} and at ranges
0.5 and 1.0, through ``mad3pg.robustness``. The result is ``results/robustness/robustness.md``
(with .csv, .json and .png beside it). Policies whose records are not there yet are listed
and left out, so the study can be drawn before the reproduction has finished.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from mad3pg.files import atomic_write_text
from mad3pg.reproduce.grid import YARDSTICKS, RunSpec
from mad3pg.reproduce.runner import run_config
from mad3pg.robustness import evaluate_grid, settings, write
from mad3pg.training.config import TrainConfig
from mad3pg.training.executor import execute_runs

ROOT = Path(__file__).parents[1]
REPRODUCTION = ROOT / "results" / "reproduction" / "runs"
OUT = ROOT / "results" / "robustness"
GRAPHS = ("paper-n3", "paper-n5-a1")
STATIC = ("mad3pg", "maddpg", "ddpg", "ppo", *YARDSTICKS)
FAULT_TRAINED = ("mad3pg", "ppo")
TRAIN_FAILURE = 0.2
FAILURES = [0.0, 0.1, 0.2, 0.4]
RANGES = [0.5, 1.0]
EPISODES = 25_000


def fault_trained_runs(seeds: int) -> dict[Path, TrainConfig]:
    """Run folder -> config of the runs trained under failures: the reproduction's config of
    the same cell with ``link_failure`` set."""
    runs = {}
    for graph in GRAPHS:
        for algo in FAULT_TRAINED:
            for seed in range(seeds):
                spec = RunSpec(algo, graph, "private", seed)
                config = run_config(spec, EPISODES, None, "cpu")
                env = type(config.env).from_options(config.env, link_failure=TRAIN_FAILURE)
                name = f"{spec.name}__p{TRAIN_FAILURE:g}"
                runs[OUT / "runs" / name] = dataclasses.replace(config, env=env)
    return runs


def static_records(seeds: int) -> tuple[list[Path], list[str]]:
    """The reproduction's records of the static-trained policies, and the names missing."""
    found, missing = [], []
    for graph in GRAPHS:
        for algo in STATIC:
            for seed in range(1 if algo in YARDSTICKS else seeds):
                record = REPRODUCTION / RunSpec(algo, graph, "private", seed).name
                (found if (record / "eval.json").exists() else missing).append(record)
    return found, [p.name for p in missing]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=2, help="training runs at a time")
    parser.add_argument("--seeds", type=int, default=3, help="seeds per learning method")
    parser.add_argument("--eval-only", action="store_true", help="train nothing")
    args = parser.parse_args()

    trained = fault_trained_runs(args.seeds)
    if not args.eval_only:
        execute_runs(trained, jobs=args.jobs, threads=1)
    static, missing = static_records(args.seeds)
    faulty = [run for run in trained if (run / "eval.json").exists()]
    grid = settings(FAILURES, RANGES)
    rows = evaluate_grid(static + faulty, grid)
    paths = write(OUT, rows, grid, overwrite=True)  # a redraw of the study's own result
    if missing:
        note = (f"\nNot yet in the study (their reproduction records are missing): "
                f"{', '.join(missing)}.\n")  # fmt: skip
        atomic_write_text(paths[1], paths[1].read_text() + note)
    for path in paths:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
