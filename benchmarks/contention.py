"""Speed when other work holds the cores: each thread setting, idle and under a load that this
script starts and stops itself (one busy-loop process per usable core).

Cells, each setting in fresh processes (OpenMP reads its settings when torch loads it): an
env step of paper-n3 at E = 1024 and of grid-10x10 (N = 100) at E = 64, a MAD3PG update at
batch 1024 on both graphs, and a default 2,500-episode MAD3PG run on paper-n3. A cell
measures for about ``--seconds``; a setting that collapses is cut off and shown as such.

    python benchmarks/contention.py            # the table -> results/contention.md (~25 min)
    python benchmarks/contention.py --quick    # a smoke run: short cells, a 250-episode run
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).parent / "results" / "contention.md"
SPIN = "300000"  # libgomp's own GOMP_SPINCOUNT when no wait policy is set: the former default
# name -> (environment of the worker, torch threads: None for torch's one per core, or
# "auto": one per core, lowered while others hold them, the run adapting them each round)
SETTINGS = {
    "OpenMP's default spin, 2 threads (before)": ({"GOMP_SPINCOUNT": SPIN}, None),
    "OMP_WAIT_POLICY=PASSIVE, 2 threads": ({"OMP_WAIT_POLICY": "PASSIVE"}, None),
    "GOMP_SPINCOUNT=10000, 2 threads": ({"GOMP_SPINCOUNT": "10000"}, None),
    "1 thread": ({"GOMP_SPINCOUNT": SPIN}, "1"),
    "threads from cores and load, default spin": ({"GOMP_SPINCOUNT": SPIN}, "auto"),
    "the default now: both (mad3pg.threads)": ({}, "auto"),
}
BEFORE = "OpenMP's default spin, 2 threads (before)"
CELLS = ["step paper-n3", "step grid-10x10", "update paper-n3", "update grid-10x10", "run"]
BUSY = "while True: pass"


def _worker(threads: str, part: str, seconds: float, episodes: int) -> dict:
    """One process's cells (``part``: the micro cells, or the run), as a JSON-able dict."""
    import torch

    import mad3pg  # noqa: F401  (the package's OpenMP setting, as at every entry point)
    from mad3pg.threads import ThreadGovernor

    if threads == "auto":
        governor = ThreadGovernor()
        time.sleep(0.5)
        governor.adjust()  # what a run does before each round
    elif threads != "default":
        torch.set_num_threads(int(threads))
    result: dict = {"threads": torch.get_num_threads()}
    if part == "run":
        result["run"] = _time_run(episodes, adapt=threads == "auto")
        return result
    for graph, copies in (("paper-n3", 1024), ("grid-10x10", 64)):
        result[f"step {graph}"] = _time_env_step(graph, copies, seconds)
        result[f"update {graph}"] = _time_update(graph, seconds)
    return result


def _median_of(call, seconds: float, at_least: int = 3) -> dict:
    times: list[float] = []
    started = time.perf_counter()
    while len(times) < at_least or time.perf_counter() - started < seconds:
        begin = time.perf_counter()
        call()
        times.append(time.perf_counter() - begin)
        if time.perf_counter() - started > 10 * seconds:  # a collapsed setting: stop early
            break
    return {"ms": 1e3 * statistics.median(times), "calls": len(times)}


def _time_env_step(graph: str, copies: int, seconds: float) -> dict:
    import torch

    from mad3pg import TrackingEnv

    env = TrackingEnv(graph, num_envs=copies)
    env.reset(seed=0)
    actions = torch.rand(env.action_shape) * 2 - 1

    def step() -> None:
        if env.t >= env.episode_length:
            env.reset(seed=env.t)
        env.step(actions)

    step()  # warm-up
    return _median_of(step, seconds)


def _time_update(graph: str, seconds: float) -> dict:
    import torch

    from mad3pg.buffers import Transitions
    from mad3pg.training import build_learner
    from mad3pg.training.config import config_from_options

    config = config_from_options({"algo": "mad3pg", "topology": graph})
    learner = build_learner(config)
    layout, batch = config.task.layout, 1024
    generator = torch.Generator().manual_seed(0)
    obs = torch.rand(batch, layout.num_agents, layout.obs_dim, generator=generator)
    actions = torch.rand(batch, layout.num_agents, 2, generator=generator)
    rewards = torch.rand(batch, layout.num_agents, generator=generator)
    done = torch.zeros(batch, dtype=torch.bool)
    sample = Transitions(obs, actions, rewards, obs.clone(), done, done)
    learner.update(sample)  # warm-up
    return _median_of(lambda: learner.update(sample), seconds)


def _time_run(episodes: int, adapt: bool) -> dict:
    from mad3pg.training import train
    from mad3pg.training.config import config_from_options

    config = config_from_options({"algo": "mad3pg", "episodes": episodes})
    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        train(config, Path(folder) / "run", progress=False, adapt_threads=adapt)
        return {"s": time.perf_counter() - started}


def _measure(setting: str, part: str, seconds: float, episodes: int, timeout: float) -> dict:
    env_vars, threads = SETTINGS[setting]
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    env.update(env_vars)
    command = [sys.executable, __file__, "--worker", threads or "default", "--part", part,
               "--seconds", str(seconds), "--episodes", str(episodes)]  # fmt: skip
    try:
        done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"cut_off": timeout}
    if done.returncode:
        raise RuntimeError(f"{setting}: {done.stderr[-2000:]}")
    return json.loads(done.stdout.splitlines()[-1])


class Load:
    """One busy-loop process per usable core, started and stopped here."""

    def __enter__(self) -> Load:
        cores = len(os.sched_getaffinity(0))
        self.processes = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(cores)]
        time.sleep(2.0)  # let the scheduler see them
        return self

    def __exit__(self, *exc) -> None:
        for process in self.processes:
            process.kill()
            process.wait()


class Idle:
    def __enter__(self) -> Idle:
        return self

    def __exit__(self, *exc) -> None:
        return None


def _value(result: dict, key: str) -> float | None:
    cell = result.get(key)
    return None if cell is None else cell.get("s", cell.get("ms"))


def _cell(result: dict, base: dict, key: str) -> str:
    value, reference = _value(result, key), _value(base, key)
    if value is None:
        return f"cut off at {result.get(key + '_cut_off', result.get('cut_off', 0)):.0f} s"
    unit = "s" if key == "run" else "ms"
    text = f"{value:.1f} s" if unit == "s" else f"{value:.2f} ms"
    few = f", {result[key]['calls']} calls" if result[key].get("calls", 3) < 3 else ""
    ratio = f" ({value / reference:.2f}×{few})" if reference else ""
    return text + ratio


def write_table(results: dict, episodes: int, machine: str, path: Path) -> None:
    base = results[BEFORE]["idle"]
    names = {"run": f"{episodes}-episode run"}
    lines = [
        "# Speed on a shared machine",
        "",
        f"Measured by `benchmarks/contention.py` on {machine}. Loaded: one busy-loop process",
        "per usable core beside the measured one, started and stopped by the benchmark. Env",
        "steps at E = 1024 (paper-n3) and E = 64 (grid-10x10, N = 100); MAD3PG updates at",
        "batch 1024; the run is a default MAD3PG run on paper-n3. Medians. In brackets, the",
        "ratio to the former default (OpenMP's own spin-waiting, 2 threads) on the idle",
        "machine, measured in the same call. threads: what the cells ran with.",
        "",
        "| setting | load | threads | " + " | ".join(names.get(k, k) for k in CELLS) + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in CELLS) + " |",
    ]
    for setting, by_load in results.items():
        for load, result in by_load.items():
            cells = " | ".join(_cell(result, base, key) for key in CELLS)
            lines.append(f"| {setting} | {load} | {result.get('threads', '?')} | {cells} |")
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="short cells, a 250-episode run")
    parser.add_argument("--seconds", type=float, default=2.0, help="measuring time per cell")
    parser.add_argument("--episodes", type=int, default=2500, help="the run's episodes")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--part", default="cells", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker is not None:
        print(json.dumps(_worker(args.worker, args.part, args.seconds, args.episodes)))
        return
    if args.quick:
        args.seconds, args.episodes = 0.3, 250
    # a collapsed setting is cut off: its cells soon after 10× their time, its run at about
    # 6× the former default's idle run
    cells_limit, run_limit = 60 + 50 * args.seconds, 30 + 0.06 * args.episodes
    results: dict[str, dict] = {name: {} for name in SETTINGS}
    for load, context in (("idle", Idle), ("loaded", Load)):
        with context():
            for setting in SETTINGS:
                cells = _measure(setting, "cells", args.seconds, args.episodes, cells_limit)
                run = _measure(setting, "run", args.seconds, args.episodes, run_limit)
                if "cut_off" in run:
                    cells["run_cut_off"] = run["cut_off"]
                else:
                    cells["run"] = run["run"]
                results[setting][load] = cells
                print(setting, load, json.dumps(cells), flush=True)
    from env_throughput import machine

    write_table(results, args.episodes, machine().split(",")[0], args.out)
    (args.out.with_suffix(".json")).write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).parent))
    main()
