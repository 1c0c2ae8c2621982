"""Run a reproduction grid: each spec's config, run by the executor
(``mad3pg.training.executor``: J runs at a time, finished runs skipped, unfinished ones
resumed, each run's ``trajectories.json`` written for the figures).
"""

from __future__ import annotations

from pathlib import Path

from mad3pg.algorithms.registry import get_algorithm
from mad3pg.reproduce.grid import RunSpec
from mad3pg.training import TrainConfig
from mad3pg.training.config import config_from_options, default_num_envs
from mad3pg.training.executor import execute_runs


def run_config(
    spec: RunSpec,
    episodes: int,
    num_envs: int | None,
    device: str,
    evaluation_episodes: int | None = None,
) -> TrainConfig:
    """The run's config: the defaults of its algorithm (and learner preset) with the grid's
    graph, reward, seed and budget; periodic evaluations and policy snapshots at 1/25 of the
    run (Fig. 5, Fig. 6).
    ``num_envs`` None: the algorithm's own default E (capped at the episodes). A method that
    does not learn plays at most its own default budget: its reward is the same after any.
    ``evaluation_episodes``: the periodic and final evaluations' size (None: the defaults)."""
    algorithm = get_algorithm(spec.algo)
    if not algorithm.learns:
        copies = num_envs or 1  # the cap rounded up to a multiple of a chosen E
        episodes = min(episodes, -(-algorithm.episodes // copies) * copies)
    if num_envs is None:
        num_envs = default_num_envs(algorithm, episodes)
    step = max(num_envs, (episodes // 25) // num_envs * num_envs)
    sizes = {} if evaluation_episodes is None else {
        "eval_episodes": evaluation_episodes, "final_eval_episodes": evaluation_episodes
    }  # fmt: skip
    return config_from_options(
        {
            **sizes,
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
    evaluation_episodes: int | None = None,
    log=print,
    **backend,
) -> list[dict]:
    """Run every spec not finished in ``out/runs`` (J at a time) and return what each
    finished run reported; finished runs are skipped, unfinished ones resumed. ``backend``:
    ``execute_runs``'s backend, ray_address and retries."""
    runs = Path(out) / "runs"
    named = {runs / spec.name: run_config(spec, episodes, num_envs, device, evaluation_episodes)
             for spec in specs}  # fmt: skip
    return execute_runs(named, jobs=jobs, threads=threads, keep_checkpoints=keep_checkpoints,
                        log=log, **backend)  # fmt: skip
