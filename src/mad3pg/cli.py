"""The ``mad3pg`` command line."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from mad3pg.env.target import TARGET_MOTIONS
from mad3pg.env.tracking import ACTION_MODES, TrackingEnv
from mad3pg.topology import TopologyError

# options of the config dataclasses that the train command does not expose as flags
_HIDDEN_OPTIONS = {"actions"}  # the algorithm decides the action mode


def _render(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise ValueError(f"--out must name a .png file, got {str(out)!r}")
    if out.exists() and not args.overwrite:
        raise ValueError(f"{str(out)!r} exists; pass --overwrite to replace it")
    env = TrackingEnv(args.topology, num_envs=1, target=args.target, actions=args.actions)
    generator = torch.Generator().manual_seed(args.seed)
    env.reset(seed=args.seed)
    trail, rewards = [env.pos[0].clone()], []
    for _ in range(env.episode_length):
        if env.discrete:
            actions = torch.randint(env.num_actions, env.action_shape, generator=generator)
        else:
            actions = torch.rand(env.action_shape, generator=generator) * 2 - 1
        _, _, _, _, info = env.step(actions)
        trail.append(env.pos[0].clone())
        rewards.append(info["private_reward"])
    tracking_reward = torch.stack(rewards).mean().item()
    from mad3pg.env.render import save_trajectory_plot

    title = (
        f"random policy on {env.topology.name}, seed {args.seed}: "
        f"tracking reward {tracking_reward:.3f}"
    )
    save_trajectory_plot(np.stack([p.numpy() for p in trail]), env.topology, out, title)
    print(f"wrote {out} (mean private reward per agent and step {tracking_reward:.4f})")
    return 0


def _field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass (the convention of our configs)."""
    body = ast.parse(inspect.getsource(cls)).body[0].body
    docs = {}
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


_TYPES = {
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
    if field.type == "bool":
        group.add_argument(
            flag, action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS, help=help_text
        )
    else:
        group.add_argument(
            flag,
            type=_TYPES[field.type],
            default=argparse.SUPPRESS,
            help=help_text,
            metavar=field.name.upper(),
        )


def _add_config_options(parser: argparse.ArgumentParser, cls, title: str, skip=()) -> None:
    group = parser.add_argument_group(title)
    docs = _field_docs(cls)
    for field in dataclasses.fields(cls):
        if field.name in skip or field.name in _HIDDEN_OPTIONS:
            continue
        _add_option(group, field, docs.get(field.name, ""), str(field.default))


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
    own.add("paper_hparams")
    return {k: v for k, v in vars(args).items() if k not in own}


def _train(args: argparse.Namespace) -> int:
    from mad3pg.training import train
    from mad3pg.training.config import config_from_options

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    options = _config_options(args)
    if args.resume:
        if args.out is None:
            raise ValueError("--resume needs --out DIR, the run folder to continue")
        if options or args.paper_hparams:
            names = sorted(options) + (["paper_hparams"] if args.paper_hparams else [])
            given = ", ".join("--" + name.replace("_", "-") for name in names)
            raise ValueError(f"--resume takes every option from DIR/config.json; drop {given}")
        config = None
    else:
        config = config_from_options(options, paper_hparams=args.paper_hparams)
    run_dir = train(
        config, args.out, resume=args.resume, overwrite=args.overwrite, progress=args.progress
    )
    result = json.loads((run_dir / "eval.json").read_text())
    print(
        f"wrote {run_dir}: tracking reward {result['tracking_reward']:.4f} over "
        f"{result['episodes']} evaluation episodes, {result['wall_seconds']:.0f} s"
    )
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from mad3pg.training import evaluate_run

    result, path = evaluate_run(
        args.run_dir, args.episodes, args.seed, out=args.out, overwrite=args.overwrite
    )
    print(
        f"wrote {path}: tracking reward {result['tracking_reward']:.4f}, "
        f"E(r) {result['episode_reward_mean']:.4g}, D(r) {result['episode_reward_var']:.3g}, "
        f"final distance {result['final_distance_mean']:.3f} ({result['episodes']} episodes)"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mad3pg",
        description="Multi-agent RL for distributed, partially observable target tracking.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    render = commands.add_parser(
        "render",
        help="draw one episode's trajectories to a PNG",
        description="Run one episode of a random policy and draw the trajectories "
        "(trackers in colour, target in red, graph links as grey arrows).",
    )
    render.add_argument("--out", default="random_episode.png", help="PNG file to write")
    render.add_argument(
        "--topology",
        default="paper-n3",
        help="preset (paper-n3, paper-n5-a1..a4), family with size (chain-5, ring-6, ...) "
        "or a JSON file {'A': [[...]], 'B': [...]} (default: paper-n3)",
    )
    render.add_argument("--seed", type=int, default=0, help="seed of env and policy")
    render.add_argument(
        "--target", default="maneuvering", choices=tuple(TARGET_MOTIONS), help="target motion"
    )
    render.add_argument("--actions", default="continuous", choices=ACTION_MODES)
    render.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    render.set_defaults(handler=_render)

    from mad3pg.env.tracking import TrackingConfig
    from mad3pg.training.config import TrainConfig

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
    _add_config_options(train, TrainConfig, "run", skip=("env", "learner"))
    train.add_argument(
        "--paper-hparams",
        action="store_true",
        help="the paper's Table 2 values where the learner has them (lr 0.01, gamma 0.95, "
        "hidden 64), before the other options; for PPO and DQN, whose defaults differ",
    )
    _add_config_options(train, TrackingConfig, "task (SPEC §1-4)")
    _add_learner_options(train)
    train.set_defaults(handler=_train)

    evaluate = commands.add_parser(
        "evaluate",
        help="evaluate a run's final policy, writing eval.json",
        description="Run the policy of a finished run deterministically on a fixed set of "
        "episode starts and write tracking_reward (Table 3), episode_reward_mean and "
        "episode_reward_var (Table 4's E(r), D(r)), final_distance_mean and per-agent figures.",
    )
    evaluate.add_argument("run_dir", help="the run folder")
    evaluate.add_argument(
        "--episodes", type=int, default=None, help="evaluation episodes (default: the run's, 1000)"
    )
    evaluate.add_argument(
        "--seed",
        type=int,
        default=None,
        help="episode e starts from (seed, e) (default: the run's)",
    )
    evaluate.add_argument("--out", default=None, help="JSON file (default: RUN_DIR/eval.json)")
    evaluate.add_argument("--overwrite", action="store_true", help="replace a different eval.json")
    evaluate.set_defaults(handler=_evaluate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except (ValueError, TopologyError, FileNotFoundError) as error:
        print(f"mad3pg {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
