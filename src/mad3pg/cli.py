"""The ``mad3pg`` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from mad3pg.env.target import TARGET_MOTIONS
from mad3pg.env.tracking import ACTION_MODES, TrackingEnv
from mad3pg.topology import TopologyError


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
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except (ValueError, TopologyError) as error:
        print(f"mad3pg {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
