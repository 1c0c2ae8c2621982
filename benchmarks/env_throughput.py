"""Random-action transitions per second: mad3pg's batched env against MPE and VMAS.

A transition is one step of one env copy (all its agents). Every measurement includes the
random action draw and a reset every 100 steps. References, from the optional ``bench``
extra (``pip install -e '.[bench]'``): the maintained MPE package (``mpe2``,
``simple_tag_v3``, continuous, 3 chasers + 1 prey + 2 obstacles, one env at a time) and VMAS
(``simple_tag``, CPU, the same number of copies). Writes ``benchmarks/results/env_throughput.md``.

    python benchmarks/env_throughput.py            # the full table (a few minutes)
    python benchmarks/env_throughput.py --quick    # a smoke run, no references
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import torch

from mad3pg import TrackingEnv

EPISODE = 100
RESULTS = Path(__file__).parent / "results" / "env_throughput.md"


def timed(step_fn, reset_fn, seconds: float) -> tuple[int, float]:
    """Whole episodes until ``seconds`` pass, after one warm-up episode: (steps, elapsed)."""
    for phase in ("warm-up", "measure"):
        steps, start = 0, time.perf_counter()
        while True:
            reset_fn()
            for _ in range(EPISODE):
                step_fn()
            steps += EPISODE
            elapsed = time.perf_counter() - start
            if phase == "warm-up" or elapsed >= seconds:
                break
    return steps, elapsed


def ours(topology: str, num_envs: int, seconds: float) -> float:
    env = TrackingEnv(topology, num_envs=num_envs)
    generator = torch.Generator().manual_seed(0)
    env.reset(seed=0)

    def step():
        env.step(torch.rand(env.action_shape, generator=generator).mul_(2).sub_(1))

    steps, elapsed = timed(step, env.reset, seconds)
    return num_envs * steps / elapsed


def mpe(seconds: float) -> float:
    from mpe2 import simple_tag_v3

    env = simple_tag_v3.parallel_env(continuous_actions=True, max_cycles=EPISODE)
    env.reset(seed=0)
    for agent in env.possible_agents:
        env.action_space(agent).seed(0)

    def step():
        env.step({agent: env.action_space(agent).sample() for agent in env.agents})

    steps, elapsed = timed(step, env.reset, seconds)
    return steps / elapsed


def vmas(num_envs: int, seconds: float) -> float:
    import vmas as vmas_package

    env = vmas_package.make_env(
        "simple_tag", num_envs=num_envs, device="cpu", continuous_actions=True, seed=0
    )
    generator = torch.Generator().manual_seed(0)

    def step():
        env.step([torch.rand(num_envs, 2, generator=generator) * 2 - 1 for _ in env.agents])

    steps, elapsed = timed(step, env.reset, seconds)
    return num_envs * steps / elapsed


IN_PROCESS = False  # --quick: a smoke run measures in this process (no clean timings needed)


def isolated(kind: str, *args) -> float:
    """One measurement in a fresh process, so no simulator's leftovers (threads, caches,
    global torch settings) slow down the next one."""
    if IN_PROCESS:
        return globals()[kind](*args)
    code = (
        f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import json\n"
        f"import env_throughput as bench; print(json.dumps(bench.{kind}(*{args!r})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def peak_rss_mb(topology: str, num_envs: int) -> float:
    """Peak resident memory of a fresh process that runs one episode."""
    code = (
        "import resource, torch; from mad3pg import TrackingEnv\n"
        f"env = TrackingEnv({topology!r}, num_envs={num_envs}); env.reset(seed=0)\n"
        f"for _ in range({EPISODE}): env.step(torch.zeros(env.action_shape))\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.strip()) / 1024


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{cpu}, {torch.get_num_threads()} torch threads, Python {platform.python_version()}, "
        f"torch {torch.__version__}, {platform.system()} {platform.machine()}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="measuring time per cell")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--quick", action="store_true", help="0.05 s per cell, no references")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    seconds = 0.05 if args.quick else args.seconds
    global IN_PROCESS
    IN_PROCESS = args.quick

    mpe_rate = None if args.quick else isolated("mpe", seconds)
    rows = []
    for num_envs in args.sizes:
        vmas_rate = None if args.quick else isolated("vmas", num_envs, seconds)
        for n, topology in ((3, "paper-n3"), (5, "paper-n5-a1")):
            rate = isolated("ours", topology, num_envs, seconds)
            rows.append((n, num_envs, rate, vmas_rate, mpe_rate))
            print(f"N={n} E={num_envs}: {rate:,.0f}/s", flush=True)

    def ratio(a: float, b: float | None) -> str:
        return "–" if b is None else f"{a / b:,.1f}×"

    def rate_text(x: float | None) -> str:
        return "–" if x is None else f"{x:,.0f}"

    lines = [
        "# Env throughput: random-action transitions per second",
        "",
        f"Machine: {machine()}.",
        "",
        "A transition is one step of one env copy with all its agents; each cell includes the",
        "random action draw and a reset every 100 steps, contacts on, and runs in a fresh",
        f"process for {seconds} s after a warm-up episode. VMAS runs `simple_tag`",
        "(4 agents, 2 obstacles) with the same number of copies on the CPU; MPE (`mpe2`",
        "`simple_tag_v3`, continuous) is one env stepped at a time, so its rate is the same in",
        "every row. Produced by `python benchmarks/env_throughput.py`.",
        "",
        "| N | copies E | mad3pg /s | VMAS /s | MPE /s | × VMAS | × MPE |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for n, num_envs, rate, vmas_rate, mpe_rate in rows:
        lines.append(
            f"| {n} | {num_envs} | {rate:,.0f} | {rate_text(vmas_rate)} | {rate_text(mpe_rate)} "
            f"| {ratio(rate, vmas_rate)} | {ratio(rate, mpe_rate)} |"
        )
    if not args.quick:
        env = TrackingEnv("paper-n5-a1", num_envs=4096)
        state_bytes = env.state.element_size() * env.state[..., 0].numel()
        small, large = peak_rss_mb("paper-n5-a1", 1), peak_rss_mb("paper-n5-a1", 65536)
        lines += [
            "",
            "Memory, N = 5: the state of one copy is "
            f"{state_bytes} bytes ((N+1)·4 float32). Peak resident memory of a process that "
            f"runs one episode: {small:.0f} MB at E = 1, {large:.0f} MB at E = 65536, "
            f"i.e. {(large - small) * 2**20 / 65535:,.0f} bytes per copy including the step's "
            "temporaries.",
        ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
