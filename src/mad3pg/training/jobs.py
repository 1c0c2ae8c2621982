"""One job of the executor: a run brought to its end in a worker process, then recorded
(``mad3pg.training.records``). The driver's live progress over many jobs is
``mad3pg.training.progress.Progress``, imported here for the backends."""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from mad3pg.training.config import TrainConfig
from mad3pg.training.loop import run
from mad3pg.training.progress import Progress
from mad3pg.training.records import compact_run, write_trajectories

__all__ = ["Progress", "execute_job"]


def execute_job(
    folder: str, config_dict: dict, state: str, threads: int, keep_checkpoints: bool
) -> dict:
    """One run in a worker process (also called in-process when J = 1)."""
    torch.set_num_threads(threads)
    run_dir, config = Path(folder), TrainConfig.from_dict(config_dict)
    started = time.perf_counter()
    if state != "new":  # run_state checked it is this run (it may have moved device)
        config = TrainConfig.load(run_dir / "config.json")
    run(config, run_dir)  # starts, resumes, or finds it finished
    if (run_dir / "policies").exists():  # not yet compacted
        write_trajectories(run_dir)
        if not keep_checkpoints:
            compact_run(run_dir)  # a kill here: the next reproduce compacts it
    result = json.loads((run_dir / "eval.json").read_text())
    return {"run": run_dir.name, "seconds": time.perf_counter() - started, **result}
