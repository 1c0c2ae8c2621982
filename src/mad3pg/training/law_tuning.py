"""``mad3pg tune-law``: a local law's gains for one graph, found on training starts and
written to a JSON file with the ``train`` options that use them: the law itself and a
residual learner started at it, the study's best learner from N = 20 to 100
(``results/learning_at_scale.md``).

``--family consensus`` (the default) grid-searches the consensus law's (K_p, K_d[, c])
(``consensus.tune_gains``; the law: ``--gain-p``, ``--gain-d``); ``--family linear`` runs the
cross-entropy search over the linear local law's 7 gains, 8 with ``--contact-gain``
(``consensus.search_linear_gains``; the law: ``--linear-gains``), the best distributed policy
the study found on the undirected graphs (``results/linear_laws_contacts.md``)."""

from __future__ import annotations

import argparse
import itertools
import math
from pathlib import Path

from mad3pg.algorithms.consensus import (
    LINEAR_GAINS,
    LINEAR_SEARCH,
    TUNING_CONTACT_COMPENSATIONS,
    TUNING_GAINS_D,
    TUNING_GAINS_P,
    search_linear_gains,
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


FAMILIES = ("consensus", "linear")


def tune_law_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Choose a local law's gains for a graph on training starts: the consensus law's "
        "(K_p, K_d, and with --contact-compensations the weight c of its answer to the "
        "observed contact force), every combination of a grid; or with --family linear the "
        "linear local law's 7 gains (8 with --contact-gain) by a cross-entropy search. The best "
        "is written to a JSON file with the train options that use it."
    )
    add = parser.add_argument
    add("--topology", required=True, help=TOPOLOGY_HELP)
    add("--family", choices=FAMILIES, default="consensus",
        help="consensus: grid search of (K_p, K_d[, c]); linear: cross-entropy search of the "
        "linear local law (train's --linear-gains)")  # fmt: skip
    add("--starts", type=int, default=None,
        help="episode starts each candidate is scored on (default: 200 for consensus, 100 "
        "for linear)")  # fmt: skip
    add("--seed", type=int, default=0,
        help="episode e starts from (seed, e), and the linear search's draws; keep it off "
        "the evaluation seed (1000000) so that the law's evaluation stays held-out")  # fmt: skip
    consensus = parser.add_argument_group("--family consensus")
    consensus.add_argument("--gains-p", type=float, nargs="+", default=None, metavar="K_P",
                           help=f"default: {list(TUNING_GAINS_P)}")  # fmt: skip
    consensus.add_argument("--gains-d", type=float, nargs="+", default=None, metavar="K_D",
                           help=f"default: {list(TUNING_GAINS_D)}")  # fmt: skip
    consensus.add_argument(
        "--contact-compensations", type=float, nargs="*", default=None, metavar="C",
        help="also search the weight c of the law's answer to the observed contact force "
        f"(train's --contact-compensation) over these; given alone, over "
        f"{list(TUNING_CONTACT_COMPENSATIONS)}")  # fmt: skip
    linear = parser.add_argument_group("--family linear")
    linear.add_argument("--contact-gain", action="store_true",
                        help="an eighth gain c on the action that cancels the observed "
                        "neighbours' contact force")  # fmt: skip
    for name, value in LINEAR_SEARCH.items():
        linear.add_argument(f"--{name}", type=int, default=None, help=f"default: {value}")
    linear.add_argument("--start-gains", type=_gain_list, default=None, metavar="G1,...",
                        help="start from these gains instead of the consensus law's (7, or 8 "
                        "with --contact-gain; write --start-gains=-0.5,... when the first is "
                        "negative), such as those a search on a smaller graph found")  # fmt: skip
    linear.add_argument("--spread", type=float, default=None,
                        help="scale the first draws' spread (default 1; below 1: search close "
                        "to the start)")  # fmt: skip
    add(
        "--out",
        default=None,
        help="JSON file (default: runs/TOPOLOGY__tuned-law.json, __linear-law.json for linear)",
    )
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
    linear = args.family == "linear"
    # checked before anything runs: another family's options, sizes, negative gains
    sizes, grid = (_linear_search(args), {}) if linear else ({}, _grid(args))
    starts = args.starts if args.starts is not None else 100 if linear else 200
    if starts < 1:
        raise ValueError(f"--starts must be a positive integer, got {starts}")
    stem = "linear-law" if linear else "tuned-law"
    out = Path(args.out or f"runs/{_file_name(args.topology)}__{stem}.json")
    if out.exists() and not args.overwrite:
        raise ValueError(f"{out} exists; choose another --out or pass --overwrite")
    set_threads(args.threads)
    if linear:  # the start, then each iteration's population
        total = 1 + sizes["iterations"] * sizes["population"]
    else:
        total = len(grid["gains_p"]) * len(grid["gains_d"]) * max(len(grid["c"]), 1)
    ticks = itertools.count(1)
    with RunProgress(total, 0, f"tune-law {args.topology}", args.progress,
                     unit="law", noun="law") as bar:  # fmt: skip
        tick = lambda _: bar.update(next(ticks))  # noqa: E731
        if linear:
            spread = 1.0 if args.spread is None else args.spread
            found = search_linear_gains(
                topology, env_config, starts, args.seed, args.contact_gain,
                sizes["iterations"], sizes["population"], sizes["elites"], tick,
                args.start_gains, spread,
            )  # fmt: skip
            names = [*LINEAR_GAINS, *["c"] * args.contact_gain]
            found = {"linear_gains": found.pop("linear_gains"), "gain_names": names,
                     "search": {**sizes, "start_gains": args.start_gains, "spread": spread},
                     **found}  # fmt: skip
        else:
            found = tune_gains(topology, env_config, starts, args.seed, grid["gains_p"],
                               grid["gains_d"], grid["c"], tick)  # fmt: skip
            found["tracking_reward"] = found["grid"][0]["tracking_reward"]
    result = {"topology": args.topology, "family": args.family, "starts": starts,
              "seed": args.seed, "env": env_options, **found,
              "train_options": train_options(args.topology, env_options, found)}  # fmt: skip
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json_text(result, str(out)))  # strict JSON, never half-written
    print(summary(result, out))
    return 0


def _given(args: argparse.Namespace, names: tuple[str, ...]) -> list[str]:
    """The flags among ``names`` given on the command line (None or False: left out)."""
    return ["--" + n.replace("_", "-") for n in names
            if getattr(args, n) is not None and getattr(args, n) is not False]  # fmt: skip


def _grid(args: argparse.Namespace) -> dict[str, list[float]]:
    """The consensus law's grid (``tune_gains``' arguments), its values checked:
    a grid that would fail or mean nothing is refused before it starts."""
    if given := _given(args, ("contact_gain", *LINEAR_SEARCH, "start_gains", "spread")):
        raise ValueError(f"{', '.join(given)} not for --family consensus")
    grid = {"gains_p": args.gains_p or list(TUNING_GAINS_P),
            "gains_d": args.gains_d or list(TUNING_GAINS_D),
            "c": list(_compensations(args))}  # fmt: skip
    for name, values in grid.items():
        negative = [v for v in values if not v >= 0]  # NaN too
        if negative:
            flag = "--contact-compensations" if name == "c" else "--" + name.replace("_", "-")
            raise ValueError(f"{flag} must be non-negative, got {negative[0]}")
    return grid


def _linear_search(args: argparse.Namespace) -> dict[str, int]:
    """The cross-entropy search's sizes, checked."""
    if given := _given(args, ("gains_p", "gains_d", "contact_compensations")):
        raise ValueError(f"{', '.join(given)} not for --family linear")
    search = {k: v if getattr(args, k) is None else getattr(args, k)
              for k, v in LINEAR_SEARCH.items()}  # fmt: skip
    if search["iterations"] < 1:
        raise ValueError(f"--iterations must be positive, got {search['iterations']}")
    if not 2 <= search["elites"] <= search["population"]:  # two or more: a spread to refit
        raise ValueError(f"--elites must be in 2..--population ({search['population']}), got "
                         f"{search['elites']}")  # fmt: skip
    count = len(LINEAR_GAINS) + args.contact_gain
    if args.start_gains is not None and len(args.start_gains) != count:
        raise ValueError(f"--start-gains takes {count} gains"
                         f"{' with --contact-gain' if args.contact_gain else ''}, got "
                         f"{len(args.start_gains)}")  # fmt: skip
    if args.spread is not None and not args.spread > 0:  # NaN too
        raise ValueError(f"--spread must be positive, got {args.spread}")
    return search


def _gain_list(text: str) -> list[float]:
    """``g1,g2,...`` -> floats, each finite."""
    try:
        gains = [float(part) for part in text.split(",")]
    except ValueError:
        gains = [math.nan]
    if not all(math.isfinite(g) for g in gains):
        raise argparse.ArgumentTypeError(f"takes comma-separated finite numbers, got {text!r}")
    return gains


def _compensations(args: argparse.Namespace) -> tuple[float, ...]:
    """The values of c to search: none (the law of the paper's model), or the flag's."""
    if args.contact_compensations is None:
        return ()
    return tuple(args.contact_compensations) or TUNING_CONTACT_COMPENSATIONS


def _file_name(topology: str) -> str:
    """A topology option as a file name part: a JSON file's stem."""
    return Path(topology).stem if topology.endswith(".json") else topology


def train_options(topology: str, env_options: dict, gains: dict) -> dict[str, list[str]]:
    """The ``train`` options that run the law found, and that start a residual learner at
    it, on the task it was tuned for."""
    task = ["--topology", topology]
    for name, value in env_options.items():
        task += ["--" + name.replace("_", "-"), str(value)]
    if "linear_gains" in gains:
        # repr: the exact floats; one token: a list led by a negative gain would read as a flag
        joined = ",".join(repr(g) for g in gains["linear_gains"])
        law, start = [f"--linear-gains={joined}"], [f"--law-linear-gains={joined}"]
    else:
        law = ["--gain-p", str(gains["gain_p"]), "--gain-d", str(gains["gain_d"])]
        start = ["--law-gain-p", str(gains["gain_p"]), "--law-gain-d", str(gains["gain_d"])]
    if "contact_compensation" in gains:
        law += ["--contact-compensation", str(gains["contact_compensation"])]
        start += ["--law-contact-compensation", str(gains["contact_compensation"])]
    return {"law": ["--algo", "consensus", *task, *law],
            "residual": [*RESIDUAL_OPTIONS, *task, *start]}  # fmt: skip


def summary(result: dict, out: Path) -> str:
    if "linear_gains" in result:
        gains = "gains " + ", ".join(f"{g:.3g}" for g in result["linear_gains"])
        searched = f"a cross-entropy search ({result['search']['iterations']} iterations)"
    else:
        gains = f"K_p {result['gain_p']}, K_d {result['gain_d']}"
        if "contact_compensation" in result:
            gains += f", c {result['contact_compensation']}"
        searched = f"{len(result['grid'])}"
    return "\n".join([
        f"best of {searched} on {result['starts']} starts (seed {result['seed']}): "
        f"{gains}, tracking reward {result['tracking_reward']:.5f}",
        f"wrote {out}",
        "the law:             mad3pg train " + " ".join(result["train_options"]["law"]),
        "a residual on it:    mad3pg train " + " ".join(result["train_options"]["residual"]),
    ])  # fmt: skip
