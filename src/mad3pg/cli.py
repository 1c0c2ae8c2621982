"""The ``mad3pg`` command line."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
import sys
import textwrap
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from mad3pg.algorithms.presets import LEARNER_PRESETS, describe
from mad3pg.env.target import TARGET_MOTIONS
from mad3pg.env.tracking import ACTION_MODES, TrackingEnv
from mad3pg.files import FolderLock, atomic_write_text
from mad3pg.options import check_device, type_text

# options of the config dataclasses that the train command does not expose as flags
_HIDDEN_OPTIONS = {"actions", "target_options"}  # the algorithm decides the action mode; the
# motions' options get flags of their own (_add_motion_options)


def _render(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".gif"):
        raise ValueError(f"--out must name a .png or .gif file, got {str(out)!r}")
    if out.exists() and not args.overwrite:
        raise ValueError(f"{str(out)!r} exists; pass --overwrite to replace it")
    world = {"--topology": args.topology, "--target": args.target, "--actions": args.actions}
    if args.run_dir is not None:
        given = [flag for flag, value in world.items() if value is not None]
        if given:
            raise ValueError(f"{', '.join(given)} cannot be used with RUN_DIR (the run's own)")
        from mad3pg.training import load_policy

        policy = load_policy(args.run_dir, args.episode)
        config = policy.config
        env = TrackingEnv(config.graph, num_envs=1, device=config.device, config=config.env)
        seed = config.eval_seed if args.seed is None else args.seed
        who = f"{config.algo} after {policy.episode} episodes"
    else:
        if args.episode is not None:
            raise ValueError("--episode needs RUN_DIR (a run's saved policy)")
        env = TrackingEnv(
            args.topology or "paper-n3",
            num_envs=1,
            target=args.target or "maneuvering",
            actions=args.actions or "continuous",
        )
        seed = 0 if args.seed is None else args.seed
        policy = _random_policy(env, torch.Generator().manual_seed(seed))
        who = "random policy"
    from mad3pg.evaluation import episode_positions

    positions, rewards = episode_positions(policy, env, seed)
    tracking_reward = rewards.mean().item()
    trail = positions.numpy()  # [T+1, N+1, 2]
    title = f"{who} on {env.topology.name}, seed {seed}: tracking reward {tracking_reward:.4f}"
    from mad3pg.env.render import save_trajectory_gif, save_trajectory_plot

    if out.suffix.lower() == ".gif":
        save_trajectory_gif(trail, env.topology, out, title)
    else:
        save_trajectory_plot(trail, env.topology, out, title)
    print(f"wrote {out} (mean private reward per agent and step {tracking_reward:.4f})")
    return 0


def _random_policy(env: TrackingEnv, generator: torch.Generator):
    def act(obs):
        if env.discrete:
            return torch.randint(env.num_actions, env.action_shape, generator=generator)
        return torch.rand(env.action_shape, generator=generator) * 2 - 1

    return act


def _field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass (the convention of our configs),
    inherited fields' included."""
    docs: dict[str, str] = {}
    for base in reversed([c for c in cls.__mro__ if dataclasses.is_dataclass(c)]):
        body = ast.parse(textwrap.dedent(inspect.getsource(base))).body[0].body
        for node, following in zip(body, body[1:]):
            if isinstance(node, ast.AnnAssign) and isinstance(following, ast.Expr):
                if isinstance(following.value, ast.Constant) and isinstance(node.target, ast.Name):
                    docs[node.target.id] = " ".join(str(following.value.value).split())
    return docs


def _optional(kind):
    def parse(text: str):
        return None if text.lower() == "none" else kind(text)

    parse.__name__ = kind.__name__  # argparse names the type in its errors
    return parse


def _bool_or_none(text: str) -> bool | None:
    words = {"true": True, "on": True, "false": False, "off": False, "none": None, "auto": None}
    if text.lower() not in words:
        raise argparse.ArgumentTypeError(f"expected true, false or none, got {text!r}")
    return words[text.lower()]


_TYPES = {
    "bool | None": _bool_or_none,
    "int": int,
    "float": float,
    "str": str,
    "int | None": _optional(int),
    "float | None": _optional(float),
    "str | Topology": str,
}


def _add_option(group, field, doc: str, default_text: str) -> None:
    """A ``--flag`` for one dataclass field, its docstring as help, absent unless given."""
    flag = "--" + field.name.replace("_", "-")
    help_text = f"{doc.replace('``', '').replace('%', '%%')} (default: {default_text})"
    kind = type_text(field.type)
    if kind == "bool":
        group.add_argument(
            flag, action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS, help=help_text
        )
    else:
        group.add_argument(
            flag,
            type=_TYPES[kind],
            default=argparse.SUPPRESS,
            help=help_text,
            metavar=field.name.upper(),
        )


def _add_config_options(
    parser: argparse.ArgumentParser, cls, title: str, skip=(), only=None
) -> None:
    group = parser.add_argument_group(title)
    docs = _field_docs(cls)
    for field in dataclasses.fields(cls):
        if field.name in skip or field.name in _HIDDEN_OPTIONS:
            continue
        if only is not None and field.name not in only:
            continue
        _add_option(group, field, docs.get(field.name, ""), str(field.default))


def _add_motion_options(parser: argparse.ArgumentParser) -> None:
    """One flag per option of any target motion; its help names the motions that take it."""
    from mad3pg.env.target import motion_options

    group = parser.add_argument_group("target motion (each option applies to the motions named)")
    for name, (field, motions) in motion_options().items():
        doc = _field_docs(TARGET_MOTIONS[motions[0]].Params).get(name, "")
        _add_option(group, field, f"{'/'.join(motions)}: {doc}", str(field.default))


def _add_learner_options(parser: argparse.ArgumentParser) -> None:
    """One flag per learner option of any algorithm; its help names the algorithms that take
    it and their defaults (the same name means the same thing wherever it appears)."""
    from mad3pg.algorithms.registry import ALGORITHMS

    group = parser.add_argument_group(
        "algorithm (SPEC §5; each option applies to the algorithms its help names)"
    )
    seen: dict[str, tuple] = {}  # name -> (field, doc, {default: [algo, ...]})
    for algorithm in ALGORITHMS.values():
        docs = _field_docs(algorithm.config_class)
        for field in dataclasses.fields(algorithm.config_class):
            entry = seen.setdefault(field.name, (field, docs.get(field.name, ""), {}))
            entry[2].setdefault(repr(field.default), []).append(algorithm.name)
    for field, doc, defaults in seen.values():
        text = "; ".join(f"{'/'.join(algos)}: {value}" for value, algos in defaults.items())
        _add_option(group, field, doc, text)


def _config_options(args: argparse.Namespace) -> dict:
    own = {"command", "handler", "out", "resume", "overwrite", "threads", "progress"}
    own |= {"paper_hparams", "preset", "command_line", "config", "print_config", "tensorboard",
            "eval_gif"}  # fmt: skip
    return {k: v for k, v in vars(args).items() if k not in own}


def _train(args: argparse.Namespace) -> int:
    from mad3pg.training import train
    from mad3pg.training.config import config_from_options

    if args.threads is not None:
        if args.threads < 1:
            raise ValueError(f"--threads must be a positive integer, got {args.threads}")
        torch.set_num_threads(args.threads)
    options = _config_options(args)
    if args.resume:
        if args.out is None:
            raise ValueError("--resume needs --out DIR, the run folder to continue")
        own = ("paper_hparams", "preset", "config", "print_config")
        if options or any(getattr(args, name) for name in own):
            names = sorted(options) + [name for name in own if getattr(args, name)]
            given = ", ".join("--" + name.replace("_", "-") for name in names)
            raise ValueError(f"--resume takes every option from DIR/config.json; drop {given}")
        config = None
    else:
        base, file_options = _config_file(args.config) if args.config else (None, {})
        paper_hparams = args.paper_hparams or bool(file_options.pop("paper_hparams", False))
        preset = args.preset or file_options.pop("preset", None)
        config = config_from_options(
            {**file_options, **options}, base, paper_hparams=paper_hparams, preset=preset
        )
        if args.print_config:
            print(json.dumps(config.to_dict(), indent=2))
            return 0
    callbacks = []
    if args.tensorboard:
        from mad3pg.training.loop import default_run_dir
        from mad3pg.training.tensorboard import TensorBoardLogger

        folder = Path(args.out) if args.out else default_run_dir(config)
        callbacks.append(TensorBoardLogger(folder / "tensorboard"))
    run_dir = train(
        config,
        args.out,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=args.progress,
        callbacks=callbacks,
        eval_gif=args.eval_gif,
    )
    result = json.loads((run_dir / "eval.json").read_text())
    print(
        f"wrote {run_dir}: tracking reward {result['tracking_reward']:.4f} over "
        f"{result['episodes']} evaluation episodes, {result['wall_seconds']:.0f} s"
    )
    return 0


def _config_file(path: str):
    """A ``--config`` file (YAML, or JSON, which YAML reads too): either a full config in the
    ``config.json`` layout (what ``--print-config`` prints), giving the base config, or flat
    train options by flag name (``lr_actor`` or ``lr-actor``). Returns (base, options)."""
    import yaml

    from mad3pg.training.config import TrainConfig

    try:
        data = yaml.safe_load(Path(path).read_text())
    except yaml.YAMLError as error:
        raise ValueError(f"--config {path}: not YAML or JSON: {error}") from None
    if not isinstance(data, dict):
        raise ValueError(f"--config {path} must hold a mapping of options, got {data!r}")
    if isinstance(data.get("env"), dict) or isinstance(data.get("learner"), dict):
        try:
            return TrainConfig.from_dict(data), {}
        except ValueError as error:
            raise ValueError(f"--config {path}: {error}") from None
    return None, {str(key).replace("-", "_"): value for key, value in data.items()}


def _evaluate(args: argparse.Namespace) -> int:
    from mad3pg.env.links import COMM_OPTIONS
    from mad3pg.training import evaluate_run

    communication = {name: getattr(args, name) for name in COMM_OPTIONS if hasattr(args, name)}
    result, path = evaluate_run(
        args.run_dir, args.episodes, args.seed, out=args.out, overwrite=args.overwrite,
        communication=communication,
    )  # fmt: skip
    print(
        f"wrote {path}: tracking reward {result['tracking_reward']:.4f}, "
        f"E(r) {result['episode_reward_mean']:.4g}, D(r) {result['episode_reward_var']:.3g}, "
        f"final distance {result['final_distance_mean']:.3f} ({result['episodes']} episodes)"
    )
    return 0


_COMMANDS = ("render", "train", "evaluate", "reproduce", "sweep", "plot", "robustness")


def _reproduce(args: argparse.Namespace) -> int:
    from mad3pg.reproduce.grid import FULL_GRID, PRESETS, TABLES, grid
    from mad3pg.reproduce.report import write_report

    _check_backend(args)
    preset = FULL_GRID if args.preset is None else PRESETS[args.preset]
    which = TABLES if args.which == "all" else (args.which,)
    tables = tuple(t for t in preset.tables if t in which)
    seeds = preset.seeds if args.seeds is None else args.seeds
    episodes = preset.episodes if args.episodes is None else args.episodes
    budget = "no preset" if args.preset is None else f"preset {args.preset}: {preset.description}"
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
    check_device(args.device)
    specs = grid(tables, seeds, preset.rewards, preset.graphs, preset.table4_methods,
                 preset.table3_methods, preset.learner_preset)  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with FolderLock(out):
        _run_reproduction(args, specs, out, tables, seeds, episodes, budget)
    report = write_report(out)
    print(f"wrote {report}")
    return 0


def _run_reproduction(args, specs, out: Path, tables, seeds, episodes, budget) -> None:
    from mad3pg.reproduce.runner import machine_description, run_grid

    meta_path = out / "reproduction.json"
    history = json.loads(meta_path.read_text())["invocations"] if meta_path.exists() else []
    started = time.perf_counter()
    ran = run_grid(
        specs,
        out,
        episodes=episodes,
        num_envs=args.num_envs,
        jobs=args.jobs,
        threads=args.threads,
        device=args.device,
        keep_checkpoints=args.keep_checkpoints,
        backend=args.backend,
        ray_address=args.ray_address,
    )
    history.append(
        {
            "command": args.command_line,
            "budget": f"{budget}; {len(specs)} runs: tables {', '.join(tables)}, {seeds} "
            f"seed(s), {episodes} episodes per run, "
            + (f"E = {args.num_envs}" if args.num_envs else "each algorithm's default E"),
            "runs_trained": len(ran),
            "machine": machine_description(),
            "jobs": args.jobs,
            "threads": args.threads,
            "backend": args.backend,
            "wall_seconds": round(time.perf_counter() - started, 1),
        }
    )
    atomic_write_text(meta_path, json.dumps({"invocations": history}, indent=2) + "\n")


def _sweep(args: argparse.Namespace) -> int:
    from mad3pg.reproduce.runner import RunsFailedError, execute_runs
    from mad3pg.sweep import load_sweep, write_summary

    _check_backend(args)
    sweep = load_sweep(args.file)
    out = Path(args.out or sweep.out or Path("sweeps") / Path(args.file).stem)
    jobs = args.jobs or sweep.jobs
    threads = args.threads or sweep.threads
    for name, value in (("--jobs", jobs), ("--threads", threads)):
        if value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value}")
    runs = sweep.runs(out)  # every config checked before anything is written
    if args.dry_run:
        print(f"{len(runs)} runs into {out}/runs:")
        for run_dir in runs:
            print(f"  {run_dir.name}")
        return 0
    out.mkdir(parents=True, exist_ok=True)
    try:
        with FolderLock(out):
            execute_runs(runs, jobs=jobs, threads=threads, keep_checkpoints=True,
                         backend=args.backend, ray_address=args.ray_address)  # fmt: skip
    except RunsFailedError as error:  # each failure was logged with its error
        print(f"mad3pg sweep: error: {error}", file=sys.stderr)
        return 1
    print(f"wrote {write_summary(out, sweep, runs)}")
    return 0


def _float_list(text: str) -> list[float]:
    try:
        return [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected numbers separated by commas, got {text!r}"
        ) from None


def _robustness(args: argparse.Namespace) -> int:
    from mad3pg.robustness import evaluate_grid, refuse_existing, settings, write

    grid = settings(args.link_failure, args.comm_range)
    runs = [Path(run) for run in args.runs]
    missing = [str(run) for run in runs if not run.exists()]
    if missing:
        raise ValueError(f"no such run folder or policy file: {', '.join(missing)}")
    out = Path(args.out)
    refuse_existing(out, args.overwrite)  # before the evaluations, not after
    rows = evaluate_grid(runs, grid, failure_scope=args.failure_scope, episodes=args.episodes)
    for path in write(out, rows, grid, args.overwrite):
        print(f"wrote {path}")
    return 0


def _plot(args: argparse.Namespace) -> int:
    from mad3pg.reproduce.report import write_report

    folder = Path(args.dir)
    if (folder / "config.json").exists():  # a single run folder
        from mad3pg.files import FolderLock
        from mad3pg.reproduce.figures import run_curves

        with FolderLock(folder):
            path = run_curves(folder, folder / "curves.png")
        print(f"wrote {path}")
        return 0
    report = write_report(args.dir)
    print(f"wrote {report} and its figures from {Path(args.dir) / 'runs'}")
    return 0



def _check_backend(args: argparse.Namespace) -> None:
    if args.ray_address is not None and args.backend != "ray":
        raise ValueError("--ray-address needs --backend ray")
    if args.backend == "ray":
        from mad3pg.reproduce.ray_executor import require_ray

        require_ray()  # before anything is written


def _add_backend_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="where the runs execute: local worker processes (default), or one Ray task per "
        "run (pip install 'mad3pg[ray]'; see docs/cluster.md)",
    )
    parser.add_argument(
        "--ray-address",
        default=None,
        metavar="auto|HOST:PORT",
        help="the Ray cluster to run on (auto: the one this machine is part of); without it a "
        "local Ray instance of jobs x threads CPUs is started and stopped. The output folder "
        "must be on storage every node sees",
    )

def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; given the subcommand about to run, the train options (built
    from the training configs) are only added when it is ``train`` (or unknown), so that
    ``plot`` never imports the training code."""
    parser = argparse.ArgumentParser(
        prog="mad3pg",
        description="Multi-agent RL for distributed, partially observable target tracking.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    render = commands.add_parser(
        "render",
        help="draw one episode (a run's policy, or a random one) to a PNG or an animated GIF",
        description="Run one episode and draw the trajectories (trackers in colour, target in "
        "red, graph links as grey arrows): with RUN_DIR, the run's latest saved policy (or "
        "--episode's) on its first evaluation start; without, a random policy on --topology.",
    )
    render.add_argument(
        "run_dir", nargs="?", default=None, help="a run folder or a policy file (optional)"
    )
    render.add_argument("--out", default="episode.png", help="a .png (still) or .gif (animation)")
    render.add_argument(
        "--episode",
        type=int,
        default=None,
        help="with RUN_DIR: the policy saved after this many training episodes",
    )
    render.add_argument(
        "--topology",
        default=None,
        help="without RUN_DIR: preset (paper-n3, paper-n5-a1..a4), family with size (chain-5, "
        "ring-6, grid-10x10, geometric-50, ...) or a JSON file {'A': [[...]], 'B': [...]} "
        "(default: paper-n3)",
    )
    render.add_argument(
        "--seed", type=int, default=None, help="episode start (default: the run's eval_seed, or 0)"
    )
    render.add_argument(
        "--target",
        default=None,
        choices=tuple(TARGET_MOTIONS),
        help="without RUN_DIR: target motion (default: maneuvering)",
    )
    render.add_argument(
        "--actions",
        default=None,
        choices=ACTION_MODES,
        help="without RUN_DIR: action mode (default: continuous)",
    )
    render.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    render.set_defaults(handler=_render)

    train = commands.add_parser(
        "train",
        help="train one run (MAD3PG, MADDPG, DDPG, PPO, DQN or the consensus law)",
        description="Train one run. Writes DIR/config.json, DIR/metrics.csv (one row per "
        "episode), DIR/evaluations.csv, checkpoints and, at the end, DIR/eval.json. Defaults "
        "are the paper's Table 2 on its N = 3 graph (PPO and DQN: the usual settings of each, "
        "see --paper-hparams).",
    )
    train.add_argument(
        "--out", default=None, help="run folder (default: runs/TOPOLOGY__REWARD__ALGO__seedS)"
    )
    train.add_argument("--resume", action="store_true", help="continue the unfinished run in --out")
    train.add_argument("--overwrite", action="store_true", help="replace the run in --out")
    train.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    train.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar (default: on a terminal only)",
    )
    train.add_argument(
        "--tensorboard",
        action="store_true",
        help="also log training reward, losses and evaluations for TensorBoard in "
        "DIR/tensorboard (needs the extra mad3pg[tensorboard])",
    )
    train.add_argument(
        "--eval-gif",
        action="store_true",
        help="at each periodic evaluation, also draw its first episode to "
        "DIR/gifs/episode_XXXXXX.gif",
    )
    train.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help="train options from a YAML (or JSON) file: flat options by name (lr_actor: 0.001) "
        "or a whole config as --print-config shows it; flags given as well override it",
    )
    train.add_argument(
        "--print-config",
        action="store_true",
        help="print the resolved config (the config.json it would write) and exit",
    )
    train.add_argument(
        "--paper-hparams",
        action="store_true",
        help="the paper's Table 2 values where the learner has them (lr 0.01, gamma 0.95, "
        "hidden 64), before the other options; for PPO and DQN, whose defaults differ",
    )
    train.add_argument(
        "--preset",
        default=None,
        choices=tuple(LEARNER_PRESETS),
        help="named learner settings beside the paper's defaults, before the other options "
        "(an explicit flag overrides them): tuned = the DDPG family's settings from "
        f"results/ddpg_tuned.md ({describe('tuned')})",
    )
    if command in (None, "train"):
        from mad3pg.env.tracking import TrackingConfig
        from mad3pg.training.config import TrainConfig

        _add_config_options(train, TrainConfig, "run", skip=("env", "learner"))
        _add_config_options(train, TrackingConfig, "task (SPEC §1-4)")
        _add_motion_options(train)
        _add_learner_options(train)
    train.set_defaults(handler=_train)

    evaluate = commands.add_parser(
        "evaluate",
        help="evaluate a run's final policy, writing eval.json",
        description="Run the policy of a finished run deterministically on a fixed set of "
        "episode starts and write tracking_reward (Table 3), episode_reward_mean and "
        "episode_reward_var (Table 4's E(r), D(r)), final_distance_mean and per-agent figures.",
    )
    evaluate.add_argument(
        "run_dir", help="the run folder, or a policy file (a record's actor.pt, policies/*.pt)"
    )
    evaluate.add_argument(
        "--episodes", type=int, default=None, help="evaluation episodes (default: the run's, 1000)"
    )
    evaluate.add_argument(
        "--seed",
        type=int,
        default=None,
        help="episode e starts from (seed, e) (default: the run's)",
    )
    evaluate.add_argument(
        "--out", default=None, help="JSON file (default: RUN_DIR/eval.json, or FILE.eval.json)"
    )
    evaluate.add_argument("--overwrite", action="store_true", help="replace a different eval.json")
    from mad3pg.env.links import COMM_OPTIONS
    from mad3pg.env.tracking import TrackingConfig

    _add_config_options(
        evaluate,
        TrackingConfig,
        "communication to evaluate under (default: the run's own; needs --out)",
        only=COMM_OPTIONS,
    )
    evaluate.set_defaults(handler=_evaluate)

    from mad3pg.reproduce.grid import PRESETS

    reproduce = commands.add_parser(
        "reproduce",
        help="rerun the paper's Tables 3 and 4 and draw Figures 3-7",
        description="Run the grid (Table 3: the five methods x {Dec-POMDP, POSG} on paper-n3; "
        "Table 4: the five methods x graphs A1-A4 on N = 5; the consensus law as a yardstick "
        "row) as ordinary run folders in DIR/runs, J at a time, skipping finished runs and "
        "resuming unfinished ones; then write DIR/report.md with the tables (mean and 95%% CI "
        "over seeds, the paper's numbers beside them), CSV/JSON copies, marl-eval JSON and "
        "the figures in DIR/figures.",
    )
    reproduce.add_argument("which", choices=("table3", "table4", "all"))
    reproduce.add_argument(
        "--seeds",
        type=int,
        default=None,
        help="seeds per method and cell (default: 3, or the preset's)",
    )
    reproduce.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="training episodes per run (default: 25000, or the preset's)",
    )
    reproduce.add_argument("--out", default="reproduction", help="output folder DIR")
    reproduce.add_argument("--jobs", type=int, default=1, help="runs at a time (processes)")
    reproduce.add_argument("--threads", type=int, default=1, help="torch threads per run")
    reproduce.add_argument(
        "--num-envs",
        type=int,
        default=None,
        help="env copies per run (E; default: each algorithm's own, 250 for MAD3PG, MADDPG and "
        "DDPG, 50 for PPO, DQN and the consensus law)",
    )
    reproduce.add_argument("--device", default="cpu", help="torch device of every run")
    reproduce.add_argument(
        "--keep-checkpoints",
        action="store_true",
        help="keep each finished run's checkpoint.pt (replay included, ~225 MB at N = 3), "
        "metrics.csv and policy snapshots; by default a finished run is compacted to a record "
        "of tens of kB (curve.csv binned from metrics.csv, actor.pt the final policy)",
    )
    reproduce.add_argument(
        "--preset",
        choices=tuple(PRESETS),
        default=None,
        help="a reduced grid: quick (the README's main job, about 10 minutes on 2 cores) or "
        "tiny (a seconds-long smoke test); or tuned: the DDPG family with the learner preset "
        "tuned (as train --preset tuned), Table 3's POSG column and Table 4, 5 seeds, into "
        "the same folder beside the faithful runs, which it reports as rows of their own",
    )
    _add_backend_options(reproduce)
    reproduce.set_defaults(handler=_reproduce)

    sweep = commands.add_parser(
        "sweep",
        help="train a grid over any train options from a YAML file",
        description="Train every combination of the file's grid (any mad3pg train option: "
        "algo, topology, seed, lr_actor, ...) plus its fixed options, as run folders "
        "OUT/runs/<GRAPH__REWARD__ALGO__seedS__HASH>, J at a time, skipping finished runs and "
        "resuming unfinished ones; then write OUT/summary.csv. See examples/sweep_*.yaml.",
    )
    sweep.add_argument("file", help="the sweep's YAML file (keys: out, jobs, threads, grid, fixed)")
    sweep.add_argument("--out", default=None, help="output folder (default: the file's out)")
    sweep.add_argument("--jobs", type=int, default=None, help="runs at a time")
    sweep.add_argument("--threads", type=int, default=None, help="torch threads per run")
    sweep.add_argument("--dry-run", action="store_true", help="list the runs and write nothing")
    _add_backend_options(sweep)
    sweep.set_defaults(handler=_sweep)

    plot = commands.add_parser(
        "plot",
        help="redraw a reproduction's report and figures from its run folders",
        description="Rewrite DIR/report.md, its tables and DIR/figures/*.png from DIR/runs "
        "alone (no training code is imported).",
    )
    plot.add_argument(
        "dir", help="a reproduction folder (holding runs/), or one run folder (-> DIR/curves.png)"
    )
    plot.set_defaults(handler=_plot)

    from mad3pg.env.links import FAILURE_SCOPES

    robustness = commands.add_parser(
        "robustness",
        help="evaluate trained policies over a grid of communication faults",
        description="Evaluate each run's final policy (a run folder, a compact record or a "
        "policy file) on its run's evaluation starts under each link failure rate (no range "
        "limit) and each communication range (no failures); write OUT/robustness.csv, .md "
        "(mean per method), .png (tracking reward and final distance against p and r, a line "
        "per method) and .json.",
    )
    robustness.add_argument("runs", nargs="+", help="run folders or policy files")
    robustness.add_argument(
        "--link-failure", type=_float_list, default=[], metavar="P,P,...",
        help="link failure rates to evaluate at, e.g. 0,0.1,0.2,0.4",
    )  # fmt: skip
    robustness.add_argument(
        "--comm-range", type=_float_list, default=[], metavar="R,R,...",
        help="communication ranges to evaluate at, e.g. 0.5,1.0",
    )  # fmt: skip
    robustness.add_argument(
        "--failure-scope", choices=FAILURE_SCOPES, default="step",
        help="failures drawn every step (default) or once per episode",
    )  # fmt: skip
    robustness.add_argument(
        "--episodes", type=int, default=None,
        help="evaluation episodes per setting (default: each run's final evaluation, 1000)",
    )  # fmt: skip
    robustness.add_argument("--out", default="robustness", help="output folder")
    robustness.add_argument("--overwrite", action="store_true", help="replace an earlier result")
    robustness.set_defaults(handler=_robustness)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in _COMMANDS else None)
    args = parser.parse_args(argv)
    args.command_line = " ".join(["mad3pg", *argv])
    try:
        return args.handler(args)
    except (ValueError, OSError, MemoryError, ImportError) as error:  # TopologyError, RunFileError,
        # SharedStorageError too; ImportError: an optional extra that is not installed
        print(f"mad3pg {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
