"""Whole default runs of shared-parameter MAD3PG (issue 29's run-time goals), and why.

Issue 29 asks, on the 2-core CPU, that a default shared-MAD3PG run (``--share-params``,
25,000 episodes) take ≤ 90 s on ``paper-n3`` (the per-agent run about 183 s) and ≤ 15
minutes on ``grid-10x10``. This times those whole ``train`` calls (env, acting, replay,
updates, evaluations, checkpoints, the final 1000-episode evaluation), each in a fresh
process, with the per-agent MAD3PG run on ``paper-n3`` measured in the same invocation as
the baseline. It also counts one update's FLOPs (``torch.utils.flop_counter``) for both
learners at N = 3, 20 and 100: the cause of what the clocks show.

    python benchmarks/shared_runs.py                       # ~45 minutes (AMD EPYC)
    python benchmarks/shared_runs.py --grid-episodes 5000  # grid-10x10 shortened (scaled)
    python benchmarks/shared_runs.py --quick               # smoke run (seconds)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from env_throughput import machine  # noqa: E402
from scaling import NUM_ENVS, fill_replay, learner_spec, shared_learner  # noqa: E402
from train_throughput import isolated  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "shared_runs.md"
PAPER_EPISODES = 25_000
GOALS_S = {"paper-n3": 90.0, "grid-10x10": 900.0}  # the issue's, for the shared run
FLOP_GRAPHS = ("paper-n3", "grid-4x5", "grid-10x10")


def update_flops(graph: str) -> dict:
    """FLOPs of one update of the per-agent MAD3PG (1024 joint transitions, every agent) and
    of the shared one (1024 agent-transitions), on a replay of real env states."""
    from torch.utils.flop_counter import FlopCounterMode

    from mad3pg.algorithms.ddpg_family import DDPGConfig, DDPGFamily
    from mad3pg.buffers import ReplayBuffer
    from mad3pg.env.tracking import TrackingEnv

    env = TrackingEnv(graph, num_envs=NUM_ENVS)
    n = env.num_agents
    buffer = ReplayBuffer(20 * NUM_ENVS, n, (n + 1, 4), decode=env.observe_states)
    generator = torch.Generator().manual_seed(1)
    fill_replay(env, buffer, generator, steps=20)
    config = DDPGConfig()
    per_agent = DDPGFamily.from_spec(learner_spec(env), config,
                                     generator=torch.Generator().manual_seed(0))  # fmt: skip
    result = {"graph": graph, "n": n}
    batches = {"per_agent": (per_agent, config.replay.batch_size), "shared": shared_learner(env)}
    for name, (learner, joint) in batches.items():
        batch = buffer.sample(joint, generator)
        with FlopCounterMode(display=False) as counter:
            learner.update(batch)
        result[name] = {"joint_batch": joint, "gflop": counter.get_total_flops() / 1e9}
    return result


def met_text(seconds: float, goal: float | None, scaled: bool) -> str:
    """Whether a run's 25,000-episode time meets its goal; a scaled time is an upper bound,
    so over the goal it settles nothing."""
    if goal is None:
        return "–"
    return "yes" if seconds <= goal else "unknown (an upper bound)" if scaled else "no"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=PAPER_EPISODES, help="paper-n3 runs")
    parser.add_argument("--grid-episodes", type=int, default=PAPER_EPISODES,
                        help="the grid-10x10 run; under 25,000 scaled up to it")  # fmt: skip
    parser.add_argument("--quick", action="store_true", help="tiny budgets, a smoke run")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    small = {}
    if args.quick:
        args.episodes = args.grid_episodes = 20
        small = dict(batch_size=64, learning_starts=500, buffer_size=5000, num_envs=10,
                     final_eval_episodes=10, eval_every=0)  # fmt: skip
    measured_on = machine()  # before the FLOP counts' one thread
    torch.set_num_threads(1)  # the FLOP counts do not depend on it

    runs = []
    cells = (("per-agent", "paper-n3", args.episodes, False),
             ("shared", "paper-n3", args.episodes, True),
             ("shared", "grid-10x10", args.grid_episodes, True))  # fmt: skip
    for label, graph, episodes, shared in cells:
        options = dict(algo="mad3pg", topology=graph, episodes=episodes, **small)
        result = isolated("ours", {**options, **({"share_params": True} if shared else {})})
        full = result["wall"] * PAPER_EPISODES / episodes
        runs.append((label, graph, episodes, result, full))
        print(f"{label} {graph}: {result['wall']:.1f} s", flush=True)
    flops = [update_flops(graph) for graph in FLOP_GRAPHS[: 1 if args.quick else None]]

    per_agent_wall = runs[0][3]["wall"]
    lines = [
        "# Whole default shared-MAD3PG runs (issue 29's run-time goals)",
        "",
        f"Machine: {measured_on}. Produced by `python benchmarks/shared_runs.py`; each run a "
        "whole `train` call with the defaults (E = 250, the default threads) in a fresh "
        "process, the per-agent run measured in the same invocation; nothing else running.",
        "",
        "| learner | graph | episodes | wall s | 25,000 episodes s | ÷ per-agent "
        "| goal | met | eval tracking reward |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for label, graph, episodes, r, full in runs:
        goal = GOALS_S.get(graph) if label == "shared" else None
        scaled = "" if episodes == PAPER_EPISODES else " (scaled)"
        ratio = f"{r['wall'] / per_agent_wall:.2f}×" if graph == "paper-n3" else "–"
        lines.append(
            f"| {label} | {graph} | {episodes:,} | {r['wall']:.1f} | {full:,.0f}{scaled} | "
            f"{ratio} | {f'≤ {goal:,.0f} s' if goal else '–'} | "
            f"{met_text(full, goal, bool(scaled))} | "
            f"{r['tracking_reward']:.4f} |"
        )
    lines += [
        "",
        "(scaled): wall × 25,000 / episodes, which multiplies the fixed costs too (the final "
        "1000-episode evaluation, the episodes before the first update): an upper bound.",
        "",
        "## One update's FLOPs",
        "",
        "`torch.utils.flop_counter.FlopCounterMode` over one update (critic and actor steps, "
        "targets), on a replay of real env states. Per-agent: 1024 joint transitions, every "
        "agent's networks in one batched product; shared: 1024 agent-transitions (1024 / N "
        "joint ones), each agent's observation read by the set encoders.",
        "",
        "| graph | N | per-agent GFLOP | shared GFLOP | shared ÷ per-agent |",
        "| --- | --- | --- | --- | --- |",
    ]
    for f in flops:
        a, s = f["per_agent"]["gflop"], f["shared"]["gflop"]
        lines.append(f"| {f['graph']} | {f['n']} | {a:.3f} | {s:.3f} | {s / a:.2f}× |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    records = [{"learner": label, "graph": graph, "episodes": episodes, **r, "full_run_s": full}
               for label, graph, episodes, r, full in runs]  # fmt: skip
    record = {"machine": measured_on, "runs": records, "flops": flops}
    args.out.with_suffix(".json").write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
