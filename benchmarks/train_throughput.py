"""Training throughput at the paper's workload shape, against a straightforward reference.

The workload (SPEC §5, paper Table 2): N = 3 trackers, 100-step episodes, batch 1024, two
64-unit hidden layers, one update of every agent per 100 transitions from 102,400 transitions
on, 25,000 episodes. Ours: ``mad3pg.training.train`` with its defaults (MAD3PG and MADDPG;
checkpoints, snapshots and evaluations included), each run in a fresh process.

The reference is written here the way most public MADDPG code is: the maintained MPE package's
``simple_tag_v3`` (continuous actions, 3 chasers, the prey acting at random) stepped one env at
a time in a Python loop, one ``nn.Module`` and one Adam per agent and network, a numpy replay
buffer, agents updated one after another. It runs a shortened budget with learning from the
first full batch on; its time per transition and per update are measured apart and
extrapolated to the paper's 25,000 episodes.

    python benchmarks/train_throughput.py                 # full table (~15 minutes)
    python benchmarks/train_throughput.py --quick         # smoke run (seconds), no full runs
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).parent))
from env_throughput import machine  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "train_throughput.md"
EPISODE, BATCH, HIDDEN, EVERY = 100, 1024, 64, 100
PAPER_EPISODES = 25_000


def paper_updates(episodes: int = PAPER_EPISODES, start: int = BATCH * EPISODE) -> int:
    transitions = episodes * EPISODE
    return transitions // EVERY - (start - 1) // EVERY


# -- the reference --------------------------------------------------------------------------
def _mlp(inputs: int, outputs: int) -> nn.Module:
    return nn.Sequential(
        nn.Linear(inputs, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, HIDDEN), nn.ReLU(),
        nn.Linear(HIDDEN, outputs),
    )  # fmt: skip


def reference(episodes: int, seed: int = 0) -> dict:
    """MADDPG on mpe2 simple_tag_v3, one env, per-agent modules; times env and updates apart."""
    from mpe2 import simple_tag_v3

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    env = simple_tag_v3.parallel_env(
        num_good=1, num_adversaries=3, max_cycles=EPISODE, continuous_actions=True
    )
    obs, _ = env.reset(seed=seed)
    chasers = [a for a in env.possible_agents if a.startswith("adversary")]
    prey = [a for a in env.possible_agents if a not in chasers]
    obs_dim = env.observation_space(chasers[0]).shape[0]
    act_dim = env.action_space(chasers[0]).shape[0]
    n = len(chasers)
    joint = n * (obs_dim + act_dim)
    actors = [_mlp(obs_dim, act_dim) for _ in chasers]
    critics = [_mlp(joint, 1) for _ in chasers]
    target_actors = [_mlp(obs_dim, act_dim) for _ in chasers]
    target_critics = [_mlp(joint, 1) for _ in chasers]
    for net, target in zip(actors + critics, target_actors + target_critics):
        target.load_state_dict(net.state_dict())
    actor_opts = [torch.optim.Adam(a.parameters(), lr=0.01) for a in actors]
    critic_opts = [torch.optim.Adam(c.parameters(), lr=0.01) for c in critics]
    capacity = episodes * EPISODE
    buf_obs = np.zeros((capacity, n, obs_dim), np.float32)
    buf_act = np.zeros((capacity, n, act_dim), np.float32)
    buf_rew = np.zeros((capacity, n), np.float32)
    buf_next = np.zeros((capacity, n, obs_dim), np.float32)
    size = 0

    def update(i: int) -> None:
        index = rng.integers(0, size, BATCH)
        o = [torch.as_tensor(buf_obs[index, j]) for j in range(n)]
        a = [torch.as_tensor(buf_act[index, j]) for j in range(n)]
        o2 = [torch.as_tensor(buf_next[index, j]) for j in range(n)]
        r = torch.as_tensor(buf_rew[index, i])
        with torch.no_grad():
            a2 = [torch.tanh(target_actors[j](o2[j])) for j in range(n)]
            y = r + 0.95 * target_critics[i](torch.cat(o2 + a2, dim=1)).squeeze(-1)
        q = critics[i](torch.cat(o + a, dim=1)).squeeze(-1)
        loss = ((q - y) ** 2).mean()
        critic_opts[i].zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(critics[i].parameters(), 0.5)
        critic_opts[i].step()
        pre = actors[i](o[i])
        acts = list(a)
        acts[i] = torch.tanh(pre)
        actor_loss = -critics[i](torch.cat(o + acts, dim=1)).mean() + 1e-3 * (pre**2).mean()
        actor_opts[i].zero_grad()
        actor_loss.backward()
        nn.utils.clip_grad_norm_(actors[i].parameters(), 0.5)
        actor_opts[i].step()
        for net, target in ((actors[i], target_actors[i]), (critics[i], target_critics[i])):
            for p, tp in zip(net.parameters(), target.parameters()):
                tp.data.mul_(0.99).add_(0.01 * p.data)

    env_seconds = update_seconds = 0.0
    updates = transitions = 0
    for _ in range(episodes):
        obs, _ = env.reset()
        for _ in range(EPISODE):
            start = time.perf_counter()
            actions = {}
            with torch.no_grad():
                for j, agent in enumerate(chasers):
                    u = torch.tanh(actors[j](torch.as_tensor(obs[agent]))).numpy()
                    u = np.clip(u + 0.1 * rng.standard_normal(act_dim), -1, 1)
                    actions[agent] = ((u + 1) / 2).astype(np.float32)  # MPE's Box(0, 1)
            for agent in prey:
                actions[agent] = rng.random(act_dim).astype(np.float32)
            next_obs, rewards, _, _, _ = env.step(actions)
            for j, agent in enumerate(chasers):
                buf_obs[size, j], buf_next[size, j] = obs[agent], next_obs[agent]
                buf_act[size, j] = actions[agent] * 2 - 1
                buf_rew[size, j] = rewards[agent]
            size += 1
            transitions += 1
            obs = next_obs
            middle = time.perf_counter()
            env_seconds += middle - start
            if size >= BATCH and transitions % EVERY == 0:
                for i in range(n):
                    update(i)
                updates += 1
                update_seconds += time.perf_counter() - middle
    per_transition = env_seconds / transitions
    per_update = update_seconds / updates
    full = per_transition * PAPER_EPISODES * EPISODE + per_update * paper_updates()
    return {
        "episodes": episodes,
        "transitions": transitions,
        "updates": updates,
        "wall": env_seconds + update_seconds,
        "per_transition": per_transition,
        "per_update": per_update,
        "full_run": full,
    }


# -- ours -----------------------------------------------------------------------------------
def ours(options: dict) -> dict:
    """One ``train`` run with the defaults changed by ``options``; the wall time of the call."""
    import resource

    from mad3pg.training import train
    from mad3pg.training.config import config_from_options

    config = config_from_options(options)
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        run = train(config, Path(folder) / "run", progress=False)
        wall = time.perf_counter() - start
        result = json.loads((run / "eval.json").read_text())
        last = (run / "metrics.csv").read_text().strip().splitlines()[-1].split(",")
    return {
        "wall": wall,
        "transitions": int(last[1]),
        "updates": int(last[2]),
        "tracking_reward": result["tracking_reward"],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def update_cost(view: str, repeats: int = 200) -> dict:
    """Seconds per update of our learner at the paper's shape, its matmul FLOPs, and the
    rate this machine reaches on the update's biggest matmul."""
    from mad3pg.algorithms.ddpg_family import DDPGFamily
    from mad3pg.buffers import Transitions
    from mad3pg.env.tracking import TrackingEnv

    env = TrackingEnv("paper-n3")
    learner = DDPGFamily(env.topology, env.obs_sizes, env.obs_dim, view)
    g = torch.Generator().manual_seed(0)
    n, d, a = env.num_agents, env.obs_dim, 2
    batch = Transitions(
        torch.randn(BATCH, n, d, generator=g),
        torch.rand(BATCH, n, a, generator=g) * 2 - 1,
        torch.randn(BATCH, n, generator=g),
        torch.randn(BATCH, n, d, generator=g),
        torch.zeros(BATCH, dtype=torch.bool),
        torch.zeros(BATCH, dtype=torch.bool),
    )
    for _ in range(20):
        learner.update(batch)
    start = time.perf_counter()
    for _ in range(repeats):
        learner.update(batch)
    seconds = (time.perf_counter() - start) / repeats

    x, w = torch.randn(n, BATCH, HIDDEN, generator=g), torch.randn(n, HIDDEN, HIDDEN, generator=g)
    for _ in range(20):
        torch.bmm(x, w)
    start = time.perf_counter()
    for _ in range(500):
        torch.bmm(x, w)
    rate = 2 * n * BATCH * HIDDEN * HIDDEN / ((time.perf_counter() - start) / 500)
    flops = update_flops(n, d, a, learner.critic.in_features)
    return {"seconds": seconds, "flops": flops, "matmul_rate": rate}


def update_flops(n: int, d: int, a: int, k: int, b: int = BATCH, h: int = HIDDEN) -> int:
    """Multiply-add FLOPs (×2) of the matmuls one update of N agents needs, each critic
    reading its gathered input of size K = V·(D + A) (element-wise work not counted)."""
    actor = 2 * n * b * (d * h + h * h + h * a)  # one forward
    critic = 2 * n * b * (k * h + h * h + h)
    critic_inputs_but_first = 2 * n * b * (h * h + h)  # input grads of layers 2 and 3
    actor_inputs_but_first = 2 * n * b * (h * h + h * a)
    target = actor + critic
    critic_step = critic + critic + critic_inputs_but_first  # forward, weight and input grads
    actor_step = (
        actor + critic  # forward through μ and Q
        + critic_inputs_but_first + 2 * n * b * k * h  # dQ/da_i
        + actor + actor_inputs_but_first  # actor weight grads
    )  # fmt: skip
    return target + critic_step + actor_step


IN_PROCESS = False  # --quick: a smoke run measures in this process (no clean timings needed)


def isolated(function: str, *args) -> dict:
    """One measurement in a fresh process (threads, caches and allocator start clean)."""
    if IN_PROCESS:
        return globals()[function](*args)
    code = (
        f"import sys, json; sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        f"import train_throughput as bench; print(json.dumps(bench.{function}(*{args!r})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"{function}{args} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=PAPER_EPISODES, help="our runs' length")
    parser.add_argument("--reference-episodes", type=int, default=60)
    parser.add_argument("--num-envs", type=int, nargs=2, default=[50, 250], metavar="E",
                        help="MAD3PG is run at both; MADDPG at the first")  # fmt: skip
    parser.add_argument("--quick", action="store_true", help="tiny budgets, a smoke run")
    parser.add_argument("--no-reference", action="store_true", help="skip the mpe2 reference")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    if args.quick:
        args.episodes, args.reference_episodes, args.num_envs = 20, 12, [10, 20]
        global IN_PROCESS
        IN_PROCESS = True
    small = {} if not args.quick else dict(batch_size=64, learning_starts=500, buffer_size=5000)

    ref = None if args.no_reference else isolated("reference", args.reference_episodes)
    if ref:
        print(f"reference: {ref['full_run']:.0f} s extrapolated", flush=True)
    runs = []
    for algo, num_envs in (("mad3pg", args.num_envs[0]), ("maddpg", args.num_envs[0]),
                           ("mad3pg", args.num_envs[1])):  # fmt: skip
        options = dict(algo=algo, num_envs=num_envs, episodes=args.episodes, **small)
        result = isolated("ours", options)
        runs.append((algo, num_envs, result))
        print(f"{algo} E={num_envs}: {result['wall']:.1f} s", flush=True)
    n5_episodes = 10 if args.quick else 2000
    n5 = isolated(
        "ours",
        dict(topology="paper-n5-a1", episodes=n5_episodes, num_envs=50 if not args.quick else 10,
             checkpoint_every=n5_episodes // 2, **small),
    )  # fmt: skip
    costs = {view: isolated("update_cost", view, 20 if args.quick else 200)
             for view in ("neighbours", "all")}  # fmt: skip

    full_updates = paper_updates()
    lines = [
        "# Training throughput at the paper's workload shape",
        "",
        f"Machine: {machine()}. Produced by `python benchmarks/train_throughput.py`; every",
        "measurement runs in a fresh process.",
        "",
        f"Workload: N = 3, {EPISODE}-step episodes, batch {BATCH}, {HIDDEN}-unit layers, one "
        f"update of every agent per {EVERY} transitions from {BATCH * EPISODE:,} transitions "
        f"on. A full run of {PAPER_EPISODES:,} episodes is {PAPER_EPISODES * EPISODE:,} "
        f"transitions and {full_updates:,} updates.",
        "",
        "| run | episodes | wall s | transitions/s | updates/s | full run (s) | × reference "
        "| eval tracking reward |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    if ref:
        lines.append(
            f"| reference (mpe2 simple_tag_v3, per-agent modules) | {ref['episodes']} | "
            f"{ref['wall']:.1f} | {1 / ref['per_transition']:,.0f} (env + act) | "
            f"{1 / ref['per_update']:,.1f} | {ref['full_run']:,.0f} (extrapolated) | 1× | – |"
        )
    ref_full = ref["full_run"] if ref else None
    for algo, num_envs, r in runs:
        scale = PAPER_EPISODES / args.episodes
        full = r["wall"] * scale
        lines.append(
            f"| {algo}, E = {num_envs} | {args.episodes:,} | {r['wall']:.1f} | "
            f"{r['transitions'] / r['wall']:,.0f} | {r['updates'] / r['wall']:,.1f} | "
            f"{full:,.0f}{'' if scale == 1 else ' (extrapolated)'} | "
            f"{f'{ref_full / full:,.1f}×' if ref else '–'} | {r['tracking_reward']:.4f} |"
        )
    if ref:
        lines += [
            "",
            "Full-run time of the reference = its measured seconds per transition (env step, "
            "acting, storing) × 2.5M + its measured seconds per update of the 3 agents × "
            f"{full_updates:,}, from {ref['updates']} updates and {ref['transitions']:,} "
            "transitions.",
        ]
    lines += [
        "",
        "Ours are whole `train` calls: env, acting, replay, updates, periodic evaluations, "
        "snapshots, checkpoints and the final 1000-episode evaluation.",
        "",
        "## The update against its FLOPs",
        "",
        "| critic view | ms per update | matmul GFLOP per update | GFLOP/s reached | "
        "this machine's bmm rate [3,1024,64]×[3,64,64] |",
        "| --- | --- | --- | --- | --- |",
    ]
    for view, c in costs.items():
        lines.append(
            f"| {view} | {c['seconds'] * 1e3:.2f} | {c['flops'] / 1e9:.3f} | "
            f"{c['flops'] / c['seconds'] / 1e9:.1f} | {c['matmul_rate'] / 1e9:.0f} GFLOP/s |"
        )
    lines += [
        "",
        f"## Memory, N = 5 (`paper-n5-a1`, E = 50, {n5_episodes:,} episodes)",
        "",
        f"Peak resident memory of the whole run (process): {n5['peak_rss_mb']:.0f} MB. The "
        "replay buffer (10⁶ transitions) is preallocated, so a full run holds the same "
        "storage; its checkpoint saves a full buffer without copying it.",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
