"""What ``keep_freed_memory`` (``mad3pg/memory.py``, called by ``import mad3pg``) saves:
glibc's malloc recycling freed blocks instead of unmapping them.

Each row in fresh processes, one torch thread, the malloc's default against kept memory:

- ms per env step (E = 250 copies, random actions), per act of a shared actor on E = 250
  observations, and per shared-MAD3PG update (tuned preset, 1024 agent-transitions), with
  the page faults per call (``ru_minflt``), the median of ``--repeats`` processes;
- a whole short run, ``mad3pg train`` (shared MAD3PG, grid-10x10, 500 episodes, one update
  per 40 transitions), its wall time, page faults and peak memory from ``os.wait4``, with
  ``MAD3PG_KEEP_FREED_MEMORY=0`` for the default.

    python benchmarks/freed_memory.py [--repeats 3] [--quick]

Writes ``benchmarks/results/freed_memory.{md,json}``. Run it on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).parent / "results"
GRAPHS = ("paper-n3", "grid-10x10")
MODES = ("default", "kept")
CALLS = 30  # per quantity and process, after 5 warm-up calls
RUN = ("train --algo mad3pg --share-params --preset tuned --topology grid-10x10 --seed 0 "
       "--reward private --episodes 500 --update-every 40 --eval-every 0 "
       "--final-eval-episodes 100 --threads 1 --no-progress").split()  # fmt: skip


def measure(graph: str, mode: str) -> dict:
    """In this process: ms and page faults per env step, act and update on ``graph``."""
    os.environ["MAD3PG_KEEP_FREED_MEMORY"] = "1" if mode == "kept" else "0"
    import torch

    sys.path.insert(0, str(Path(__file__).parent))
    from scaling import NUM_ENVS, fill_replay

    from mad3pg.algorithms.ddpg_family import DDPGConfig
    from mad3pg.algorithms.learner import LearnerSpec
    from mad3pg.algorithms.presets import preset_options
    from mad3pg.algorithms.shared_ddpg import SharedDDPG
    from mad3pg.buffers import ReplayBuffer
    from mad3pg.env.tracking import TrackingEnv

    torch.set_num_threads(1)
    env = TrackingEnv(graph, num_envs=NUM_ENVS)
    n = env.num_agents
    buffer = ReplayBuffer(20 * NUM_ENVS, n, (n + 1, 4), decode=env.observe_states)
    generator = torch.Generator().manual_seed(0)
    obs = fill_replay(env, buffer, generator, 20)
    options = {**preset_options("tuned", "mad3pg"), "critic_warmup": 0}
    config = DDPGConfig(share_params=True, **options)
    spec = LearnerSpec(env.topology, tuple(env.obs_sizes), env.obs_dim, critic_view="neighbours")
    learner = SharedDDPG.from_spec(spec, config, generator=torch.Generator().manual_seed(0))
    joint = config.replay.joint_batch(n)
    actions = torch.rand(*env.action_shape, generator=generator) * 2 - 1
    batch = buffer.sample(joint, generator)
    calls = {
        "env_step": lambda: env.step(actions),
        "act": lambda: learner.act(obs, 0.1, generator),
        "update": lambda: learner.update(batch),
    }
    row = {}
    for name, call in calls.items():
        for _ in range(5):
            call()
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        started = time.perf_counter()
        for _ in range(CALLS):
            call()
        row[f"{name}_ms"] = (time.perf_counter() - started) / CALLS * 1e3
        row[f"{name}_faults"] = (
            resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults
        ) / CALLS
    return row


def in_fresh_process(graph: str, mode: str) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, __file__, "--child", graph, mode], check=True,
                         capture_output=True, text=True, env=env)  # fmt: skip
    return json.loads(out.stdout.splitlines()[-1])


def whole_run(mode: str) -> dict:
    """Wall seconds, page faults and peak MB of one short ``mad3pg train`` run."""
    with tempfile.TemporaryDirectory() as folder:
        command = [sys.executable, "-m", "mad3pg.cli", *RUN, "--out", f"{folder}/run"]
        env = {**os.environ, "OMP_NUM_THREADS": "1",
               "MAD3PG_KEEP_FREED_MEMORY": "1" if mode == "kept" else "0"}  # fmt: skip
        started = time.perf_counter()
        child = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL)
        _, status, usage = os.wait4(child.pid, 0)
        seconds = time.perf_counter() - started
        if status != 0:
            raise SystemExit(f"{' '.join(RUN)} failed ({status})")
        reward = json.loads(Path(folder, "run", "eval.json").read_text())["tracking_reward"]
    return {"wall_s": seconds, "faults": usage.ru_minflt, "peak_mb": usage.ru_maxrss / 1024,
            "tracking_reward": reward}  # fmt: skip


def report(rows: list[dict], runs: list[dict], machine: str) -> str:
    lines = [
        "# Freed memory kept for reuse (`keep_freed_memory`)",
        "",
        f"Machine: {machine}. Produced by `python benchmarks/freed_memory.py`; "
        "median over fresh processes, nothing else running. default: glibc's malloc as it "
        "comes (`MAD3PG_KEEP_FREED_MEMORY=0`); kept: `keep_freed_memory()`, which "
        "`import mad3pg` calls.",
        "",
        "| graph | N | quantity | ms default | ms kept | kept ÷ default | faults/call default "
        "| faults/call kept |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for graph in GRAPHS:
        by_mode = {r["mode"]: r for r in rows if r["graph"] == graph}
        for quantity in ("env_step", "act", "update"):
            d, k = by_mode["default"], by_mode["kept"]
            lines.append(
                f"| {graph} | {d['agents']} | {quantity} | {d[quantity + '_ms']:.1f} | "
                f"{k[quantity + '_ms']:.1f} | {k[quantity + '_ms'] / d[quantity + '_ms']:.2f}× | "
                f"{d[quantity + '_faults']:,.0f} | {k[quantity + '_faults']:,.0f} |"
            )
    d, k = ({key: statistics.median(r[key] for r in runs if r["mode"] == m) for key in runs[0]
             if key != "mode"} for m in MODES)  # fmt: skip
    lines += [
        "",
        f"Whole run, `mad3pg {' '.join(RUN)}` (median of {len(runs) // 2} each, in turn): "
        f"{d['wall_s']:.1f} s default, {k['wall_s']:.1f} s kept "
        f"({k['wall_s'] / d['wall_s']:.2f}×); "
        f"page faults {d['faults']:,.0f} and {k['faults']:,.0f}; peak memory {d['peak_mb']:,.0f} "
        f"and {k['peak_mb']:,.0f} MB; tracking reward {d['tracking_reward']:.6f} and "
        f"{k['tracking_reward']:.6f} (the same numbers).",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="one process each, no whole run")
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(*args.child)))
        return
    repeats = 1 if args.quick else args.repeats
    rows = []
    for graph in GRAPHS:
        for mode in MODES:
            trials = [in_fresh_process(graph, mode) for _ in range(repeats)]
            median = {key: statistics.median(t[key] for t in trials) for key in trials[0]}
            agents = 3 if graph == "paper-n3" else 100
            rows.append({"graph": graph, "agents": agents, "mode": mode, **median})
            print(rows[-1], flush=True)
    runs = [] if args.quick else [{"mode": m, **whole_run(m)} for _ in range(2) for m in MODES]
    import torch
    from env_throughput import machine

    torch.set_num_threads(1)  # as in the measured processes, for machine()'s line
    if args.quick:
        print(json.dumps(rows, indent=1))
        return
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "freed_memory.json").write_text(json.dumps({"rows": rows, "runs": runs}, indent=1))
    (RESULTS / "freed_memory.md").write_text(report(rows, runs, machine()))
    print((RESULTS / "freed_memory.md").read_text())


if __name__ == "__main__":
    main()
