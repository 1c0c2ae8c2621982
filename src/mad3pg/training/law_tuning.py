"""``mad3pg tune-law``: the consensus law's gains for one graph, by grid search on training
starts (``consensus.tune_gains``), written to a JSON file with the ``train`` options that
use them: the law itself (``--gain-p``, ``--gain-d``) and a residual learner started at it
(``--law-gain-p``, ``--law-gain-d``), the study's best learner from N = 20 to 100
(``results/learning_at_scale.md``)."""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

from mad3pg.algorithms.consensus import (
    TUNING_CONTACT_COMPENSATIONS,
    TUNING_GAINS_D,
    TUNING_GAINS_P,
    tune_gains,
)
from mad3pg.env.target import TARGET_MOTIONS
from mad3pg.env.tracking import TrackingConfig
from mad3pg.files import atomic_write_text, json_text
from mad3pg.flags import add_dataclass_flags, add_shared_flags
from mad3pg.topology import resolve_topology
from mad3pg.training.commands import TOPOLOGY_HELP, set_threads
from mad3pg.training.progress import RunProgress

# the residual PPO the study found best at N = 20-100 (learning_at_scale.py's quiet residual)
RESIDUAL_OPTIONS = ("--algo", "ppo", "--share-params", "--residual-law", "--log-std-init",
                    "-2.3", "--entropy-coef", "0")  # fmt: skip


def tune_law_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Choose the consensus law's gains for a graph (K_p, K_d, and with "
        "--contact-compensations the weight c of its answer to the observed contact force): "
        "every combination on the same training starts, the best written to a JSON file with "
        "the train options that use it."
    )
    add = parser.add_argument
    add("--topology", required=True, help=TOPOLOGY_HELP)
    add("--starts", type=int, default=200, help="episode starts each combination is scored on")
    add("--seed", type=int, default=0,
        help="episode e starts from (seed, e); keep it off the evaluation seed (1000000) so "
        "that the tuned law's evaluation stays held-out")  # fmt: skip
    add("--gains-p", type=float, nargs="+", default=list(TUNING_GAINS_P), metavar="K_P")
    add("--gains-d", type=float, nargs="+", default=list(TUNING_GAINS_D), metavar="K_D")
    add("--contact-compensations", type=float, nargs="*", default=None, metavar="C",
        help="also search the weight c of the law's answer to the observed contact force "
        f"(train's --contact-compensation) over these; given alone, over "
        f"{list(TUNING_CONTACT_COMPENSATIONS)}")  # fmt: skip
    add("--out", default=None, help="JSON file (default: runs/TOPOLOGY__tuned-law.json)")
    add("--overwrite", action="store_true", help="replace an existing --out")
    add("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    add("--progress", action=argparse.BooleanOptionalAction, default=None,
        help="progress bar (default: on a terminal, else a line every 20 s)")  # fmt: skip
    task = parser.add_argument_group("task (the env options of the runs to come)")
    add_dataclass_flags(task, TrackingConfig, skip=("actions", "target_options"))
    motions = {name: motion.Params for name, motion in TARGET_MOTIONS.items()}
    add_shared_flags(parser.add_argument_group("target motion"), motions)


def tune_law_command(args: argparse.Namespace) -> int:
    topology = resolve_topology(args.topology)
    env_options = {k: v for k, v in vars(args).items() if k in TrackingConfig.option_names()}
    env_config = TrackingConfig.from_options(**env_options)
    searched = _compensations(args)
    _check_search(args, searched)
    out = Path(args.out or f"runs/{_file_name(args.topology)}__tuned-law.json")
    if out.exists() and not args.overwrite:
        raise ValueError(f"{out} exists; choose another --out or pass --overwrite")
    set_threads(args.threads)
    total = len(args.gains_p) * len(args.gains_d) * max(len(searched), 1)
    ticks = itertools.count(1)
    with RunProgress(total, 0, f"tune-law {args.topology}", args.progress,
                     unit="law", noun="law") as bar:  # fmt: skip
        found = tune_gains(topology, env_config, args.starts, args.seed, args.gains_p,
                           args.gains_d, searched, lambda _: bar.update(next(ticks)))  # fmt: skip
    result = {"topology": args.topology, "starts": args.starts, "seed": args.seed,
              "env": env_options, **found, "tracking_reward": found["grid"][0]["tracking_reward"],
              "train_options": train_options(args.topology, env_options, found)}  # fmt: skip
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json_text(result, str(out)))  # strict JSON, never half-written
    print(summary(result, out))
    return 0


def _compensations(args: argparse.Namespace) -> tuple[float, ...]:
    """The values of c to search: none (the law of the paper's model), or the flag's."""
    if args.contact_compensations is None:
        return ()
    return tuple(args.contact_compensations) or TUNING_CONTACT_COMPENSATIONS


def _check_search(args: argparse.Namespace, searched: tuple[float, ...]) -> None:
    """Refuse a search that would fail or mean nothing, before it starts."""
    if args.starts < 1:
        raise ValueError(f"--starts must be a positive integer, got {args.starts}")
    for flag, values in (("--gains-p", args.gains_p), ("--gains-d", args.gains_d),
                         ("--contact-compensations", searched)):  # fmt: skip
        negative = [v for v in values if not v >= 0]  # NaN too
        if negative:
            raise ValueError(f"{flag} must be non-negative, got {negative[0]}")


def _file_name(topology: str) -> str:
    """A topology option as a file name part: a JSON file's stem."""
    return Path(topology).stem if topology.endswith(".json") else topology


def train_options(topology: str, env_options: dict, gains: dict) -> dict[str, list[str]]:
    """The ``train`` options that run the tuned law, and that start a residual learner at
    it, on the task it was tuned for."""
    task = ["--topology", topology]
    for name, value in env_options.items():
        task += ["--" + name.replace("_", "-"), str(value)]
    law = ["--gain-p", str(gains["gain_p"]), "--gain-d", str(gains["gain_d"])]
    start = ["--law-gain-p", str(gains["gain_p"]), "--law-gain-d", str(gains["gain_d"])]
    if "contact_compensation" in gains:
        law += ["--contact-compensation", str(gains["contact_compensation"])]
        start += ["--law-contact-compensation", str(gains["contact_compensation"])]
    return {"law": ["--algo", "consensus", *task, *law],
            "residual": [*RESIDUAL_OPTIONS, *task, *start]}  # fmt: skip


def summary(result: dict, out: Path) -> str:
    gains = f"K_p {result['gain_p']}, K_d {result['gain_d']}"
    if "contact_compensation" in result:
        gains += f", c {result['contact_compensation']}"
    return "\n".join([
        f"best of {len(result['grid'])} on {result['starts']} starts (seed {result['seed']}): "
        f"{gains}, tracking reward {result['tracking_reward']:.5f}",
        f"wrote {out}",
        "the law:             mad3pg train " + " ".join(result["train_options"]["law"]),
        "a residual on it:    mad3pg train " + " ".join(result["train_options"]["residual"]),
    ])  # fmt: skip
