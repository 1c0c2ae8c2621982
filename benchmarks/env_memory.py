"""The env's memory estimate against the measured peak (issue 25 §2.1).

    python benchmarks/env_memory.py [--quick] [--out benchmarks/results/env_memory.md]

``TrackingEnv`` refuses a batch whose step would not fit (``step_memory_bytes``), and a run's
budget adds the same estimate for its widest env batch. For each case a fresh process imports
torch, steps a one-copy env (the kernels' one-off buffers), resets its peak RSS
(``/proc/self/clear_refs``), builds the env, resets it and takes three steps while holding the
last observations, as a training loop does; the peak is the rise of VmHWM over the RSS before
the env was built. The goal: within 2x either way.
Linux only (it reads ``/proc/self``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[1]
OUT = ROOT / "benchmarks" / "results" / "env_memory.md"
CASES = [  # (graph, num_envs, contacts): N = 3, 100 and 1000, with and without contacts
    ("paper-n3", 100_000, True),
    ("paper-n3", 100_000, False),
    ("chain-100", 1_000, True),
    ("chain-100", 1_000, False),
    ("grid-10x10", 1_000, True),
    ("complete-100", 200, True),
    ("chain-1000", 100, True),
    ("chain-1000", 3_000, False),
]
QUICK = [("paper-n3", 20_000, True), ("chain-100", 200, True), ("chain-100", 2_000, False)]

PROBE = """
import json, sys, torch
torch.set_num_threads(1)
from mad3pg.env.tracking import TrackingEnv, step_memory_bytes

def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024

def steps(num_envs):
    env = TrackingEnv(graph, num_envs=num_envs, contacts=contacts)
    obs = env.reset(seed=0)
    actions = torch.zeros(num_envs, env.num_agents, 2)
    for _ in range(3):
        obs, rewards, terminated, truncated, info = env.step(actions)
    return env

graph, num_envs, contacts = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1"
steps(1)  # the kernels' one-off buffers, whatever the batch, before the measurement
open("/proc/self/clear_refs", "w").write("5")  # VmHWM := VmRSS: earlier peaks forgotten
before = status("VmRSS:")
env = steps(num_envs)
estimate = step_memory_bytes(env.num_agents, env.obs_dim, num_envs, contacts)
print(json.dumps({"agents": env.num_agents, "obs_dim": env.obs_dim, "estimate": estimate,
                  "peak": status("VmHWM:") - before}))
"""


def measure(graph: str, num_envs: int, contacts: bool) -> dict:
    """The estimate and the measured peak (bytes) of one case, in a fresh process."""
    done = subprocess.run(
        [sys.executable, "-c", PROBE, graph, str(num_envs), "1" if contacts else "0"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    row = json.loads(done.stdout.splitlines()[-1])
    return {"graph": graph, "num_envs": num_envs, "contacts": contacts, **row,
            "ratio": row["peak"] / row["estimate"]}  # fmt: skip


def table(rows: list[dict]) -> str:
    lines = [
        "| graph | N | D | E | contacts | estimate (MiB) | measured peak (MiB) | peak ÷ estimate |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['graph']} | {r['agents']} | {r['obs_dim']} | {r['num_envs']:,} | "
            f"{'yes' if r['contacts'] else 'no'} | {r['estimate'] / 2**20:,.1f} | "
            f"{r['peak'] / 2**20:,.1f} | {r['ratio']:.2f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="three small cases")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    rows = [measure(*case) for case in (QUICK if args.quick else CASES)]
    ratios = [r["ratio"] for r in rows]
    text = (
        "# The env's memory estimate against the measured peak\n\n"
        "`python benchmarks/env_memory.py`: each case in a fresh process, after a one-copy env "
        "has stepped (the kernels' one-off buffers); the peak is the rise of VmHWM over the RSS "
        "before the env was built (reset, then three steps holding the last observations). "
        "The estimate is `step_memory_bytes`, what `TrackingEnv` and a run's memory budget "
        "check. Goal: within 2× either way.\n\n"
        f"{table(rows)}\n\n"
        f"Peak ÷ estimate from {min(ratios):.2f} to {max(ratios):.2f}; a case's peak moves by "
        "about 10% from one run to the next (how the allocator reuses freed blocks). Before "
        "this estimate "
        "read the slot count, it charged every agent N slots: chain-1000 with 3,000 copies and "
        "no contacts was refused as needing 134 GiB.\n"
    )
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
