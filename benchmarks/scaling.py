"""How the env, the replay and the DDPG-family learner scale with the number of trackers N.

For N in {3, 5, 10, 20, 50, 100} on chain, tree and grid graphs (and complete up to N = 20),
each in a fresh process, it measures:

- env agent-transitions/s at E = 250 copies (contacts on, random actions);
- ms per update of each critic view (MAD3PG: self + neighbours, MADDPG: all, DDPG: self),
  batch 1024, replay sampling and the rebuilding of eq. (8) included;
- the process's peak resident memory;
- a full 25,000-episode run extrapolated from these (env steps, acting, storing and updates;
  evaluations and checkpoints left out).

It also times the two forms of eq. (8)/(9) (``readouts``: the dense product against the
gathered slots) and fills a 10⁶-transition replay at N = 100 to measure its real footprint.

    python benchmarks/scaling.py                      # the full table (~15 minutes)
    python benchmarks/scaling.py --quick --sizes 3 5  # smoke run (seconds)
    python benchmarks/scaling.py --device cuda        # GPU rows, to a file of their own
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from env_throughput import machine  # noqa: E402

from mad3pg.algorithms.ddpg_family import DDPGConfig, DDPGFamily  # noqa: E402
from mad3pg.algorithms.learner import LearnerSpec  # noqa: E402
from mad3pg.algorithms.shared_ddpg import SharedDDPG  # noqa: E402
from mad3pg.buffers import ReplayBuffer, Transitions  # noqa: E402
from mad3pg.env.tracking import (  # noqa: E402
    Readouts,
    TrackingEnv,
    observations_rewards_distances,
)

RESULTS = Path(__file__).parent / "results"
SIZES = (3, 5, 10, 20, 50, 100)
GRIDS = {3: (1, 3), 5: (1, 5), 10: (2, 5), 20: (4, 5), 50: (5, 10), 100: (10, 10)}
VIEWS = {"mad3pg": "neighbours", "maddpg": "all", "ddpg": "self"}
EPISODES, EPISODE, BATCH, EVERY = 25_000, 100, 1024, 100
NUM_ENVS = 250


def graph_name(family: str, n: int) -> str:
    if family == "grid":
        rows, columns = GRIDS.get(n, (1, n))
        return f"grid-{rows}x{columns}"
    return f"{family}-{n}"


def full_run_updates(episodes: int = EPISODES) -> int:
    transitions, start = episodes * EPISODE, BATCH * EPISODE
    return transitions // EVERY - (start - 1) // EVERY


def timed(function, device: torch.device, budget: float, least: int = 1, trials: int = 5):
    """Seconds per call of ``function``: the fastest of ``trials`` timings of ``least`` or
    more calls each (about ``budget`` seconds in all, after one warm-up call). The fastest
    trial is the one least disturbed by the rest of a shared machine."""

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    started = time.perf_counter()
    function()
    sync()
    once = time.perf_counter() - started
    trials = max(2, min(trials, int(budget / max(once, 1e-6))))  # slow calls: fewer trials
    calls = max(least, int(budget / trials / max(once, 1e-6)))
    best = float("inf")
    for _ in range(trials):
        started = time.perf_counter()
        for _ in range(calls):
            function()
        sync()
        best = min(best, (time.perf_counter() - started) / calls)
    return best


# -- one configuration, in its own process ---------------------------------------------------
def measure(name: str, device: torch.device, budget: float) -> dict:
    env = TrackingEnv(name, num_envs=NUM_ENVS, device=device)
    n = env.num_agents
    generator = torch.Generator(device).manual_seed(0)

    def random_actions():
        return torch.rand(NUM_ENVS, n, 2, generator=generator, device=device) * 2 - 1

    env.reset(seed=0)

    def env_step():
        if env.t >= env.episode_length:
            env.reset()
        env.step(random_actions())

    step_seconds = timed(env_step, device, budget, least=10)
    # a replay of real states, as the training loop fills it (its size does not change the
    # cost of a sample)
    buffer = ReplayBuffer(20 * NUM_ENVS, n, (n + 1, 4), device=device, decode=env.observe_states)
    obs = fill_replay(env, buffer, generator, steps=20)
    result = {
        "graph": name,
        "n": n,
        "obs_dim": env.obs_dim,
        "env_step_ms": 1e3 * step_seconds,
        "env_agent_transitions_per_s": NUM_ENVS * n / step_seconds,
        "replay_bytes_per_transition": buffer.bytes_per_transition,
        "views": {},
    }
    steps = EPISODES * EPISODE // NUM_ENVS
    for algo, view in VIEWS.items():
        update, act, slots = time_view(env, view, buffer, obs, device, budget)
        result["views"][algo] = {
            "critic_slots": slots,
            "update_ms": 1e3 * update,
            "act_ms": 1e3 * act,
            "full_run_s": steps * (step_seconds + act) + full_run_updates() * update,
        }
    update, act = time_shared(env, buffer, obs, device, budget)
    result["shared"] = {
        "update_ms": 1e3 * update,
        "act_ms": 1e3 * act,
        "full_run_s": steps * (step_seconds + act) + full_run_updates() * update,
    }
    result["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return result


def time_shared(env, buffer, obs, device, budget: float) -> tuple[float, float]:
    """Seconds per update and per act of a fresh shared-parameter MAD3PG (one actor, one
    critic): a batch of BATCH agent-transitions, BATCH / N joint ones with all their agents."""
    learner, joint = shared_learner(env, device)
    generator = torch.Generator(device).manual_seed(1)
    update = timed(lambda: learner.update(buffer.sample(joint, generator)), device, budget)
    act = timed(lambda: learner.act(obs, 0.1, generator), device, budget / 4)
    return update, act


def learner_spec(env) -> LearnerSpec:
    """The spec a MAD3PG learner (critic view: self and graph neighbours) is built from."""
    return LearnerSpec(env.topology, tuple(env.obs_sizes), env.obs_dim, critic_view="neighbours")


def shared_learner(env, device="cpu") -> tuple[SharedDDPG, int]:
    """A fresh default shared-parameter MAD3PG and its joint batch: BATCH agent-transitions
    as BATCH / N joint ones."""
    config = DDPGConfig(share_params=True)
    learner = SharedDDPG.from_spec(learner_spec(env), config, device=device,
                                   generator=torch.Generator().manual_seed(0))  # fmt: skip
    return learner, config.replay.joint_batch(env.num_agents)


def fill_replay(env, buffer, generator, steps: int) -> torch.Tensor:
    """``steps`` env steps with random actions, stored as the training loop stores them (env
    states before and after); returns the last observations."""
    obs = env.reset(seed=1)
    state = env.physical_state()
    for _ in range(steps):
        if env.t >= env.episode_length:
            obs, state = env.reset(), env.physical_state()
        actions = torch.rand(*env.action_shape, generator=generator, device=env.device) * 2 - 1
        obs, rewards, terminated, truncated, _ = env.step(actions)
        next_state = env.physical_state()
        buffer.add(Transitions(state, actions, rewards, next_state, terminated, truncated))
        state = next_state
    return obs


def time_view(env, view: str, buffer, obs, device, budget: float) -> tuple[float, float, int]:
    """Seconds per update (sampling included) and per act of a fresh learner; its V."""
    learner = DDPGFamily(
        env.topology, env.obs_sizes, env.obs_dim, view, DDPGConfig(),
        device=device, generator=torch.Generator().manual_seed(0),
    )  # fmt: skip
    generator = torch.Generator(device).manual_seed(1)
    update = timed(lambda: learner.update(buffer.sample(BATCH, generator)), device, budget)
    act = timed(lambda: learner.act(obs, 0.1, generator), device, budget / 4)
    return update, act, learner.critic_index.shape[1]


def measure_readouts(n: int, device: torch.device, budget: float) -> dict:
    """ms of eq. (8)/(9) on E = 250 copies of chain-N, dense product against gathered slots."""
    env = TrackingEnv(f"chain-{n}", num_envs=NUM_ENVS, device=device)
    env.reset(seed=0)
    times = {}
    for form in ("dense", "gathered"):
        readouts = Readouts.build(env.topology, 0.1, 0.1, device, dense=form == "dense")
        seconds = timed(
            lambda r=readouts: observations_rewards_distances(env.state, r), device, budget
        )
        times[form] = 1e3 * seconds
    return {"n": n, **times}


def measure_full_replay(name: str, capacity: int, device: torch.device) -> dict:
    """Fill a replay of ``capacity`` transitions with real env states (random actions), then
    sample it and update MAD3PG once: the peak RSS of a run's largest parts."""
    env = TrackingEnv(name, num_envs=NUM_ENVS, device=device)
    n = env.num_agents
    buffer = ReplayBuffer(capacity, n, (n + 1, 4), device=device, decode=env.observe_states)
    generator = torch.Generator(device).manual_seed(0)
    started = time.perf_counter()
    fill_replay(env, buffer, generator, steps=-(-capacity // NUM_ENVS))
    learner = DDPGFamily(env.topology, env.obs_sizes, env.obs_dim, "neighbours", DDPGConfig(),
                         device=device, generator=torch.Generator().manual_seed(0))  # fmt: skip
    learner.update(buffer.sample(BATCH, generator))
    observation_bytes = 2 * 4 * n * env.obs_dim  # what storing obs and next_obs took
    return {
        "graph": name,
        "capacity": capacity,
        "bytes_per_transition": buffer.bytes_per_transition,
        "bytes_per_transition_storing_observations": (
            buffer.bytes_per_transition - 2 * 4 * (n + 1) * 4 + observation_bytes
        ),
        "fill_seconds": time.perf_counter() - started,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


# -- the table --------------------------------------------------------------------------------
def child(args: argparse.Namespace, *task: str) -> dict:
    if args.quick:  # a smoke run measures in this process (no clean timings needed)
        kind, value = task
        device = torch.device(args.device)
        if kind == "--one":
            return measure(value, device, args.budget)
        if kind == "--readouts":
            return measure_readouts(int(value), device, args.budget)
        return measure_full_replay(value, args.replay_capacity, device)
    command = [sys.executable, __file__, "--threads", str(args.threads), "--device", args.device]
    command += ["--budget", str(args.budget), "--replay-capacity", str(args.replay_capacity), *task]
    out = subprocess.run(command, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def configurations(args: argparse.Namespace) -> list[str]:
    names = []
    for n in args.sizes:
        names += [graph_name(family, n) for family in args.families]
        if n <= 20 and "complete" not in args.families:
            names.append(f"complete-{n}")
    return names


def report(args, rows: list[dict], readouts: list[dict], replay: dict, figure_name: str) -> str:
    lines = [
        "# Scaling with the number of trackers N (issue 11)",
        "",
        f"Machine: {machine()}; device {args.device}. Produced by "
        f"`python benchmarks/scaling.py{' --quick' if args.quick else ''}`; each row is "
        "measured in a fresh process, nothing else running.",
        "",
        f"Env: E = {NUM_ENVS} copies, contacts on (all N(N−1)/2 pairs), random actions. "
        f"Update: one update of every agent on a batch of {BATCH} sampled from a replay of "
        "env states (sampling and rebuilding eq. (8) included). V: the critic's slots (itself "
        "plus the most agents one critic views). Full run: the paper's 25,000 episodes at "
        f"E = {NUM_ENVS}, {full_run_updates():,} updates, extrapolated from the env step, the "
        "act and the update times (evaluations and checkpoints not counted).",
        "",
        "| graph | N | D | env agent-transitions/s | per agent vs N = 3 | V mad3pg / maddpg / "
        "ddpg | ms/update mad3pg | maddpg | ddpg | maddpg ÷ mad3pg | full run s mad3pg | "
        "maddpg | ddpg | peak RSS MB |",
        "| --- " * 15 + "|",
    ]
    n3 = {r["graph"].split("-")[0]: r for r in rows if r["n"] == 3}
    for r in rows:
        v = r["views"]
        family = r["graph"].split("-")[0]
        base = n3.get(family)
        ratio = (
            f"{r['env_agent_transitions_per_s'] / base['env_agent_transitions_per_s']:.2f}×"
            if base
            else "–"
        )
        lines.append(
            f"| {r['graph']} | {r['n']} | {r['obs_dim']} | "
            f"{r['env_agent_transitions_per_s'] / 1e6:.2f} M | {ratio} | "
            f"{' / '.join(str(v[a]['critic_slots']) for a in VIEWS)} | "
            + " | ".join(f"{v[a]['update_ms']:.1f}" for a in VIEWS)
            + f" | {v['maddpg']['update_ms'] / v['mad3pg']['update_ms']:.1f}× | "
            + " | ".join(f"{v[a]['full_run_s']:,.0f}" for a in VIEWS)
            + f" | {r['peak_rss_mb']:,.0f} |"
        )
    lines += ["", "## Goals", "", *goals(rows), ""]
    if all("shared" in r for r in rows):
        lines += shared_section(rows)
    if readouts:
        lines += [
            "## Readouts: eq. (8)/(9) as one dense product or as gathered slots",
            "",
            f"chain-N, E = {NUM_ENVS}, ms per call. The env uses the dense form up to "
            "`DENSE_READOUT_MAX_AGENTS` = 15 trackers and the gathered one above.",
            "",
            "| N | dense ms | gathered ms |",
            "| --- | --- | --- |",
            *(f"| {r['n']} | {r['dense']:.3f} | {r['gathered']:.3f} |" for r in readouts),
            "",
        ]
    if replay:
        lines += [
            f"## A full replay ({replay['graph']})",
            "",
            f"{replay['capacity']:,} transitions of env states, filled by the env in "
            f"{replay['fill_seconds']:.0f} s, then one MAD3PG update on a sample: "
            f"{replay['bytes_per_transition']:,} bytes per transition (storing observations, "
            f"as before issue 11: {replay['bytes_per_transition_storing_observations']:,}); "
            f"peak RSS of the process {replay['peak_rss_mb']:,.0f} MB.",
            "",
        ]
    lines.append(f"Figure: [{figure_name}]({figure_name}), ms per update against N, log-log.")
    return "\n".join(lines) + "\n"


def shared_section(rows: list[dict]) -> list[str]:
    """Shared-parameter MAD3PG (issue 29) against the per-agent one, and its goal."""
    lines = [
        "## Shared parameters (issue 29)",
        "",
        f"MAD3PG with `--share-params`: one actor and one critic, an update on {BATCH} "
        f"agent-transitions (the per-agent learner: {BATCH} joint transitions, every agent's "
        "networks).",
        "",
        "| graph | N | ms/update shared | per agent | shared ÷ per agent | shared vs N = 3 "
        "| full run s shared |",
        "| --- " * 7 + "|",
    ]
    n3 = {r["graph"].split("-")[0]: r for r in rows if r["n"] == 3}
    for r in rows:
        shared, base = r["shared"]["update_ms"], n3.get(r["graph"].split("-")[0])
        growth = f"{shared / base['shared']['update_ms']:.2f}×" if base else "–"
        lines.append(
            f"| {r['graph']} | {r['n']} | {shared:.1f} | {r['views']['mad3pg']['update_ms']:.1f} "
            f"| {shared / r['views']['mad3pg']['update_ms']:.2f}× | {growth} | "
            f"{r['shared']['full_run_s']:,.0f} |"
        )
    by = {r["graph"]: r for r in rows}
    lines.append("")
    for family in ("chain", "tree", "grid"):
        small, large = by.get(graph_name(family, 3)), by.get(graph_name(family, 100))
        if small and large:
            growth = large["shared"]["update_ms"] / small["shared"]["update_ms"]
            lines.append(
                f"- shared update, {family}, N = 100 against N = 3: {growth:.2f}× (goal ≤ 2×): "
                f"{'met' if growth <= 2 else 'not met'}"
            )
    return [*lines, ""]


def goals(rows: list[dict]) -> list[str]:
    """The issue's goals, each read off the rows above (met or not, with the numbers)."""
    by = {r["graph"]: r for r in rows}
    out = []
    for family in ("chain", "tree", "grid"):
        small, large = by.get(graph_name(family, 3)), by.get(graph_name(family, 100))
        if small and large:
            growth = large["views"]["mad3pg"]["update_ms"] / small["views"]["mad3pg"]["update_ms"]
            out.append(
                f"- MAD3PG update, {family}, N = 100 against N = 3: {growth:.1f}× "
                f"(goal ≤ 40×; linear growth would be 33×): {'met' if growth <= 40 else 'not met'}"
            )
            env = large["env_agent_transitions_per_s"] / small["env_agent_transitions_per_s"]
            out.append(
                f"- env throughput per agent, {family}, N = 100 against N = 3: {env:.2f}× "
                f"(goal ≥ 0.5×): {'met' if env >= 0.5 else 'not met'}"
            )
        mid = by.get(graph_name(family, 50))
        if mid:
            ratio = mid["views"]["maddpg"]["update_ms"] / mid["views"]["mad3pg"]["update_ms"]
            out.append(
                f"- MADDPG ÷ MAD3PG update, {family}, N = 50: {ratio:.1f}× (goal ≥ 10×): "
                f"{'met' if ratio >= 10 else 'not met'}"
            )
    return out


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    families = sorted({r["graph"].split("-")[0] for r in rows})
    fig, axes = plt.subplots(1, len(families), figsize=(4 * len(families), 3.6), sharey=True)
    for ax, family in zip(axes if len(families) > 1 else [axes], families):
        mine = sorted((r for r in rows if r["graph"].startswith(family)), key=lambda r: r["n"])
        ns = [r["n"] for r in mine]
        for algo in VIEWS:
            ax.plot(ns, [r["views"][algo]["update_ms"] for r in mine], "o-", label=algo)
        ax.plot(ns, [mine[0]["views"]["mad3pg"]["update_ms"] * n / ns[0] for n in ns], "k:",
                label="∝ N")  # fmt: skip
        ax.set(xscale="log", yscale="log", title=family, xlabel="trackers N")
        ax.set_xticks(ns, [str(n) for n in ns], minor=False)
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.grid(True, which="both", alpha=0.3)
    (axes[0] if len(families) > 1 else axes).set_ylabel("ms per update (batch 1024)")
    (axes[0] if len(families) > 1 else axes).legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    parser.add_argument("--families", nargs="+", default=["chain", "tree", "grid"])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--budget", type=float, default=2.0, help="seconds per timing")
    parser.add_argument("--quick", action="store_true", help="small sizes, short timings")
    parser.add_argument("--replay-capacity", type=int, default=1_000_000)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--one", help=argparse.SUPPRESS)  # a child: one graph
    parser.add_argument("--readouts", type=int, help=argparse.SUPPRESS)  # a child: readouts
    parser.add_argument("--full-replay", help=argparse.SUPPRESS)  # a child: the 10⁶ replay
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if args.one or args.readouts or args.full_replay:
        if args.one:
            result = measure(args.one, device, args.budget)
        elif args.readouts:
            result = measure_readouts(args.readouts, device, args.budget)
        else:
            result = measure_full_replay(args.full_replay, args.replay_capacity, device)
        print(json.dumps(result))
        return
    if args.quick:  # a smoke run: give it few --sizes and --families
        args.budget, args.replay_capacity = 0.05, 2_000
    suffix = "" if args.device == "cpu" else f"_{device.type}"
    out = args.out or RESULTS / f"scaling{suffix}.md"
    rows = []
    for name in configurations(args):
        rows.append(child(args, "--one", name))
        r = rows[-1]
        print(
            f"{name}: env {r['env_agent_transitions_per_s'] / 1e6:.2f} M/s, ms/update "
            + ", ".join(f"{a} {r['views'][a]['update_ms']:.1f}" for a in VIEWS),
            flush=True,
        )
    readout_sizes = sorted({*args.sizes, 15} if not args.quick else args.sizes)
    readouts = [child(args, "--readouts", str(n)) for n in readout_sizes]
    replay_graph = "grid-1x5" if args.quick else "grid-10x10"
    replay = child(args, "--full-replay", replay_graph)
    raw = {"machine": machine(), "rows": rows, "readouts": readouts, "replay": replay}
    out.with_suffix(".json").write_text(json.dumps(raw, indent=1) + "\n")  # to redraw from
    out.write_text(report(args, rows, readouts, replay, out.with_suffix(".png").name))
    figure(rows, out.with_suffix(".png"))
    print(out.read_text())


if __name__ == "__main__":
    main()
