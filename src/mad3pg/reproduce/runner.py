"""Run a reproduction grid: J ordinary training runs at a time in local worker processes,
skipping finished runs and resuming unfinished ones, so an interrupted reproduction resumes.

After each run, the positions of one evaluation episode under the policies saved at Fig. 6's
points of training go to ``RUN/trajectories.json``, so that the figures can later be drawn
from the run folders alone.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

import torch

from mad3pg.algorithms.registry import get_algorithm
from mad3pg.files import FolderLock, atomic_write_text, atomic_write_with, read_table
from mad3pg.reproduce.grid import RunSpec, trajectory_episodes
from mad3pg.training import TrainConfig, load_policy, run
from mad3pg.training.config import config_from_options, default_num_envs
from mad3pg.training.run_folder import flat_options, load_trusted


def machine_description() -> str:
    """CPU model and core count (and the GPU, if torch sees one), for the report."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    text = f"{model}, {os.cpu_count()} cores, torch {torch.__version__}"
    if torch.cuda.is_available():
        text += f", GPU {torch.cuda.get_device_name()}"
    return text


def run_config(spec: RunSpec, episodes: int, num_envs: int | None, device: str) -> TrainConfig:
    """The run's config: the defaults of its algorithm (and learner preset) with the grid's
    graph, reward, seed and budget; periodic evaluations and policy snapshots at 1/25 of the
    run (Fig. 5, Fig. 6).
    ``num_envs`` None: the algorithm's own default E (capped at the episodes)."""
    if num_envs is None:
        num_envs = default_num_envs(get_algorithm(spec.algo), episodes)
    step = max(num_envs, (episodes // 25) // num_envs * num_envs)
    return config_from_options(
        {
            "algo": spec.algo,
            "topology": spec.graph,
            "reward": spec.reward,
            "seed": spec.seed,
            "episodes": episodes,
            "num_envs": num_envs,
            "device": device,
            "eval_every": step,
            "snapshot_every": step,
            "checkpoint_every": max(step, episodes // 5 // num_envs * num_envs),
        },
        preset=spec.preset,
    )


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


def _execute(
    run_dir: str, config_dict: dict, state: str, threads: int, keep_checkpoints: bool
) -> dict:
    """One run in a worker process (also called in-process when J = 1)."""
    torch.set_num_threads(threads)
    run_dir, config = Path(run_dir), TrainConfig.from_dict(config_dict)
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


CURVE_ROWS = 250  # rows of a compact record's training curve


def compact_run(run_dir: Path) -> None:
    """Shrink a finished run to a compact record of tens of kB that the report, the figures
    and ``evaluate``/``render`` need: ``config.json``, ``eval.json``, the evaluations,
    ``losses.csv`` (a row per round), ``trajectories.json``, ``curve.csv`` (``metrics.csv``
    binned to ``CURVE_ROWS`` rows) and ``actor.pt`` (the final policy). The checkpoint (replay
    included, ~225 MB at N = 3), the per-episode metrics and the intermediate policies go."""
    with FolderLock(run_dir):
        atomic_write_text(run_dir / "curve.csv", binned_curve(run_dir / "metrics.csv", CURVE_ROWS))
        final = sorted((run_dir / "policies").glob("episode_*.pt"))[-1]
        policy = load_trusted(final, "cpu")
        policy["config"] = json.loads((run_dir / "config.json").read_text())  # self-contained
        atomic_write_with(run_dir / "actor.pt", lambda file: torch.save(policy, file))
        for name in ("checkpoint.pt", "checkpoint.pt.sha256", "metrics.csv"):
            (run_dir / name).unlink(missing_ok=True)
        shutil.rmtree(run_dir / "policies")


def binned_curve(metrics: Path, rows: int) -> str:
    """metrics.csv averaged over consecutive episodes into at most ``rows`` rows (episode:
    the bin's last; reward and distance: the bin's means; wall_seconds: the bin's last)."""
    header, body = read_table(metrics)
    table = [dict(zip(header, row)) for row in body]
    size = max(1, -(-len(table) // rows))
    lines = ["episode,reward_mean,distance_mean,wall_seconds"]
    for start in range(0, len(table), size):
        chunk = table[start : start + size]
        reward = sum(float(r["reward_mean"]) for r in chunk) / len(chunk)
        distance = sum(float(r["distance_mean"]) for r in chunk) / len(chunk)
        lines.append(
            f"{chunk[-1]['episode']},{reward:.6g},{distance:.6g},{chunk[-1]['wall_seconds']}"
        )
    return "\n".join(lines) + "\n"


@torch.no_grad()
def write_trajectories(run_dir: Path) -> Path:
    """Positions [T+1][N+1][2] of the run's first evaluation episode (``eval_seed``) under the
    saved policies nearest to Fig. 6's points of training, as ``{"episodes": [...],
    "positions": {episode: ...}}``."""
    from mad3pg.env.tracking import TrackingEnv
    from mad3pg.evaluation import episode_positions

    config = TrainConfig.load(run_dir / "config.json")
    saved = sorted(int(p.stem.split("_")[1]) for p in (run_dir / "policies").glob("episode_*.pt"))
    chosen = trajectory_episodes(config.episodes, saved)
    positions = {}
    for episode in chosen:
        policy = load_policy(run_dir, episode)
        env = TrackingEnv(config.graph, num_envs=1, device=config.device, config=config.env)
        trail, _ = episode_positions(policy, env, config.eval_seed)
        # rounded in float64: float32 values of 4 decimals print with 17 digits in JSON
        positions[str(episode)] = trail.double().round(decimals=4).tolist()
    data = {
        "graph": config.graph.to_json(),
        "seed": config.eval_seed,
        "episodes": chosen,
        "positions": positions,
    }
    path = run_dir / "trajectories.json"
    atomic_write_text(path, json.dumps(data) + "\n")
    return path


def run_grid(
    specs: list[RunSpec],
    out: Path,
    *,
    episodes: int,
    num_envs: int | None = None,
    jobs: int = 1,
    threads: int = 1,
    device: str = "cpu",
    keep_checkpoints: bool = False,
    log=print,
    **backend,
) -> list[dict]:
    """Run every spec not finished in ``out/runs`` (J at a time) and return what each
    finished run reported; finished runs are skipped, unfinished ones resumed. ``backend``:
    ``execute_runs``'s backend, ray_address and retries."""
    runs = Path(out) / "runs"
    named = {runs / spec.name: run_config(spec, episodes, num_envs, device) for spec in specs}
    return execute_runs(named, jobs=jobs, threads=threads, keep_checkpoints=keep_checkpoints,
                        log=log, **backend)  # fmt: skip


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
) -> list[dict]:
    """The executor of ``reproduce`` and ``sweep``: bring every run folder -> config to its
    end, the costliest first; finished runs are skipped, unfinished ones resumed, a folder
    holding another config is refused before any starts. ``backend="local"``: J worker
    processes here; ``"ray"``: one Ray task per run (``mad3pg.reproduce.ray_executor``), a dead
    worker's task retried up to ``retries`` times. Logs one line per finished run with done /
    running / failed counts and the time left. Returns what each run reported; a failed run is
    logged and re-raised at the end."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if backend == "ray":
        from mad3pg.reproduce.ray_executor import require_ray

        require_ray()  # before any folder is touched
    todo = []
    for run_dir, config in runs.items():
        state = run_state(run_dir, config)
        trained_only = (run_dir / "policies").exists() and not keep_checkpoints
        if state == "finished" and not trained_only:
            log(f"skip {run_dir.name} (finished)")
        else:
            # the catalogue's relative cost per agent-episode: the longest runs start first
            cost = config.algorithm.cost * config.graph.num_agents * config.episodes
            task = (str(run_dir), config.to_dict(), state, threads, keep_checkpoints)
            todo.append((cost, task))
    todo = [task for _, task in sorted(todo, key=lambda item: -item[0])]  # longest first
    where = "on Ray" if backend == "ray" else f"{jobs} at a time"
    log(
        f"{len(runs) - len(todo)} of {len(runs)} runs already finished; {len(todo)} to run, "
        f"{where}, {threads} thread(s) each"
    )
    for run_dir in runs:
        run_dir.parent.mkdir(parents=True, exist_ok=True)
    progress = Progress(len(todo), jobs, log)
    if backend == "ray" and todo:
        from mad3pg.reproduce.ray_executor import run_on_ray

        run_on_ray(todo, progress, jobs=jobs, address=ray_address, retries=retries)
    elif jobs == 1:
        for task in todo:
            try:
                progress.report(Path(task[0]).name, _execute(*task))
            except Exception as error:  # noqa: BLE001 - reported, then re-raised below
                progress.report(Path(task[0]).name, None, error)
    elif todo:
        with ProcessPoolExecutor(jobs, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(_execute, *task): Path(task[0]).name for task in todo}
            for future in as_completed(futures):
                error = future.exception()
                progress.report(futures[future], None if error else future.result(), error)
    if progress.failed:
        raise RunsFailedError(
            f"{len(progress.failed)} run(s) failed: {', '.join(progress.failed)}"
        )
    return progress.done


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
        else:
            self.done.append(result)
        elapsed = time.perf_counter() - self.started
        finished = len(self.done) + len(self.failed)
        left = self.total - finished
        eta = elapsed / finished * left  # wall time per finished run so far
        what = (
            f"failed: {type(error).__name__}: {error}"
            if error
            else f"tracking reward {result['tracking_reward']:.4f}, {result['seconds']:.0f} s"
        )
        self.log(
            f"[{len(self.done)} done, {min(self.jobs, left)} running, {len(self.failed)} failed "
            f"of {self.total}] {name}: {what} (elapsed {elapsed:.0f} s, about {eta:.0f} s left)"
        )


class RunsFailedError(Exception):
    """Some runs of a grid failed (each was logged with its error); the others finished."""
