"""The executor of ``reproduce``, ``sweep`` and the experiments: many run folders brought to
their end, J at a time in local worker processes or as Ray tasks
(``mad3pg.training.ray_backend``), finished runs skipped and unfinished ones resumed, so an
interrupted grid resumes."""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

from mad3pg.training.config import TrainConfig
from mad3pg.training.jobs import execute_job
from mad3pg.training.progress import STATUS_SECONDS, Plan, Progress
from mad3pg.training.run_folder import flat_options


def run_state(run_dir: Path, config: TrainConfig) -> str:
    """``finished``, ``unfinished`` (a checkpoint to resume), ``new``; a folder holding another
    config is refused, so a reproduction never overwrites a different run."""
    saved = run_dir / "config.json"
    if not saved.exists():
        return "new"
    before = flat_options(TrainConfig.load(saved).to_dict())
    now = flat_options(config.to_dict())
    differences = [
        f"{key}: {before.get(key)!r} (saved) vs {now.get(key)!r}"
        for key in sorted(set(before) | set(now))
        if key != "device" and before.get(key) != now.get(key)  # a run may move device
    ]
    if differences:
        raise ValueError(
            f"{run_dir} holds a run with another config ({'; '.join(differences)}); "
            "move it away or use another --out"
        )
    if (run_dir / "eval.json").exists() and (run_dir / "trajectories.json").exists():
        return "finished"
    if (run_dir / "eval.json").exists() or (run_dir / "checkpoint.pt").exists():
        return "unfinished"
    return "new"


BACKENDS = ("local", "ray")


def execute_runs(
    runs: dict[Path, TrainConfig],
    *,
    jobs: int = 1,
    threads: int = 1,
    keep_checkpoints: bool = False,
    log=print,
    backend: str = "local",
    ray_address: str | None = None,
    retries: int = 2,
    progress_every: float = STATUS_SECONDS,
) -> list[dict]:
    """The executor of ``reproduce`` and ``sweep``: bring every run folder -> config to its
    end, the costliest first; finished runs are skipped, unfinished ones resumed, a folder
    holding another config is refused before any starts. ``backend="local"``: J worker
    processes here; ``"ray"``: one Ray task per run (``mad3pg.training.ray_backend``), a dead
    worker's task retried up to ``retries`` times. Logs one line per finished run with done /
    running / failed counts and the time left, and between them, at least every
    ``progress_every`` seconds, each running run's episodes (a bar instead on a terminal).
    Returns what each run reported; a failed run is logged and re-raised at the end."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if backend == "ray":
        from mad3pg.training.ray_backend import require_ray

        require_ray()  # before any folder is touched
    todo = _jobs_to_run(runs, threads, keep_checkpoints, log)
    where = "on Ray" if backend == "ray" else f"{jobs} at a time"
    log(
        f"{len(runs) - len(todo)} of {len(runs)} runs already finished; {len(todo)} to run, "
        f"{where}, {threads} thread(s) each"
    )
    for run_dir in runs:
        run_dir.parent.mkdir(parents=True, exist_ok=True)
    plans = [Plan(Path(task[0]), runs[Path(task[0])].episodes, _cost(runs[Path(task[0])]))
             for task in todo]  # fmt: skip
    progress = Progress(len(todo), jobs, log, plans, every=progress_every)
    with progress.watching(), _terminate_as_interrupt():
        _execute(todo, progress, jobs, backend, ray_address, retries)
    if progress.failed:
        raise RunsFailedError(f"{len(progress.failed)} run(s) failed: {', '.join(progress.failed)}")
    return progress.done


def _execute(
    todo: list[tuple], progress: Progress, jobs: int, backend: str, ray_address, retries: int
) -> None:
    """Every job, each reported to ``progress`` as it ends."""
    if backend == "ray" and todo:
        from mad3pg.training.ray_backend import run_on_ray

        run_on_ray(todo, progress, jobs=jobs, address=ray_address, retries=retries)
    elif jobs == 1:
        for task in todo:
            try:
                progress.report(Path(task[0]).name, execute_job(*task))
            except Exception as failure:  # noqa: BLE001 - reported, then re-raised below
                progress.report(Path(task[0]).name, None, failure)
    elif todo:
        with ProcessPoolExecutor(jobs, mp_context=get_context("spawn")) as pool:
            try:
                futures = {pool.submit(execute_job, *task): Path(task[0]).name for task in todo}
                for future in as_completed(futures):
                    error = future.exception()
                    progress.report(futures[future], None if error else future.result(), error)
            except BaseException:  # Ctrl-C, SIGTERM: without this the pool waits for its runs
                _stop(pool)
                raise


def _stop(pool: ProcessPoolExecutor) -> None:
    """The queued runs never start and the running ones stop now; each resumes from its last
    checkpoint when the grid is run again (run folders survive a kill)."""
    workers = list((getattr(pool, "_processes", None) or {}).values())  # no public handle
    pool.shutdown(wait=False, cancel_futures=True)
    for worker in workers:
        worker.terminate()
    for worker in workers:
        worker.join(timeout=10)


@contextlib.contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM (a scheduler's stop, ``kill``) raises KeyboardInterrupt here, as Ctrl-C does, so
    the workers are stopped with the driver instead of running on as orphans."""

    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    try:
        previous = signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread: signals are the main thread's to handle
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _cost(config: TrainConfig) -> float:
    """A run's relative cost: the catalogue's cost per agent-episode × agents × episodes."""
    return config.algorithm.cost * config.graph.num_agents * config.episodes


def _jobs_to_run(
    runs: dict[Path, TrainConfig], threads: int, keep_checkpoints: bool, log
) -> list[tuple]:
    """The jobs of the runs not yet finished, the costliest first (``_cost``)."""
    costed = []
    for run_dir, config in runs.items():
        state = run_state(run_dir, config)
        trained_only = (run_dir / "policies").exists() and not keep_checkpoints
        if state == "finished" and not trained_only:
            log(f"skip {run_dir.name} (finished)")
        else:
            task = (str(run_dir), config.to_dict(), state, threads, keep_checkpoints)
            costed.append((_cost(config), task))
    return [task for _, task in sorted(costed, key=lambda item: -item[0])]


class RunsFailedError(Exception):
    """Some runs of a grid failed (each was logged with its error); the others finished."""
