"""Tiny runs of every method whose files must not change under a refactor ("a move, not a
rewrite"): run it on two commits, on one machine, and compare.

    python experiments/bit_identity.py run OUT        # the tiny runs of this checkout -> OUT
    python experiments/bit_identity.py compare A B    # exit 1 if any file differs

For a commit other than the checked-out one, run it from a worktree of that commit with
``PYTHONPATH=WORKTREE/src``. Seeds reproduce per machine (CPU type, torch build), so A and B
must come from the same machine. Compared: ``eval.json``, ``metrics.csv`` and ``losses.csv``
of each run, apart from their wall-clock fields. About a minute on 2 cores.
"""

from __future__ import annotations

import csv
import io
import json
import sys
from pathlib import Path

# small enough for a minute, large enough that every learner updates several times
RUN = {"episodes": 40, "num_envs": 10, "eval_every": 20, "eval_episodes": 10,
       "final_eval_episodes": 20, "checkpoint_every": 20, "snapshot_every": 20}  # fmt: skip
OFF_POLICY = {"batch_size": 64, "learning_starts": 500, "update_every": 50}
RUNS = {
    "mad3pg": {"algo": "mad3pg", **OFF_POLICY},
    "maddpg": {"algo": "maddpg", **OFF_POLICY},
    "ddpg": {"algo": "ddpg", **OFF_POLICY},
    "ppo": {"algo": "ppo", "minibatches": 2, "epochs": 2},
    "dqn": {"algo": "dqn", **OFF_POLICY},
    "consensus": {"algo": "consensus"},
    "mad3pg-td3": {
        "algo": "mad3pg",
        **OFF_POLICY,
        "twin_critics": True,
        "target_noise": 0.2,
        "policy_delay": 2,
        "n_step": 3,
    },  # fmt: skip
    "mad3pg-link-failure": {"algo": "mad3pg", **OFF_POLICY, "link_failure": 0.3},
    "mad3pg-tuned-five": {
        "algo": "mad3pg",
        "topology": "paper-n5-a2",
        **OFF_POLICY,
        "critic_layer_norm": True,
        "random_start": True,
        "critic_warmup": 3,
    },  # fmt: skip
}
FILES = ("eval.json", "metrics.csv", "losses.csv")
WALL = ("wall_seconds",)


def run_all(out: Path) -> None:
    import torch

    from mad3pg.training import train
    from mad3pg.training.config import config_from_options

    torch.set_num_threads(1)
    for name, options in RUNS.items():
        config = config_from_options({**RUN, **options})
        train(config, out / name, progress=False)
        print(name, json.loads((out / name / "eval.json").read_text())["tracking_reward"])


def _without_wall(path: Path) -> object:
    if path.suffix == ".json":
        return {k: v for k, v in json.loads(path.read_text()).items() if k not in WALL}
    rows = list(csv.reader(io.StringIO(path.read_text())))
    keep = [i for i, column in enumerate(rows[0]) if column not in WALL]
    return [[row[i] for i in keep] for row in rows]


def compare(a: Path, b: Path) -> int:
    differing = [
        f"{name}/{file}"
        for name in RUNS
        for file in FILES
        if _without_wall(a / name / file) != _without_wall(b / name / file)
    ]
    for item in differing:
        print("differs:", item)
    print(f"{len(RUNS) * len(FILES) - len(differing)} of {len(RUNS) * len(FILES)} files identical")
    return 1 if differing else 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "run":
        run_all(Path(sys.argv[2]))
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        sys.exit(compare(Path(sys.argv[2]), Path(sys.argv[3])))
    else:
        sys.exit(__doc__)
