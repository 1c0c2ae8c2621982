"""What a K-hop critic costs: ms per update of shared MAD3PG against ``--critic-hops K``.

The κ sweep of ``experiments/learning_at_scale.py`` trains shared MAD3PG (``--share-params
--preset tuned``) with K ∈ {0, 1, 2, 4, all} on chain-20 and grid-4x5; this times one update
of that learner for each K on a replay of real env states (E = 250, random actions; sampling
and the rebuilding of eq. (8) included), each graph in ``--repeats`` fresh processes (the
median), with |V|, the most agents one critic reads.

    python benchmarks/critic_hops.py            # benchmarks/results/critic_hops.{md,json}
    python benchmarks/critic_hops.py --quick    # smoke run, in this process
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from env_throughput import machine  # noqa: E402
from scaling import NUM_ENVS, RESULTS, fill_replay, timed  # noqa: E402

from mad3pg.algorithms.ddpg_family import DDPGConfig  # noqa: E402
from mad3pg.algorithms.learner import LearnerSpec  # noqa: E402
from mad3pg.algorithms.presets import preset_options  # noqa: E402
from mad3pg.algorithms.shared_ddpg import SharedDDPG  # noqa: E402
from mad3pg.buffers import ReplayBuffer  # noqa: E402
from mad3pg.env.tracking import TrackingEnv  # noqa: E402

GRAPHS = ("chain-20", "grid-4x5")
HOPS = (0, 1, 2, 4, "all")


def measure(graph: str, budget: float) -> dict:
    """ms per update and |V| of shared MAD3PG for each K on ``graph``."""
    env = TrackingEnv(graph, num_envs=NUM_ENVS)
    buffer = ReplayBuffer(20 * NUM_ENVS, env.num_agents, (env.num_agents + 1, 4),
                          decode=env.observe_states)  # fmt: skip
    fill_replay(env, buffer, torch.Generator().manual_seed(0), steps=20)
    spec = LearnerSpec(env.topology, tuple(env.obs_sizes), env.obs_dim, critic_view="neighbours")
    rows = []
    for hops in HOPS:
        options = {**preset_options("tuned", "mad3pg"), "share_params": True, "critic_hops": hops}
        config = DDPGConfig(**options)
        learner = SharedDDPG.from_spec(spec, config, generator=torch.Generator().manual_seed(0))
        seconds = update_seconds(learner, buffer, config.replay.joint_batch(env.num_agents), budget)
        rows.append({"hops": str(hops), "critic_slots": int(learner.view.sum(1).max()),
                     "update_ms": 1e3 * seconds})  # fmt: skip
    return {"graph": graph, "n": env.num_agents, "rows": rows}


def update_seconds(learner: SharedDDPG, buffer: ReplayBuffer, batch: int, budget: float) -> float:
    generator = torch.Generator().manual_seed(1)
    return timed(
        lambda: learner.update(buffer.sample(batch, generator)), torch.device("cpu"), budget
    )


def median_of(measurements: list[dict]) -> dict:
    """One graph's measurements from several processes -> each K's median ms/update (single
    processes on this machine differ by up to a third)."""
    first = measurements[0]
    rows = [
        {**row, "update_ms": statistics.median(m["rows"][k]["update_ms"] for m in measurements)}
        for k, row in enumerate(first["rows"])
    ]
    return {**first, "rows": rows, "processes": len(measurements)}


def report(results: list[dict]) -> str:
    lines = [
        "# K-hop critics: the cost of an update against K",
        "",
        f"Machine: {machine()}. Produced by `python benchmarks/critic_hops.py`; each graph in "
        f"{results[0].get('processes', 1)} fresh processes, the median of theirs; nothing else "
        "running. Shared MAD3PG as the κ sweep of "
        "`experiments/learning_at_scale.py` trains it (`--share-params --preset tuned "
        "--critic-hops K`): one update on 1024 agent-transitions, sampling and eq. (8) "
        "included. |V|: the most agents one critic reads.",
        "",
        "| graph | N | K | \\|V\\| | ms/update | vs K = 1 |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for result in results:
        base = next(r["update_ms"] for r in result["rows"] if r["hops"] == "1")
        for row in result["rows"]:
            lines.append(
                f"| {result['graph']} | {result['n']} | {row['hops']} | {row['critic_slots']} | "
                f"{row['update_ms']:.1f} | {row['update_ms'] / base:.2f}× |"
            )
    return "\n".join([*lines, ""])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--budget", type=float, default=2.0, help="seconds per timing")
    parser.add_argument("--quick", action="store_true", help="short timings, in this process")
    parser.add_argument("--repeats", type=int, default=3, help="processes per graph")
    parser.add_argument("--out", type=Path, default=RESULTS / "critic_hops.md")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # a child: one graph
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.one:
        print(json.dumps(measure(args.one, args.budget)))
        return
    if args.quick:
        results = [measure(graph, 0.05) for graph in GRAPHS]
    else:
        command = [sys.executable, __file__, "--threads", str(args.threads),
                   "--budget", str(args.budget), "--one"]  # fmt: skip

        def once(graph: str) -> dict:
            done = subprocess.run([*command, graph], check=True, capture_output=True, text=True)
            return json.loads(done.stdout.strip().splitlines()[-1])

        results = [median_of([once(graph) for _ in range(args.repeats)]) for graph in GRAPHS]
    text = report(results)
    if not args.quick:  # a smoke run's timings are not results
        args.out.with_suffix(".json").write_text(json.dumps(results, indent=1) + "\n")
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
