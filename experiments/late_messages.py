"""Does a message channel one step late keep what the same-step one buys?

    python experiments/late_messages.py [--graphs G ...] [--out FILE.md]

``information_ceiling.py`` found that the law plus c × the α-weighted mean of the neighbours'
actions *at the same step* takes 8-29% of the law-to-MPC margin on the directed graphs (10%
past the law on chain-20). That needs ``MESSAGE_ROUNDS`` rounds of messages within a step. A
channel a learner could use sends one message per link and step, read at the next: here the
neighbours' actions of the step before,

    u_i(t) = clip(PD_i(t) + c·Σ_j (α_ij / Σ_k α_ik) u_j(t − 1), −1, 1),   u(−1) = 0,

(K_p, K_d, c) chosen on the same training starts and grid as the same-step law, and scored on
the same evaluation starts. Both laws read what eq. (8) does not carry, so neither is a
policy of the paper's model; the difference between them is what a step of delay costs.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))  # the sibling script, run or loaded by tests
import information_ceiling as ceiling  # noqa: E402

from mad3pg.algorithms.consensus import slot_sums  # noqa: E402
from mad3pg.env.tracking import TrackingConfig, TrackingEnv  # noqa: E402
from mad3pg.evaluation import evaluate_policy  # noqa: E402
from mad3pg.topology import resolve_topology  # noqa: E402

ROOT = Path(__file__).parents[1]
GRAPHS = ("paper-n3", "paper-n5-a1", "tree-10", "chain-20", "grid-4x5")  # ceiling.SMALL
SAME_STEP = ROOT / "results" / "information_ceiling.json"


class LateMessageLaw(ceiling.CommunicatingLaw):
    """The consensus law plus ``coupling`` × the α-weighted mean of the neighbours' actions
    of the step before (none at the first step), the same-step law's gains and mean read one
    step late. It keeps the last actions, so it is bound to each env it acts in
    (``bind_env``, which forgets them)."""

    previous: torch.Tensor | None = None  # u(t − 1)

    def bind_env(self, env: TrackingEnv) -> None:
        self.previous = None

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        """obs [E, N, D] -> actions [E, N, 2]"""
        slots = slot_sums(obs)
        action = self.gain_p * slots[..., :2] + self.gain_d * slots[..., 2:]
        if self.previous is not None:
            action = action + self.coupling * self.mean @ self.previous
        self.previous = action.clamp(-1.0, 1.0)
        return self.previous


class PredictedMessageLaw(LateMessageLaw):
    """The late law whose message is a neighbour's guess at its action of this step, the
    linear extrapolation 2·u_j(t − 1) − u_j(t − 2) of its last two (u_j(t − 1) at the second
    step): one message per link and step still, sent one step ahead."""

    before: torch.Tensor | None = None  # u(t − 2)

    def bind_env(self, env: TrackingEnv) -> None:
        super().bind_env(env)
        self.before = None

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        last = self.previous
        if last is not None and self.before is not None:
            self.previous = 2 * last - self.before  # the message, not the action kept
        action = super().__call__(obs)
        self.before = last
        return action


LATE_LAWS = {"late": LateMessageLaw, "predicted": PredictedMessageLaw}


def measure(graph: str, same_step: dict) -> dict:
    """The late laws on the same-step record's starts, beside that record's laws and MPC."""
    topology = resolve_topology(graph)
    laws = same_step["laws"]
    found = {"graph": graph, "starts": same_step["starts"], "law": laws["law"]["reward"],
             "mpc": laws["mpc"]["reward"], "same_step": laws["communicating law"]}  # fmt: skip
    for name, kind in LATE_LAWS.items():
        choice = ceiling.tuned(topology, kind, ceiling.COUPLINGS)
        law = kind(topology, choice["gain_p"], choice["gain_d"], choice["third"])
        result = evaluate_policy(law, topology, TrackingConfig(), same_step["starts"],
                                 ceiling.EVAL_SEED)  # fmt: skip
        found[name] = {"reward": result["tracking_reward"], "choice": choice}
    return found


def share(result: dict, reward: float) -> float:
    """(R − R_law) / (R_MPC − R_law) on the same starts."""
    return (reward - result["law"]) / (result["mpc"] - result["law"])


def report(results: list[dict]) -> str:
    lines = [
        "# A message channel one step late",
        "",
        "`python experiments/late_messages.py`. POSG tracking reward on the evaluation starts "
        "of `results/information_ceiling.json` (its law, MPC and same-step communicating law, "
        f"{ceiling.MESSAGE_ROUNDS} rounds of messages a step); the late law adds c × the "
        "α-weighted mean of the neighbours' actions of the step before (one message per link "
        "and step); the predicted law sends instead each neighbour's linear extrapolation of "
        "its last two actions, 2·u_j(t − 1) − u_j(t − 2). (K_p, K_d, c) chosen on "
        f"{ceiling.TUNING_STARTS} training starts over "
        f"K_p ∈ {ceiling.GAINS_P}, K_d ∈ {ceiling.GAINS_D}, c ∈ {ceiling.COUPLINGS}. "
        "÷ law: below 1 is better; share: (R − R_law) / (R_MPC − R_law). Machine: "
        f"{platform.machine()}, torch {torch.__version__}.",
        "",
        "| graph | starts | law | MPC | same step (÷ law, share) | (K_p, K_d, c) "
        "| one step late (÷ law, share) | (K_p, K_d, c) "
        "| predicted, one step ahead (÷ law, share) | (K_p, K_d, c) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        cells = [r["graph"], str(r["starts"]), f"{r['law']:.5f}", f"{r['mpc']:.5f}"]
        for found in (r["same_step"], *(r[name] for name in LATE_LAWS)):
            reward, c = found["reward"], found["choice"]
            cells.append(f"{reward:.5f} ({reward / r['law']:.3f}, {share(r, reward):.2f})")
            cells.append(f"({c['gain_p']}, {c['gain_d']}, {c['third']})")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--graphs", nargs="+", default=list(GRAPHS), choices=GRAPHS)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "late_messages.md")
    args = parser.parse_args()
    if args.out.exists():
        raise SystemExit(f"{args.out} exists: move it away or name another --out")
    records = {r["graph"]: r for r in json.loads(SAME_STEP.read_text())}
    torch.set_num_threads(1)
    results = []
    for graph in args.graphs:
        results.append(measure(graph, records[graph]))
        print(json.dumps(results[-1]), flush=True)
    args.out.write_text(report(results))
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
