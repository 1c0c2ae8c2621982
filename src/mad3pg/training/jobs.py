"""One job of the executor: a run brought to its end in a worker process, then recorded
(``mad3pg.training.records``); and the driver's live progress over many jobs."""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from mad3pg.training.config import TrainConfig
from mad3pg.training.loop import run
from mad3pg.training.records import compact_run, write_trajectories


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


class Progress:
    """The grid's live progress: one log line per finished or failed run."""

    def __init__(self, total: int, jobs: int, log) -> None:
        self.total, self.jobs, self.log = total, jobs, log
        self.done: list[dict] = []
        self.failed: list[str] = []
        self.started = time.perf_counter()

    def report(self, name: str, result: dict | None, error: BaseException | None = None) -> None:
        if error:
            self.failed.append(name)
            what = f"failed: {type(error).__name__}: {error}"
        else:
            assert result is not None  # a run that raised nothing returned its eval.json
            self.done.append(result)
            what = f"tracking reward {result['tracking_reward']:.4f}, {result['seconds']:.0f} s"
        elapsed = time.perf_counter() - self.started
        finished = len(self.done) + len(self.failed)
        left = self.total - finished
        eta = elapsed / finished * left  # wall time per finished run so far
        self.log(
            f"[{len(self.done)} done, {min(self.jobs, left)} running, {len(self.failed)} failed "
            f"of {self.total}] {name}: {what} (elapsed {elapsed:.0f} s, about {eta:.0f} s left)"
        )
