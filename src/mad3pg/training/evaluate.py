"""Evaluating a trained run or policy file, on its own task or under other link options, into
a result file that never lands on a file training writes."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

from mad3pg.env.links import COMM_OPTIONS, evaluation_task
from mad3pg.env.rng import as_seed
from mad3pg.env.task import Task
from mad3pg.env.tracking import TrackingConfig
from mad3pg.evaluation import evaluate_policy
from mad3pg.files import FolderLock, atomic_write_text, json_text, refuse_symlink
from mad3pg.options import require_integer
from mad3pg.topology import Topology
from mad3pg.training.config import TrainConfig
from mad3pg.training.policy import TrainedPolicy, load_policy
from mad3pg.training.run_folder import TRAINING_FILES, RunFolderError


def evaluate_run(
    run_dir: str | Path,
    episodes: int | None = None,
    seed: int | None = None,
    out: str | Path | None = None,
    overwrite: bool = False,
    communication: dict | None = None,
    topology: str | Topology | None = None,
    selection_episodes: int | None = None,
) -> tuple[dict, Path]:
    """Evaluate a run's final policy and write the result (default ``run_dir/eval.json``).

    A finished run's ``eval.json`` is rewritten only when the request matches it (the same
    episodes and seed give the same numbers) or with ``overwrite``; an unfinished run's
    evaluation must go to another file (``out``), since ``eval.json`` marks a run finished.
    ``out`` may not be one of the files training writes. ``communication``: link options
    (``mad3pg.env.links.COMM_OPTIONS``) to evaluate under instead of the training ones; the
    result then goes to ``out``, which must be given, and records them. ``topology``: evaluate
    on another graph with the run's other options (``policy.on_graph``; into ``out`` too).
    ``selection_episodes``: evaluate instead the snapshot that ``select_snapshot`` chooses on
    that many held-out starts (into ``out``, with the choice under ``"selection"``).
    """
    run_dir = Path(run_dir)
    _require_out(out, communication, topology, selection_episodes)
    if run_dir.is_file() and selection_episodes is not None:
        raise RunFolderError(f"{run_dir} is one policy file; choosing a snapshot needs the run")
    if run_dir.is_file():  # a policy file: its evaluation goes beside it by default
        return _evaluate_policy_file(run_dir, episodes, seed, out, overwrite, communication,
                                     topology)  # fmt: skip
    path, inside = _result_path(run_dir, out, selection_episodes)
    policy = load_policy(run_dir, topology=topology)
    config = policy.config
    episodes = config.final_eval_episodes if episodes is None else episodes
    seed = config.eval_seed if seed is None else seed
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"evaluation episodes must be a positive integer, got {episodes!r}")
    as_seed(seed)  # refused before comparing with the previous evaluation, not after
    previous = _previous_result(path, inside, overwrite, episodes, seed)
    selection = None
    if selection_episodes is not None:  # after every refusal: it evaluates each snapshot
        selection = select_snapshot(run_dir, selection_episodes)
        policy = load_policy(run_dir, selection["best_episode"], topology=topology)
    with FolderLock(run_dir) if inside else contextlib.nullcontext():
        result = evaluate_under(policy, communication, episodes, seed)
        kept = {k: v for k, v in (previous or {}).items() if k not in result}
        result = {**result, **kept, "policy_episode": policy.episode}
        if selection is not None:
            result["selection"] = selection
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, json_text(result, f"the evaluation of {run_dir}"))
    return result, path


def _result_path(run_dir: Path, out, selection_episodes: int | None) -> tuple[Path, bool]:
    """Where a run's evaluation goes, and whether that is inside the run's folder; refused
    if it is a file training writes, or ``eval.json`` of an unfinished run or for a chosen
    snapshot (it marks the final policy's evaluation)."""
    path = Path(out) if out is not None else run_dir / "eval.json"
    inside = path.resolve().parent == run_dir.resolve()
    if inside and path.name in TRAINING_FILES or _is_within(path, run_dir / "policies"):
        raise RunFolderError(f"--out {path} is one of the run's own files; choose another file")
    if inside and path.name == "eval.json" and not (run_dir / "eval.json").exists():
        raise RunFolderError(
            f"{run_dir} is unfinished (no eval.json); pass --out FILE outside the run's own "
            "files to evaluate its latest policy without marking it finished"
        )
    if inside and path.name == "eval.json" and selection_episodes is not None:
        raise RunFolderError("eval.json holds the final policy's evaluation; choose another --out")
    refuse_symlink(path)
    return path, inside


def _previous_result(path: Path, inside: bool, overwrite: bool, episodes: int, seed: int):
    """The evaluation already in ``path``, refused unless ``overwrite`` or it is the run's
    own with the same episodes and seed (which give the same numbers)."""
    previous = json.loads(path.read_text()) if path.exists() else None
    if previous is not None and not overwrite and not inside:  # another run's, or any file
        raise RunFolderError(f"{path} exists; pass --overwrite to replace it")
    if previous is not None and not overwrite:
        if (previous.get("episodes"), previous.get("seed")) != (episodes, seed):
            raise RunFolderError(
                f"{path} holds an evaluation with episodes={previous.get('episodes')} and "
                f"seed={previous.get('seed')}; pass --overwrite to replace it"
            )
    return previous


SELECTION_SEED = 0
"""Seed of the held-out starts a snapshot is chosen on: neither the evaluation starts
(``eval_seed``) nor a training round's (hashed from the run's seed); the starts the studies
tune the consensus law's gains on."""


def select_snapshot(run_dir: str | Path, episodes: int = 200, seed: int = SELECTION_SEED) -> dict:
    """Every saved policy of a run (``RUN/policies``) scored on ``episodes`` held-out starts of
    ``seed``, and the best (the earliest of equals): early stopping that uses no evaluation
    start, so the chosen policy's evaluation is as fair as the final one's."""
    run_dir = Path(run_dir)
    require_integer(episodes, "selection episodes")
    saved = sorted(int(p.stem.split("_")[1]) for p in (run_dir / "policies").glob("episode_*.pt"))
    if not saved:
        raise RunFolderError(
            f"{run_dir}/policies holds no snapshots to choose from (a compact record keeps "
            "only its final actor)"
        )
    scores = []
    for episode in saved:
        policy = load_policy(run_dir, episode)
        config = policy.config
        result = evaluate_policy(policy, config.graph, config.env, episodes, seed, config.device)
        scores.append({"episode": episode, "tracking_reward": result["tracking_reward"]})
    best = max(scores, key=lambda score: score["tracking_reward"])
    return {"episodes": episodes, "seed": seed, "best_episode": best["episode"],
            "snapshots": scores}  # fmt: skip


def _require_out(out, communication: dict | None, topology, selection=None) -> None:
    """``eval.json`` holds the run's evaluation on its own task: another task's needs ``out``."""
    other = "under other communication options" if communication else None
    other = "on another graph" if topology is not None else other
    other = "of a chosen snapshot" if selection is not None else other
    if other and out is None:
        raise RunFolderError(
            f"an evaluation {other} needs --out FILE: eval.json holds the run's evaluation "
            "on its own task"
        )


def _is_within(path: Path, folder: Path) -> bool:
    return path.resolve().is_relative_to(folder.resolve())


def evaluate_under(
    policy: TrainedPolicy, communication: dict | None, episodes: int, seed: int
) -> dict:
    """``evaluate_policy`` of a trained policy on its run's task or, with ``communication``
    (``mad3pg.env.links.COMM_OPTIONS``), under those link options, recorded in the result
    under ``"communication"``; a layout the policy cannot read is refused."""
    config = policy.config
    task = _evaluation_task(config, communication)
    result = evaluate_policy(policy, config.graph, task, episodes, seed, config.device)
    if communication:
        result["communication"] = {name: getattr(task, name) for name in COMM_OPTIONS}
    result["topology"] = config.graph.name  # the graph evaluated on (a transfer: not trained)
    return result


def _evaluation_task(config: TrainConfig, communication: dict | None) -> TrackingConfig:
    """The run's task, or it under other communication options, refused if the policy would
    read observations of another layout."""
    if not communication:
        return config.env
    task = evaluation_task(config.env, communication)
    trained = config.task.layout.obs_sizes
    now = Task(config.graph, task).layout.obs_sizes
    if now != trained:
        raise ValueError(
            f"the policy reads observations of sizes {list(trained)}; under these options "
            f"they would be {list(now)} (link_flags and comm_base change the layout)"
        )
    return task


def _evaluate_policy_file(
    file: Path, episodes: int | None, seed: int | None, out, overwrite: bool,
    communication: dict | None = None, topology: str | Topology | None = None,
) -> tuple[dict, Path]:  # fmt: skip
    policy = load_policy(file, topology=topology)
    config = policy.config
    path = Path(out) if out is not None else file.with_suffix(".eval.json")
    if path.resolve() == file.resolve():
        raise RunFolderError(f"--out {path} is the policy file itself; choose another file")
    if path.exists() and not overwrite:
        raise RunFolderError(f"{path} exists; pass --overwrite to replace it")
    episodes = config.final_eval_episodes if episodes is None else episodes
    seed = config.eval_seed if seed is None else seed
    result = evaluate_under(policy, communication, episodes, seed)
    result["policy_episode"] = policy.episode
    path.parent.mkdir(parents=True, exist_ok=True)  # --out runs/x.json in a fresh clone
    atomic_write_text(path, json_text(result, f"the evaluation of {file}"))
    return result, path
