"""``mad3pg sweep FILE.yaml``: a grid over any ``mad3pg train`` options, run as ordinary run
folders ``OUT/runs/<run_name>`` by the local executor that ``reproduce`` uses (finished runs
skipped, unfinished ones resumed), with ``OUT/summary.csv`` at the end.

The file::

    out: sweeps/critics          # the output folder (``--out`` overrides)
    jobs: 2                      # runs at a time (``--jobs`` overrides)
    threads: 1                   # torch threads per run
    grid:                        # every combination of these
      algo: [mad3pg, maddpg]
      topology: [tree-10, chain-20]
      seed: [0, 1, 2]
    fixed:                       # the same for every run
      episodes: 25000

Unknown keys, and options or values that ``mad3pg train`` would refuse, are refused with the
key named before anything is written.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from mad3pg.documents import read_document
from mad3pg.files import FolderLock, atomic_write_text, csv_text
from mad3pg.options import require_integer
from mad3pg.training import TrainConfig, run_name
from mad3pg.training.config import config_from_options

SWEEP_KEYS = ("out", "jobs", "threads", "grid", "fixed")
MAX_RUNS = 10_000  # checking a run's config takes a few ms: 10,000 take about half a minute


@dataclass(frozen=True)
class Sweep:
    grid: dict[str, list]
    fixed: dict[str, object]
    out: str | None = None
    jobs: int = 1
    threads: int = 1

    @property
    def size(self) -> int:
        return math.prod(len(values) for values in self.grid.values())

    def runs(self, out: Path, max_runs: int = MAX_RUNS) -> dict[Path, TrainConfig]:
        """Run folder -> config, one per combination of the grid's values (all checked; a
        few ms each, so a grid above ``max_runs`` is refused before any is built, and a long
        check shows its progress on stderr)."""
        if self.size > max_runs:
            raise ValueError(
                f"the grid makes {self.size:,} runs, more than --max-runs {max_runs:,}; "
                "shrink it, or raise --max-runs"
            )
        names, values = list(self.grid), list(self.grid.values())
        runs: dict[Path, TrainConfig] = {}
        shown = time.monotonic()
        for count, combination in enumerate(itertools.product(*values), 1):
            options = {**self.fixed, **dict(zip(names, combination))}
            try:
                config = config_from_options(options)
            except ValueError as error:
                raise ValueError(f"sweep run {dict(zip(names, combination))}: {error}") from None
            run_dir = out / "runs" / run_name(config)
            if run_dir in runs:  # two spellings of one config would train it once, not twice
                raise ValueError(f"sweep run {dict(zip(names, combination))} repeats the run "
                                 f"{run_dir.name} of another combination")  # fmt: skip
            runs[run_dir] = config
            if time.monotonic() - shown > 2:
                print(f"checked {count:,} of {self.size:,} runs", file=sys.stderr, flush=True)
                shown = time.monotonic()
        return runs


def load_sweep(path: str | Path) -> Sweep:
    path = Path(path)
    data = read_document(path, str(path))
    if not isinstance(data, dict):
        raise ValueError(f"{path} must hold a mapping with the keys {', '.join(SWEEP_KEYS)}")
    unknown = sorted(set(data) - set(SWEEP_KEYS))
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {', '.join(unknown)}; the keys are "
                         f"{', '.join(SWEEP_KEYS)}")  # fmt: skip
    grid, fixed = data.get("grid") or {}, data.get("fixed") or {}
    if not isinstance(grid, dict) or not isinstance(fixed, dict):
        raise ValueError(f"{path}: grid and fixed must be mappings of option: value(s)")
    for name, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ValueError(f"{path}: grid.{name} must be a non-empty list, got {values!r}")
    # names as options spell them (lr-actor -> lr_actor) before any comparison of names
    clean, fixed = _option_names(grid, path, "grid"), _option_names(fixed, path, "fixed")
    both = sorted(set(clean) & set(fixed))
    if both:
        raise ValueError(f"{path}: {', '.join(both)} both in grid and fixed")
    for name in ("jobs", "threads"):
        require_integer(data.get(name, 1), f"{path}: {name}")
    if not isinstance(data.get("out", ""), str):
        raise ValueError(f"{path}: out must be a folder name, got {data['out']!r}")
    return Sweep(clean, fixed, data.get("out"), data.get("jobs", 1), data.get("threads", 1))


def _option_names(mapping: dict, path: Path, where: str) -> dict:
    """``mapping`` keyed by option names (hyphens as underscores); two keys naming one option
    are refused, not silently merged."""
    named: dict = {}
    for key, value in mapping.items():
        name = str(key).replace("-", "_")
        if name in named:
            raise ValueError(f"{path}: {where} names option {name} twice")
        named[name] = value
    return named


def write_summary(out: Path, sweep: Sweep, runs: dict[Path, TrainConfig]) -> Path:
    """``OUT/summary.csv``: a row per run, its swept options and final tracking reward."""
    rows = [["run", *sweep.grid, "tracking_reward", "wall_seconds"]]
    for run_dir, config in runs.items():
        result = json.loads((run_dir / "eval.json").read_text())
        flat = {**config.to_dict(), **config.to_dict()["env"], **config.to_dict()["learner"]}
        swept = [flat.get(name) if name != "topology" else config.graph.name for name in sweep.grid]
        rows.append([run_dir.name, *swept, result["tracking_reward"], result["wall_seconds"]])
    with FolderLock(out):
        atomic_write_text(out / "summary.csv", csv_text(rows))
    return out / "summary.csv"


def sweep_arguments(parser: argparse.ArgumentParser) -> None:
    from mad3pg.reproduce.commands import backend_arguments

    parser.description = (
        "Train every combination of the file's grid (any mad3pg train option: algo, topology, "
        "seed, lr_actor, ...) plus its fixed options, as run folders "
        "OUT/runs/<GRAPH__REWARD__ALGO__seedS__HASH>, J at a time, skipping finished runs and "
        "resuming unfinished ones; then write OUT/summary.csv. See examples/sweep_*.yaml."
    )
    add = parser.add_argument
    add("file", help="the sweep's YAML file (keys: out, jobs, threads, grid, fixed)")
    add("--out", default=None, help="output folder (default: the file's out)")
    add("--jobs", type=int, default=None, help="runs at a time")
    add("--threads", type=int, default=None, help="torch threads per run")
    add("--dry-run", action="store_true", help="list the runs and write nothing")
    add("--max-runs", type=int, default=MAX_RUNS,
        help=f"refuse a grid of more runs than this (default {MAX_RUNS:,})")  # fmt: skip
    backend_arguments(parser)


def sweep_command(args: argparse.Namespace) -> int:
    from mad3pg.reproduce.commands import check_backend
    from mad3pg.training.executor import RunsFailedError, execute_runs

    check_backend(args)
    sweep = load_sweep(args.file)
    out = Path(args.out or sweep.out or Path("sweeps") / Path(args.file).stem)
    jobs = sweep.jobs if args.jobs is None else args.jobs  # --jobs 0 is refused, not ignored
    threads = sweep.threads if args.threads is None else args.threads
    for name, value in (("--jobs", jobs), ("--threads", threads), ("--max-runs", args.max_runs)):
        if value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value}")
    runs = sweep.runs(out, args.max_runs)  # every config checked before anything is written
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
