"""The run folder: what a run writes, the checks before the first write, and its files.

A run folder holds:

- ``config.json``: the full ``TrainConfig`` (the graph itself included);
- ``metrics.csv``: one row per training episode (columns: ``metric_columns``);
- ``losses.csv``: per training round (E episodes) with updates, the learner's
  ``DIAGNOSTICS`` (losses, mean Q, gradient norms before clipping; PPO: KL, clip fraction,
  entropy), each the mean over the round's updates and the agents;
- ``evaluations.csv``: one row per periodic deterministic evaluation;
- ``evaluations.jsonl``: the same evaluations' per-episode tracking rewards, one JSON line each;
- ``checkpoint.pt``: the latest full state (networks, optimisers, replay, RNG, counters), and
  ``checkpoint.pt.sha256`` its checksum, checked before resuming;
- ``policies/episode_XXXXXX.pt``: actor weights every ``snapshot_every`` episodes;
- ``eval.json``: the final evaluation; its presence marks the run as finished;
- ``.lock``: held by the one process writing the folder (``mad3pg.files.FolderLock``).

Every rewrite is atomic, no write follows a symlink, and every check that can fail runs
before the first write (``mad3pg.files``).
"""

from __future__ import annotations

import hashlib
import json
import pickle
import re
import shutil
import warnings
from pathlib import Path

import torch

from mad3pg.files import (
    LOCK_NAME,
    RunFileError,
    atomic_write_with,
    checksum_path,
    refuse_symlink,
    trim_json_lines,
    trim_rows,
    verify_checksum,
)
from mad3pg.machine import machine_change
from mad3pg.training.config import TrainConfig

RUN_FILES = (
    "config.json",
    "metrics.csv",
    "losses.csv",
    "evaluations.csv",
    "evaluations.jsonl",
    "checkpoint.pt",
    "eval.json",
)
# files that only training writes: an evaluation may not be sent over them
TRAINING_FILES = (*RUN_FILES[:-1], "checkpoint.pt.sha256", LOCK_NAME)
EVALUATION_COLUMNS = (
    "episode",
    "tracking_reward",
    "episode_reward_var",
    "final_distance_mean",
    "wall_seconds",
)


def loss_columns(learner) -> list[str]:
    return ["episode", "updates", *learner.DIAGNOSTICS]


def metric_columns(num_agents: int) -> list[str]:
    return [
        "episode",
        "transitions",
        "updates",
        "reward_mean",
        *(f"reward_agent_{i}" for i in range(num_agents)),
        "distance_mean",
        "wall_seconds",
    ]


class RunFolderError(RunFileError):
    """A run folder that cannot be used as asked (finished, unfinished, or not a run)."""


def default_run_dir(config: TrainConfig) -> Path:
    """``runs/GRAPH__REWARD__ALGO__seedS``, the graph's name made safe for a folder name (a
    name like ``../x`` must not put the run outside ``runs/``)."""
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", config.graph.name).strip("_") or "custom"
    return Path("runs") / f"{name}__{config.env.reward}__{config.algo}__seed{config.seed}"


def run_name(config: TrainConfig) -> str:
    """A deterministic folder name for a config: ``GRAPH__REWARD__ALGO__seedS__HASH``, the
    hash (8 hex digits of SHA-256) over the graph and every option that differs from its
    algorithm's default, so that two configs differing in any option get different folders,
    and an option added to the package later (at its default) leaves the names alone."""
    defaults = flat_options(TrainConfig(algo=config.algo).to_dict())
    changed = {
        key: value
        for key, value in flat_options(config.to_dict()).items()
        if key == "topology" or defaults.get(key, _MISSING) != value
    }
    digest = hashlib.sha256(json.dumps(changed, sort_keys=True).encode()).hexdigest()
    return f"{default_run_dir(config).name}__{digest[:8]}"


_MISSING = object()


def flat_options(data: dict, prefix: str = "") -> dict:
    """Nested config dict -> {"env.reward": ..., "learner.lr_actor": ...}; the graph whole."""
    flat = {}
    for key, value in data.items():
        if isinstance(value, dict) and key != "topology":
            flat.update(flat_options(value, f"{prefix}{key}."))
        else:
            flat[prefix + key] = value
    return flat


def load_run_config(run_dir: Path) -> TrainConfig:
    path = run_dir / "config.json"
    if not path.exists():
        raise RunFolderError(f"{run_dir} is not a run folder (no config.json)")
    return TrainConfig.load(path)


def refuse_symlinks(run_dir: Path) -> None:
    """A symlink where a run file should be would redirect our writes: refuse it."""
    if not run_dir.exists():
        return
    names = (*TRAINING_FILES, "eval.json", "checkpoint.pt.tmp", "policies")
    for path in [run_dir / name for name in names] + list(run_dir.glob("policies/*")):
        refuse_symlink(path)


def resolve_run(
    config: TrainConfig | None, out: str | Path | None, resume: bool
) -> tuple[TrainConfig, Path]:
    """The config and folder a ``train`` call writes, checked before any write: with
    ``resume``, the saved config of the unfinished run in ``out`` (``config`` must be None or
    equal to it); else ``config`` (None: the defaults) into ``out`` (None:
    ``default_run_dir``). Symlinks where run files go are refused."""
    if resume:
        if out is None:
            raise RunFolderError("resume needs the run folder to continue")
        run_dir = Path(out)
        refuse_symlinks(run_dir)
        saved = load_run_config(run_dir)
        if config is not None and config.to_dict() != saved.to_dict():
            raise RunFolderError(f"{run_dir} was started with another config; resume uses its own")
        config = saved
        if (run_dir / "eval.json").exists():
            raise RunFolderError(f"{run_dir} holds a finished run; there is nothing to resume")
        if not (run_dir / "checkpoint.pt").exists():
            raise RunFolderError(f"{run_dir} has no checkpoint to resume from")
        if moved := machine_change(run_dir):  # it resumes, but not bit for bit
            warnings.warn(moved, RuntimeWarning, stacklevel=3)
    else:
        config = config or TrainConfig()
        run_dir = Path(out) if out is not None else default_run_dir(config)
        refuse_symlinks(run_dir)
    return config, run_dir


def check_fresh(run_dir: Path, overwrite: bool) -> None:
    """Refuse a folder that holds a run unless ``overwrite``; refuse one whose ``policies/``
    belongs to no run (a reproduction's, say) even then: --overwrite would delete it."""
    present = [name for name in RUN_FILES if (run_dir / name).exists()]
    if (run_dir / "policies").exists():
        if "config.json" not in present:
            raise RunFolderError(
                f"{run_dir} holds a policies/ folder but no run (no config.json): it is not a "
                "run folder, and --overwrite would delete those policies; choose another --out"
            )
        present.append("policies/")
    if present and not overwrite:
        state = "a finished run" if "eval.json" in present else "an unfinished run"
        hint = "" if "eval.json" in present else " or --resume to continue it"
        raise RunFolderError(
            f"{run_dir} already holds {state} ({', '.join(present)}); "
            f"pass --overwrite to replace it{hint}"
        )


def clear_run(run_dir: Path) -> None:
    for name in (*RUN_FILES, "checkpoint.pt.sha256"):
        (run_dir / name).unlink(missing_ok=True)
    shutil.rmtree(run_dir / "policies", ignore_errors=True)


def saver(state: dict):
    return lambda file: torch.save(state, file)


def load_trusted(path: Path, device: str) -> dict:
    """``torch.load`` of one of our files: tensors and plain containers only, never code
    (``weights_only=True``; a crafted pickle cannot run)."""
    refuse_symlink(path)
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError:  # what weights_only refuses: code in the pickle
        raise RunFolderError(f"{path} holds more than tensors (code?); it was not run") from None
    except (EOFError, RuntimeError, KeyError, ValueError, OSError) as error:  # empty, cut, text
        raise RunFolderError(f"{path} is not a file torch saved, or is cut short "
                             f"({type(error).__name__})") from None  # fmt: skip
    if not isinstance(state, dict):
        raise RunFolderError(f"{path} holds a {type(state).__name__}, not a saved state")
    return state


def save_snapshot(run_dir: Path, episode: int, policy_state: dict) -> None:
    """``policies/episode_XXXXXX.pt``: what acting needs after ``episode`` episodes."""
    folder = run_dir / "policies"
    refuse_symlink(folder)
    folder.mkdir(exist_ok=True)
    state = {"episode": episode, **policy_state}
    atomic_write_with(folder / f"episode_{episode:06d}.pt", saver(state))


def read_checkpoint(run_dir: Path, device: str) -> dict:
    """``checkpoint.pt``, its checksum verified first."""
    path = run_dir / "checkpoint.pt"
    if not checksum_path(path).exists():
        raise RunFolderError(
            f"{path} has no checksum file (checkpoint.pt.sha256; checkpoints written before "
            "checksums have none); if you trust it, write one with: sha256sum "
            f"{path} | cut -d' ' -f1 > {checksum_path(path)}"
        )
    verify_checksum(path)
    return load_trusted(path, device)


def evaluations_until(episode: int, eval_every: int, num_envs: int) -> int:
    """Periodic evaluations a run has made by ``episode``: one per round of ``num_envs``
    episodes that crossed a multiple of ``eval_every``."""
    if eval_every == 0:
        return 0
    ends = range(num_envs, episode + 1, num_envs)
    return sum(1 for end in ends if end // eval_every > (end - num_envs) // eval_every)


def trim_to_checkpoint(
    run_dir: Path, episode: int, columns: list[str], losses: list[str], evaluations: int
) -> None:
    """Drop what was written after the checkpoint of ``episode``: that stretch is redone."""
    trim_rows(run_dir / "metrics.csv", columns, episode, episode)
    trim_rows(run_dir / "evaluations.csv", EVALUATION_COLUMNS, episode, evaluations)
    trim_json_lines(run_dir / "evaluations.jsonl", episode)
    trim_rows(run_dir / "losses.csv", losses, episode)
    for snapshot in (run_dir / "policies").glob("episode_*.pt"):
        if int(snapshot.stem.split("_")[1]) > episode:
            snapshot.unlink()
