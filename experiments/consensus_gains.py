"""Choose the consensus controller's gains K_p, K_d by a grid search on training starts.

    python experiments/consensus_gains.py [--episodes 500] [--seed 0] [--out FILE.md]

Every (K_p, K_d) pair is evaluated on the same ``episodes`` starts drawn from ``seed`` (training
starts: the runs' evaluation starts come from ``eval_seed`` = 1,000,000, so the chosen gains
are not fitted to them), on paper-n3 and the four N = 5 graphs with the default task. The
defaults of ``ConsensusConfig`` are the best pair on paper-n3.
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

import torch

from mad3pg.algorithms.consensus import grid_search
from mad3pg.env.tracking import TrackingConfig
from mad3pg.topology import resolve_topology

GAINS_P = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0)
GAINS_D = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
GRAPHS = ("paper-n3", "paper-n5-a1", "paper-n5-a2", "paper-n5-a3", "paper-n5-a4")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results/consensus_gains.md")
    args = parser.parse_args()
    torch.set_num_threads(1)
    lines = [
        "# Consensus controller gains (grid search on training starts)",
        "",
        f"`python experiments/consensus_gains.py --episodes {args.episodes} --seed {args.seed}`"
        f" on {platform.processor() or platform.machine()}, torch {torch.__version__}.",
        f"K_p in {list(GAINS_P)}, K_d in {list(GAINS_D)}; each pair on the same "
        f"{args.episodes} starts drawn from seed {args.seed}; default task (maneuvering "
        "target at 0.5, POSG reward). Tracking reward = mean private reward per agent and step.",
        "",
        "| graph | best K_p | best K_d | tracking reward | 2nd best (K_p, K_d): reward "
        "| worst pair: reward |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name in GRAPHS:
        results = grid_search(
            resolve_topology(name), TrackingConfig(), GAINS_P, GAINS_D, args.episodes, args.seed
        )
        best, second, worst = results[0], results[1], results[-1]
        lines.append(
            f"| {name} | {best['gain_p']} | {best['gain_d']} | {best['tracking_reward']:.5f} "
            f"| ({second['gain_p']}, {second['gain_d']}): {second['tracking_reward']:.5f} "
            f"| ({worst['gain_p']}, {worst['gain_d']}): {worst['tracking_reward']:.4f} |"
        )
        print(lines[-1])
    lines += [
        "",
        "`ConsensusConfig` defaults to the paper-n3 optimum, and the same gains serve every "
        "graph (the tables' yardstick row); the N = 5 rows show whether a graph would prefer "
        "others.",
        "",
    ]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
