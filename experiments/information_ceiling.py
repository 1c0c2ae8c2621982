"""What the law-to-MPC margin is made of: the target, the neighbours' actions, the horizon.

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
Two more measurements on the graphs up to N = ``SMALL`` (above, the MPC's plans are badly
conditioned and slow: grid-10x10's κ is 2581):

- the law with its neighbours' current actions (one message per link, ``MESSAGE_ROUNDS``
  rounds a step): u = clip(PD_i + c·Σ_j (α_ij / Σ_k α_ik) u_j, −1, 1), a fixed point found
  from u = clip(PD). A follower then moves with its neighbours instead of after them;
- the MPC itself at shorter horizons (``HORIZONS``): how far ahead it must look; and without
  the contact force in its model (``ContactBlindMPC``): what knowing the pushes between
  trackers is worth to it. For comparison, the law and the MPC in the env without contacts
  (another task).

Each law's (K_p, K_d, w or c) is chosen on ``TUNING_STARTS`` training starts (seed 0) over the
study's gain grid, and scored on the env's evaluation starts, as many as the graph's MPC
record has, beside the law and the MPC on the same starts. Neither is a policy eq. (8)
allows: they measure what it leaves out.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import platform
from pathlib import Path

import torch

from mad3pg.algorithms.consensus import ConsensusConfig, consensus_action, slot_sums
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
COUPLINGS = (0.0, 0.25, 0.5, 0.75, 1.0)  # c, the weight of the neighbours' actions; 0: the law
TUNING_STARTS = 200
MESSAGE_ROUNDS = 10  # at c ≤ 0.75 what is left after them is ≤ 0.75¹⁰ ≈ 6% of the first
HORIZONS = (5, 10, 15)  # beside the MPC record's H = 20 (H = 1 and 2 do as badly as 5)
SMALL = 20  # the communicating law and the horizons run up to this N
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
        slots = slot_sums(obs)  # [E, N, 4]
        pos, vel = self.env.pos, self.env.vel  # [E, N+1, 2], the target last
        n = obs.shape[1]
        to_target_p, to_target_v = pos[:, n:] - pos[:, :n], vel[:, n:] - vel[:, :n]
        position = slots[..., :2] + self.extra * to_target_p
        velocity = slots[..., 2:] + self.extra * to_target_v
        return (self.gain_p * position + self.gain_d * velocity).clamp(-1.0, 1.0)


class CommunicatingLaw:
    """The consensus law plus ``coupling`` × the α-weighted mean of the neighbours' actions
    at this step, from obs alone and a message per link."""

    def __init__(self, topology: Topology, gain_p: float, gain_d: float, coupling: float) -> None:
        self.gain_p, self.gain_d, self.coupling = gain_p, gain_d, coupling
        weights = torch.tensor(topology.A)
        self.mean = weights / weights.sum(dim=1, keepdim=True).clamp(min=1e-12)  # [N, N]

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        """obs [E, N, D] -> actions [E, N, 2]"""
        slots = slot_sums(obs)
        own = self.gain_p * slots[..., :2] + self.gain_d * slots[..., 2:]  # before the clip
        action = own.clamp(-1.0, 1.0)
        for _ in range(MESSAGE_ROUNDS if self.coupling else 0):
            action = (own + self.coupling * self.mean @ action).clamp(-1.0, 1.0)
        return action


class ContactBlindMPC(MPC):
    """The MPC with no contact force in its model: it plans as if the trackers passed
    through each other (the env still pushes them apart)."""

    def bind_env(self, env: TrackingEnv) -> None:
        super().bind_env(env)
        self.contacts = False


def tuned(topology: Topology, law: type, thirds: tuple[float, ...]) -> dict:
    """The best (K_p, K_d, third) of ``law`` on the tuning starts, with its training reward."""
    config, best = TrackingConfig(), None
    for gain_p, gain_d, third in itertools.product(GAINS_P, GAINS_D, thirds):
        policy = law(topology, gain_p, gain_d, third)
        reward = evaluate_policy(policy, topology, config, TUNING_STARTS, 0)["tracking_reward"]
        if best is None or reward > best["training_reward"]:
            best = {"gain_p": gain_p, "gain_d": gain_d, "third": third,
                    "training_reward": reward}  # fmt: skip
    return best


def roles(topology: Topology, result: dict) -> dict:
    """The mean tracking reward of the agents with a target link and of the others."""
    rewards = [a["tracking_reward"] for a in result["per_agent"]]
    linked = [r for r, b in zip(rewards, topology.B) if b > 0]
    others = [r for r, b in zip(rewards, topology.B) if b == 0]
    return {"linked": sum(linked) / len(linked), "others": sum(others) / max(1, len(others))}


def measure(graph: str) -> dict:
    """The laws on the MPC record's evaluation starts: reward, choice and reward by role."""
    topology, config = resolve_topology(graph), TrackingConfig()
    mpc = json.loads((RECORDS / f"{graph}__mpc__s0" / "eval.json").read_text())
    starts = mpc["episodes"]
    found = {"mpc": {"reward": mpc["tracking_reward"], "roles": roles(topology, mpc)}}
    gains = json.loads((RECORDS / f"{graph}__consensus-tuned__s0" / "gains.json").read_text())
    law = ConsensusConfig()
    policies = {name: (functools.partial(consensus_action, gain_p=p, gain_d=d), None)
                for name, p, d in (("law", law.gain_p, law.gain_d),
                                   ("tuned law", gains["gain_p"], gains["gain_d"]))}  # fmt: skip
    searches = {"informed law": (TargetInformedLaw, WEIGHTS)}
    if topology.num_agents <= SMALL:
        searches["communicating law"] = (CommunicatingLaw, COUPLINGS)
    for name, (kind, thirds) in searches.items():
        choice = tuned(topology, kind, thirds)
        policy = kind(topology, choice["gain_p"], choice["gain_d"], choice["third"])
        policies[name] = (policy, choice)
    for name, (policy, choice) in policies.items():
        result = evaluate_policy(policy, topology, config, starts, EVAL_SEED)
        found[name] = {"reward": result["tracking_reward"], "roles": roles(topology, result),
                       "choice": choice}  # fmt: skip
    variants, untouched = {}, {}
    if topology.num_agents <= SMALL:
        planners = {f"H = {h}": MPC(topology, MPCConfig(horizon=h)) for h in HORIZONS}
        planners["no contact model"] = ContactBlindMPC(topology)
        free = TrackingConfig(contacts=False)  # another task: the trackers pass through
        compared = {"law": policies["law"][0], "mpc": MPC(topology).act}
        variants = {name: evaluate_policy(planner.act, topology, config, starts, EVAL_SEED)
                    ["tracking_reward"] for name, planner in planners.items()}  # fmt: skip
        untouched = {name: evaluate_policy(policy, topology, free, starts, EVAL_SEED)
                     ["tracking_reward"] for name, policy in compared.items()}  # fmt: skip
    return {"graph": graph, "starts": starts, "laws": found, "mpc_variants": variants,
            "without_contacts": untouched}  # fmt: skip


def share(result: dict, reward: float) -> float:
    """(R − R_law) / (R_MPC − R_law) on the same starts."""
    law, mpc = result["laws"]["law"]["reward"], result["laws"]["mpc"]["reward"]
    return (reward - law) / (mpc - law)


SEARCHED = ("informed law", "communicating law")  # a third number beside the two gains


def report(results: list[dict]) -> str:
    return "\n".join([*main_table(results), *role_table(results), *planner_table(results),
                      *contact_free_table(results)]) + "\n"  # fmt: skip


def main_table(results: list[dict]) -> list[str]:
    lines = [
        "# What the law-to-MPC margin is made of: the target, the neighbours' actions, the horizon",
        "",
        "`python experiments/information_ceiling.py`. POSG tracking reward on the env's evaluation "
        "starts (as many as the graph's MPC record in `results/learning_at_scale/runs/` has: 1000, "
        "200 from N = 50), every law recomputed on them; share: (R − R_law) / (R_MPC − R_law). "
        "The informed law gives each agent without a target link one of weight w, read from the "
        "true state; the communicating law adds c × the α-weighted mean of the neighbours' "
        f"actions at the same step ({MESSAGE_ROUNDS} rounds of messages), up to N = {SMALL}. "
        f"(K_p, K_d, w or c) chosen on {TUNING_STARTS} training starts over K_p ∈ {GAINS_P}, "
        f"K_d ∈ {GAINS_D}, w ∈ {WEIGHTS}, c ∈ {COUPLINGS}. Machine: {platform.machine()}, "
        f"torch {torch.__version__}.",
        "",
        "| graph | starts | law | MPC | tuned law (share) | informed law (share) | (K_p, K_d, w) "
        "| communicating law (share) | (K_p, K_d, c) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        laws = r["laws"]
        cells = [r["graph"], str(r["starts"]), f"{laws['law']['reward']:.5f}",
                 f"{laws['mpc']['reward']:.5f}"]  # fmt: skip
        for name in ("tuned law", *SEARCHED):
            if name not in laws:
                cells += ["–", "–"] if name in SEARCHED else ["–"]
                continue
            reward = laws[name]["reward"]
            cells.append(f"{reward:.5f} ({share(r, reward):.2f})")
            if name in SEARCHED:
                c = laws[name]["choice"]
                cells.append(f"({c['gain_p']}, {c['gain_d']}, {c['third']})")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def role_table(results: list[dict]) -> list[str]:
    names = ("informed law", "communicating law", "mpc")
    lines = [
        "",
        "By role: the mean tracking reward of the agents with a target link and of the others, "
        "÷ the law's for the same agents (below 1 is better):",
        "",
        "| graph | law: linked | law: others | "
        + " | ".join(f"{n.replace('mpc', 'MPC')}: {k}" for n in names for k in ("linked", "others"))
        + " |",
        "| --- | --- | --- |" + " --- |" * (2 * len(names)),
    ]
    for r in results:
        law = r["laws"]["law"]["roles"]
        cells = [f"{law['linked']:.5f}", f"{law['others']:.5f}"]
        for name in names:
            role = r["laws"].get(name, {}).get("roles")
            cells += ["–"] * 2 if role is None else [
                f"{role[k]:.5f} ({role[k] / law[k]:.2f})" for k in ("linked", "others")
            ]  # fmt: skip
        lines.append(f"| {r['graph']} | " + " | ".join(cells) + " |")
    return lines


def planner_table(results: list[dict]) -> list[str]:
    variants = (*(f"H = {h}" for h in HORIZONS), "no contact model")
    lines = [
        "",
        "The MPC at shorter horizons H, and at H = 20 with no contact force in its model (its "
        f"share of the margin of the record's MPC: H = 20 with it), up to N = {SMALL}:",
        "",
        "| graph | " + " | ".join(variants) + " | H = 20 |",
        "| --- |" + " --- |" * (len(variants) + 1),
    ]
    for r in results:
        if r["mpc_variants"]:
            cells = [f"{r['mpc_variants'][v]:.5f} ({share(r, r['mpc_variants'][v]):.2f})"
                     for v in variants]  # fmt: skip
            mpc = r["laws"]["mpc"]["reward"]
            lines.append(f"| {r['graph']} | " + " | ".join(cells) + f" | {mpc:.5f} (1) |")
    return lines


def contact_free_table(results: list[dict]) -> list[str]:
    lines = [
        "",
        "Another task, for comparison: the env without contacts (`contacts=False`, the trackers "
        "pass through each other), the law and the MPC (H = 20) on the same starts:",
        "",
        "| graph | law | MPC | MPC ÷ law | with contacts: MPC ÷ law |",
        "| --- | --- | --- | --- | --- |",
    ]
    for r in results:
        if r["without_contacts"]:
            law, mpc = r["without_contacts"]["law"], r["without_contacts"]["mpc"]
            ratio = r["laws"]["mpc"]["reward"] / r["laws"]["law"]["reward"]
            lines.append(
                f"| {r['graph']} | {law:.5f} | {mpc:.5f} | {mpc / law:.2f} | {ratio:.2f} |"
            )
    return lines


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
