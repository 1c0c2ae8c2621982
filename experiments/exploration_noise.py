"""Why residual PPO moves away from the tuned law on grid-5x10: its policy under noise.

    python experiments/exploration_noise.py [--out results/exploration_noise.md]

Residual PPO started at the law retuned for grid-5x10 (``learning_at_scale.py``,
``residual-ppo-tuned-law``) ends worse than it started: −0.0233 against the tuned law's
−0.0219, its formation trailing the target (final distance 1.8 against 1.1). PPO learns
under its own exploration noise, every agent's action plus N(0, σ²), σ = exp(log σ) ≈ 0.27-0.29
at the end. This evaluates the laws and the committed residual PPO policies with that noise
on every agent's action and without it, per role (agent 0, the only one linked to the target,
and the 49 others), on ``STARTS`` held-out starts (seed 0, none of the evaluation starts).
If the learned policy beats the law where it was trained (with noise) and loses without it,
then PPO optimised the noisy game, not the deterministic policy it is scored on.
"""

from __future__ import annotations

import argparse
import json
import platform
from collections.abc import Callable
from pathlib import Path

import torch

from mad3pg.algorithms.consensus import ConsensusConfig, consensus_action
from mad3pg.env.tracking import TrackingConfig
from mad3pg.evaluation import evaluate_policy
from mad3pg.reproduce.aggregate import mean_ci
from mad3pg.topology import resolve_topology
from mad3pg.training.policy import load_policy

ROOT = Path(__file__).parents[1]
RECORDS = ROOT / "results" / "learning_at_scale" / "runs"
GRAPH = "grid-5x10"
STARTS = 200
SIGMAS = (0.0, 0.2, 0.28)  # none; residual PPO's σ at the start; about its σ at the end
NOISE_SEED = 1
TUNED = "consensus law, tuned for grid-5x10"
RUNS = {"residual PPO from the tuned law": "grid-5x10__residual-ppo-tuned-law__s0",
        "residual PPO from the law": "grid-5x10__residual-ppo__s0"}  # fmt: skip


def with_noise(policy: Callable, sigma: float) -> Callable:
    """The policy with N(0, σ²) added to every agent's action (the env clips)."""
    generator = torch.Generator().manual_seed(NOISE_SEED)

    def act(obs: torch.Tensor) -> torch.Tensor:
        action = policy(obs)
        return action + sigma * torch.randn(action.shape, generator=generator)

    return act


def policies() -> dict[str, Callable]:
    gains = json.loads((RECORDS / f"{GRAPH}__consensus-tuned__s0" / "gains.json").read_text())
    law = ConsensusConfig()
    found = {  # the tuned law first: the others are compared with it
        TUNED: lambda obs: consensus_action(obs, gains["gain_p"], gains["gain_d"]),
        "consensus law": lambda obs: consensus_action(obs, law.gain_p, law.gain_d),
    }
    return found | {name: load_policy(RECORDS / run) for name, run in RUNS.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "exploration_noise.md")
    args = parser.parse_args()
    torch.set_num_threads(1)
    graph = resolve_topology(GRAPH)
    lines = [
        "# Residual PPO on grid-5x10 with and without exploration noise",
        "",
        f"`python experiments/exploration_noise.py`; {STARTS} held-out starts (seed 0), N(0, σ²) "
        f"on every agent's action (noise seed {NOISE_SEED}); mean private reward per agent and "
        f"step; the leader is agent 0, the only one with a target link. Machine: "
        f"{platform.machine()}, torch {torch.__version__}.",
        "",
        "| σ | policy | tracking reward | leader | the 49 others | final distance "
        "| − the tuned law's (paired, 95% CI) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    evaluated = policies()
    for sigma in SIGMAS:
        for name, policy in evaluated.items():
            result = evaluate_policy(with_noise(policy, sigma), graph, TrackingConfig(), STARTS, 0)
            agents = [a["tracking_reward"] for a in result["per_agent"]]
            followers = sum(agents[1:]) / len(agents[1:])
            if name == TUNED:
                tuned = result["episode_rewards"]
            # the same starts and, the shapes being equal, the same noise: paired differences
            paired = mean_ci(a - b for a, b in zip(result["episode_rewards"], tuned))
            difference = "–" if name == TUNED else paired.format(5)
            lines.append(
                f"| {sigma} | {name} | {result['tracking_reward']:.5f} | {agents[0]:.4f} | "
                f"{followers:.5f} | {result['final_distance_mean']:.2f} | {difference} |"
            )
            print(lines[-1], flush=True)
    args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
