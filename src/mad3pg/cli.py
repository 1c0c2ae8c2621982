"""The ``mad3pg`` command line: a table of commands. Each command's flags and logic live in the
module of the code it runs, as ``<name>_arguments(parser)`` and ``<name>_command(args)``;
a command's module is imported only when that command runs (``plot`` never imports the
training code), and options made from config dataclasses come from ``mad3pg.flags``."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# name -> (the module holding its arguments and command, the line `mad3pg --help` shows)
COMMANDS: dict[str, tuple[str, str]] = {
    "render": (
        "mad3pg.training.commands",
        "draw one episode (a run's policy, or a random one) to a PNG or an animated GIF",
    ),
    "train": (
        "mad3pg.training.commands",
        "train one run (MAD3PG, MADDPG, DDPG, PPO, DQN or the consensus law)",
    ),
    "evaluate": ("mad3pg.training.commands", "evaluate a run's final policy, writing eval.json"),
    "reproduce": (
        "mad3pg.reproduce.commands",
        "rerun the paper's Tables 3 and 4 and draw Figures 3-7",
    ),
    "tune-law": (
        "mad3pg.training.law_tuning",
        "choose the consensus law's gains for a graph (a grid search on training starts)",
    ),
    "sweep": ("mad3pg.sweep", "train a grid over any train options from a YAML file"),
    "plot": (
        "mad3pg.reproduce.commands",
        "redraw a reproduction's report and figures from its run folders",
    ),
    "robustness": (
        "mad3pg.robustness",
        "evaluate trained policies over a grid of communication faults",
    ),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; given the command about to run, only that command's flags
    are built (and only its module imported)."""
    parser = argparse.ArgumentParser(
        prog="mad3pg",
        description="Multi-agent RL for distributed, partially observable target tracking.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        subparser = commands.add_parser(name, help=help_text)
        if command in (None, name):
            module = importlib.import_module(module_name)
            function = name.replace("-", "_")
            getattr(module, f"{function}_arguments")(subparser)
            subparser.set_defaults(handler=getattr(module, f"{function}_command"))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS else None)
    args = parser.parse_args(argv)
    args.command_line = " ".join(["mad3pg", *argv])
    try:
        return args.handler(args)
    except (ValueError, OSError, MemoryError, ImportError) as error:  # TopologyError, RunFileError,
        # SharedStorageError too; ImportError: an optional extra that is not installed
        message = str(error) or {MemoryError: "out of memory"}.get(type(error), repr(error))
        print(f"mad3pg {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM during a grid: its workers were stopped
        print(f"mad3pg {args.command}: stopped; run it again to resume from the last "
              "checkpoints", file=sys.stderr)  # fmt: skip
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
