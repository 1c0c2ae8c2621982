"""How much of the law-to-MPC margin is information: the law with a target link for everyone.

    python experiments/information_ceiling.py [--graphs G ...] [--out FILE.md]

On the directed graphs (paper-n3, A1, tree-10, chain-20) no local policy we have found,
learned or linear (``linear_laws.py``), gets more than 4% past the consensus law, while the
full-information MPC is 13-34% past it. The MPC differs from a local law in two ways: it sees
the target from every agent, and it plans (H steps ahead, the target at constant velocity,
every tracker's action jointly). This separates the two: the same law, each agent that has no
target link given one of weight w, read from the env's true state,

    u_i = clip(K_p·[Σ_j α_ij (p_j − p_i) + β'_i (p_T − p_i)]
               + K_d·[Σ_j α_ij (v_j − v_i) + β'_i (v_T − v_i)], −1, 1),   β'_i = β_i or w,

acting in the env of the graph itself (its A and B, so the reward, eq. (9), is unchanged).
And the MPC itself at shorter horizons (``HORIZONS``, on the graphs up to N = 20): how far
ahead it must look to take its margin.
(K_p, K_d, w) are chosen on ``TUNING_STARTS`` training starts (seed 0) over the study's gain
grid, and the law is scored on the env's evaluation starts, as many as the graph's MPC record
has, beside the law and the MPC on the same starts. Its share of the margin is what seeing
the target alone buys; the rest needs planning. It is not a distributed policy: it is a
measurement of what eq. (8) leaves out.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import platform
from pathlib import Path

import torch

from mad3pg.algorithms.consensus import ConsensusConfig, consensus_action
from mad3pg.algorithms.mpc import MPC, MPCConfig
from mad3pg.env.tracking import TrackingConfig, TrackingEnv
from mad3pg.evaluation import evaluate_policy
from mad3pg.topology import Topology, resolve_topology
from mad3pg.training.config import TrainConfig

ROOT = Path(__file__).parents[1]
RECORDS = ROOT / "results" / "learning_at_scale" / "runs"  # the MPC's and the laws' records
GRAPHS = ("paper-n3", "paper-n5-a1", "tree-10", "chain-20", "grid-4x5", "grid-5x10",
          "geometric-50", "grid-10x10", "geometric-100")  # fmt: skip
GAINS_P = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)  # the study's tuning grid (``tuned_gains``)
GAINS_D = (0.0, 0.125, 0.25, 0.5, 1.0, 2.0)
WEIGHTS = (0.0, 0.1, 0.25, 0.5, 1.0)  # w, the target link of each agent without one; 0: the law
TUNING_STARTS = 200
HORIZONS = (5, 10, 15)  # beside the MPC record's H = 20 (H = 1 and 2 do as badly as 5)
HORIZON_MAX_AGENTS = 20  # above, the plans are badly conditioned and slow (grid-10x10: κ 2581)
EVAL_SEED = TrainConfig().eval_seed


class TargetInformedLaw:
    """The consensus law with a target link of weight ``weight`` for every agent that has
    none, the target read from the bound env's state (a ``StateReader``)."""

    def __init__(self, topology: Topology, gain_p: float, gain_d: float, weight: float) -> None:
        self.gain_p, self.gain_d = gain_p, gain_d
        unlinked = torch.tensor([0.0 if b > 0 else 1.0 for b in topology.B])
        self.extra = (weight * unlinked)[None, :, None]  # [1, N, 1]: β'_i − β_i
        self.env: TrackingEnv | None = None

    def bind_env(self, env: TrackingEnv) -> None:
        self.env = env

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        """obs [E, N, D] -> actions [E, N, 2]"""
        if self.env is None or self.env.num_envs != obs.shape[0]:
            raise RuntimeError("the informed law reads the target from the env it acts in: "
                               "call bind_policy(law, env) first")  # fmt: skip
        slots = obs[..., 4:].unflatten(-1, (-1, 4)).sum(dim=-2)  # the law's sums, [E, N, 4]
        pos, vel = self.env.pos, self.env.vel  # [E, N+1, 2], the target last
        n = obs.shape[1]
        to_target_p, to_target_v = pos[:, n:] - pos[:, :n], vel[:, n:] - vel[:, :n]
        position = slots[..., :2] + self.extra * to_target_p
        velocity = slots[..., 2:] + self.extra * to_target_v
        return (self.gain_p * position + self.gain_d * velocity).clamp(-1.0, 1.0)


def tuned(topology: Topology) -> dict:
    """The best (K_p, K_d, w) on the tuning starts, and its training-start reward."""
    config, best = TrackingConfig(), None
    for gain_p, gain_d, weight in itertools.product(GAINS_P, GAINS_D, WEIGHTS):
        law = TargetInformedLaw(topology, gain_p, gain_d, weight)
        reward = evaluate_policy(law, topology, config, TUNING_STARTS, 0)["tracking_reward"]
        if best is None or reward > best["training_reward"]:
            best = {"gain_p": gain_p, "gain_d": gain_d, "weight": weight,
                    "training_reward": reward}  # fmt: skip
    return best


def roles(topology: Topology, result: dict) -> dict:
    """The mean tracking reward of the agents with a target link and of the others."""
    rewards = [a["tracking_reward"] for a in result["per_agent"]]
    linked = [r for r, b in zip(rewards, topology.B) if b > 0]
    others = [r for r, b in zip(rewards, topology.B) if b == 0]
    return {"linked": sum(linked) / len(linked), "others": sum(others) / max(1, len(others))}


def measure(graph: str) -> dict:
    """The informed law, the law and the tuned law on the MPC record's evaluation starts."""
    topology, config = resolve_topology(graph), TrackingConfig()
    mpc_result = json.loads((RECORDS / f"{graph}__mpc__s0" / "eval.json").read_text())
    mpc, starts = mpc_result["tracking_reward"], mpc_result["episodes"]
    by_role = {"mpc": roles(topology, mpc_result)}
    gains = json.loads((RECORDS / f"{graph}__consensus-tuned__s0" / "gains.json").read_text())
    choice = tuned(topology)
    law, laws = ConsensusConfig(), {}
    pairs = {"law": (law.gain_p, law.gain_d), "tuned law": (gains["gain_p"], gains["gain_d"])}
    for name, (gain_p, gain_d) in pairs.items():
        policy = functools.partial(consensus_action, gain_p=gain_p, gain_d=gain_d)
        result = evaluate_policy(policy, topology, config, starts, EVAL_SEED)
        laws[name], by_role[name] = result["tracking_reward"], roles(topology, result)
    informed = TargetInformedLaw(topology, choice["gain_p"], choice["gain_d"], choice["weight"])
    result = evaluate_policy(informed, topology, config, starts, EVAL_SEED)
    reward, by_role["informed law"] = result["tracking_reward"], roles(topology, result)
    horizons = {}
    if topology.num_agents <= HORIZON_MAX_AGENTS:
        for horizon in HORIZONS:
            planner = MPC(topology, MPCConfig(horizon=horizon)).act
            result = evaluate_policy(planner, topology, config, starts, EVAL_SEED)
            horizons[str(horizon)] = result["tracking_reward"]
    return {"graph": graph, "starts": starts, "mpc": mpc, **laws, "informed law": reward,
            "choice": choice, "mpc_horizons": horizons, "roles": by_role}  # fmt: skip


def share(result: dict, reward: float) -> float:
    """(R − R_law) / (R_MPC − R_law) on the same starts."""
    return (reward - result["law"]) / (result["mpc"] - result["law"])


def report(results: list[dict]) -> str:
    lines = [
        "# The law with a target link for every agent: how much of the MPC margin is information",
        "",
        "`python experiments/information_ceiling.py`. POSG tracking reward on the env's evaluation "
        "starts (as many as the graph's MPC record in `results/learning_at_scale/runs/` has: 1000, "
        "200 from N = 50), the law, the tuned law and the informed law recomputed on them; share: "
        "(R − R_law) / (R_MPC − R_law). The informed law gives each agent without a target link "
        f"one of weight w, read from the true state; (K_p, K_d, w) chosen on {TUNING_STARTS} "
        f"training starts over K_p ∈ {GAINS_P}, K_d ∈ {GAINS_D}, w ∈ {WEIGHTS}. Machine: "
        f"{platform.machine()}, torch {torch.__version__}.",
        "",
        "| graph | starts | law | tuned law | informed law | (K_p, K_d, w) | MPC "
        "| share: tuned law | share: informed law |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        c = r["choice"]
        lines.append(
            f"| {r['graph']} | {r['starts']} | {r['law']:.5f} | {r['tuned law']:.5f} | "
            f"{r['informed law']:.5f} | ({c['gain_p']}, {c['gain_d']}, {c['weight']}) | "
            f"{r['mpc']:.5f} | {share(r, r['tuned law']):.2f} | "
            f"{share(r, r['informed law']):.2f} |"
        )
    lines += [
        "",
        "By role: the mean tracking reward of the agents with a target link and of the others "
        "(÷ the law's for the same agents; below 1 is better):",
        "",
        "| graph | law: linked | law: others | informed law: linked | informed law: others "
        "| MPC: linked | MPC: others |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        law = r["roles"]["law"]
        cells = [f"{law['linked']:.5f}", f"{law['others']:.5f}"]
        for name in ("informed law", "mpc"):
            role = r["roles"][name]
            cells += [f"{role[k]:.5f} ({role[k] / law[k]:.2f})" for k in ("linked", "others")]
        lines.append(f"| {r['graph']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"The MPC at shorter horizons H (its share of its own margin at H = 20, the record's), "
        f"on the graphs up to N = {HORIZON_MAX_AGENTS}:",
        "",
        "| graph | " + " | ".join(f"H = {h}" for h in HORIZONS) + " | H = 20 |",
        "| --- |" + " --- |" * (len(HORIZONS) + 1),
    ]
    for r in results:
        if r["mpc_horizons"]:
            cells = [f"{v:.5f} ({share(r, v):.2f})" for v in r["mpc_horizons"].values()]
            lines.append(f"| {r['graph']} | " + " | ".join(cells) + f" | {r['mpc']:.5f} (1) |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--graphs", nargs="+", default=list(GRAPHS), choices=GRAPHS)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "information_ceiling.md")
    args = parser.parse_args()
    if args.out.exists():
        raise SystemExit(f"{args.out} exists: move it away or name another --out")
    torch.set_num_threads(1)
    results = []
    for graph in args.graphs:
        results.append(measure(graph))
        print(json.dumps(results[-1]), flush=True)
    args.out.write_text(report(results))
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
