"""The ``mad3pg reproduce`` and ``mad3pg plot`` commands, and the executor flags that
``reproduce`` and ``sweep`` share. ``plot`` reads run folders only: nothing here imports the
training code until ``reproduce`` runs."""

from __future__ import annotations

import argparse
import json
import socket
import time
from pathlib import Path

from mad3pg.files import FolderLock, atomic_write_text
from mad3pg.paths import shown_path, with_option_value
from mad3pg.reproduce.grid import FULL_GRID, PRESETS, TABLES


def reproduce_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Run the grid (Table 3: the five methods x {Dec-POMDP, POSG} on paper-n3; Table 4: "
        "the five methods x graphs A1-A4 on N = 5; the consensus law as a yardstick row) as "
        "ordinary run folders in DIR/runs, J at a time, skipping finished runs and resuming "
        "unfinished ones; then write DIR/report.md with the tables (mean and 95% CI over "
        "seeds, the paper's numbers beside them), CSV/JSON copies, marl-eval JSON and the "
        "figures in DIR/figures."
    )
    add = parser.add_argument
    add("which", choices=("table3", "table4", "all"))
    add("--seeds", type=int, default=None,
        help="seeds per method and cell (default: 3, or the preset's)")  # fmt: skip
    add("--episodes", type=int, default=None,
        help="training episodes per run (default: 25000, or the preset's)")  # fmt: skip
    add("--out", default="reproduction", help="output folder DIR")
    add("--jobs", type=int, default=1, help="runs at a time (processes)")
    add("--threads", type=int, default=1, help="torch threads per run")
    add("--num-envs", type=int, default=None,
        help="env copies per run (E; default: each algorithm's own, 250 for MAD3PG, MADDPG and "
        "DDPG, 50 for PPO, DQN and the consensus law)")  # fmt: skip
    add("--device", default="cpu", help="torch device of every run")
    add("--keep-checkpoints", action="store_true",
        help="keep each finished run's checkpoint.pt (replay included, ~225 MB at N = 3), "
        "metrics.csv and policy snapshots; by default a finished run is compacted to a record "
        "of tens of kB (curve.csv binned from metrics.csv, actor.pt the final policy)")  # fmt: skip
    add("--preset", choices=tuple(PRESETS), default=None,
        help="a reduced grid: quick (the README's main job, about 11 minutes on 2 cores) or "
        "tiny (a seconds-long smoke test); or tuned: the DDPG family with the learner preset "
        "tuned (as train --preset tuned), Table 3's POSG column and Table 4, 5 seeds, into "
        "the same folder beside the faithful runs, which it reports as rows of their own",
    )  # fmt: skip
    backend_arguments(parser)


def reproduce_command(args: argparse.Namespace) -> int:
    from mad3pg.options import check_device
    from mad3pg.reproduce.grid import grid
    from mad3pg.reproduce.report import write_report

    check_backend(args)
    preset = FULL_GRID if args.preset is None else PRESETS[args.preset]
    which = TABLES if args.which == "all" else (args.which,)
    tables = tuple(t for t in preset.tables if t in which)
    seeds = preset.seeds if args.seeds is None else args.seeds
    episodes = preset.episodes if args.episodes is None else args.episodes
    _check_counts(args, seeds, episodes)
    check_device(args.device)
    specs = grid(tables, seeds, preset.rewards, preset.graphs, preset.table4_methods,
                 preset.table3_methods, preset.learner_preset)  # fmt: skip
    budget = "no preset" if args.preset is None else f"preset {args.preset}: {preset.description}"
    budget += (
        f"; {len(specs)} runs: tables {', '.join(tables)}, {seeds} seed(s), {episodes} "
        "episodes per run, "
        + (f"E = {args.num_envs}" if args.num_envs else "each algorithm's default E")
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with FolderLock(out):
        _run_reproduction(args, specs, out, episodes, budget, preset.evaluation_episodes)
    print(f"wrote {write_report(out)}")
    return 0


def _check_counts(args: argparse.Namespace, seeds: int, episodes: int) -> None:
    for name, value in (
        ("--seeds", seeds),
        ("--episodes", episodes),
        ("--jobs", args.jobs),
        ("--threads", args.threads),
        ("--num-envs", 1 if args.num_envs is None else args.num_envs),
    ):
        if value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value}")
    if args.num_envs is not None and episodes % args.num_envs:
        raise ValueError(
            f"--episodes ({episodes}) must be a multiple of --num-envs ({args.num_envs})"
        )


def _run_reproduction(
    args: argparse.Namespace, specs, out: Path, episodes: int, budget: str,
    evaluation_episodes: int | None = None,
):  # fmt: skip
    """The grid's runs, recorded in DIR/reproduction.json before they start (status
    ``started``, so a stopped attempt stays on record) and again when they end: what ran,
    where, how long, how it ended."""
    from mad3pg.machine import machine_description
    from mad3pg.reproduce.runner import run_grid

    meta_path = out / "reproduction.json"
    history = json.loads(meta_path.read_text())["invocations"] if meta_path.exists() else []
    record = {
        "command": with_option_value(args.command_line, "--out", shown_path(args.out)),
        "budget": budget,
        "status": "started",
        "runs_trained": None,
        "machine": machine_description(),
        "jobs": args.jobs,
        "threads": args.threads,
        "backend": args.backend,
        "wall_seconds": 0.0,
    }
    history.append(record)
    _write_invocations(meta_path, history)
    started = time.perf_counter()
    try:
        ran = run_grid(specs, out, episodes=episodes, num_envs=args.num_envs, jobs=args.jobs,
                       threads=args.threads, device=args.device,
                       keep_checkpoints=args.keep_checkpoints, backend=args.backend,
                       evaluation_episodes=evaluation_episodes,
                       ray_address=args.ray_address)  # fmt: skip
        record.update(status="finished", runs_trained=len(ran))
    except BaseException as error:  # a failed run, Ctrl-C: recorded, then raised on
        record["status"] = "stopped" if isinstance(error, KeyboardInterrupt) else "failed"
        raise
    finally:
        record["wall_seconds"] = round(time.perf_counter() - started, 1)
        _write_invocations(meta_path, history)


def _write_invocations(path: Path, history: list[dict]) -> None:
    atomic_write_text(path, json.dumps({"invocations": history}, indent=2) + "\n")


def plot_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Rewrite DIR/report.md, its tables and DIR/figures/*.png from DIR/runs alone (no "
        "training code is imported)."
    )
    parser.add_argument(
        "dir", help="a reproduction folder (holding runs/), or one run folder (-> DIR/curves.png)"
    )


def plot_command(args: argparse.Namespace) -> int:
    from mad3pg.reproduce.report import write_report

    folder = Path(args.dir)
    if (folder / "config.json").exists():  # a single run folder
        from mad3pg.reproduce.figures import run_curves

        with FolderLock(folder):
            path = run_curves(folder, folder / "curves.png")
        print(f"wrote {path}")
        return 0
    report = write_report(args.dir)
    print(f"wrote {report} and its figures from {Path(args.dir) / 'runs'}")
    return 0


def backend_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--backend", choices=("local", "ray"), default="local",
        help="where the runs execute: local worker processes (default), or one Ray task per "
        "run (pip install 'mad3pg[ray]'; see docs/cluster.md)",
    )  # fmt: skip
    parser.add_argument(
        "--ray-address", default=None, metavar="auto|HOST:PORT",
        help="the Ray cluster to run on (auto: the one this machine is part of); without it a "
        "local Ray instance of jobs x threads CPUs is started and stopped. The output folder "
        "must be on storage every node sees",
    )  # fmt: skip


def check_backend(args: argparse.Namespace) -> None:
    if args.ray_address is not None and args.backend != "ray":
        raise ValueError("--ray-address needs --backend ray")
    if args.backend == "ray":
        from mad3pg.training.ray_backend import require_ray

        require_ray()  # before anything is written
        if args.ray_address not in (None, "auto"):
            check_ray_address(args.ray_address)


def check_ray_address(address: str, timeout: float = 5.0) -> None:
    """Refuse a cluster address that does not parse or where nothing listens, before anything
    is written: ``ray.init`` on such an address waits for minutes, then retries forever."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--ray-address must be auto or HOST:PORT, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as error:
        reason = error.strerror or type(error).__name__
        raise ValueError(
            f"cannot reach a Ray cluster at {address}: {reason} (is `ray start --head` running "
            "there, and the port open?)"
        ) from None
