"""What a finished run keeps beside training's files, written by the executor's workers.

- ``trajectories.json``: the positions of one evaluation episode under the policies saved
  nearest to Fig. 6's points of training, so that the figures can later be drawn from the run
  folders alone;
- the compact record (``compact_run``): what stays of a run once its checkpoint, per-episode
  metrics and intermediate policies go.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch

from mad3pg.evaluation import episode_positions
from mad3pg.files import FolderLock, atomic_write_text, atomic_write_with, read_table
from mad3pg.training.config import TrainConfig
from mad3pg.training.policy import load_policy
from mad3pg.training.run_folder import load_trusted

# Fig. 6: the MAD3PG policy after these fractions of training (1k, 5k, ..., 25k of 25k)
TRAJECTORY_FRACTIONS = (1 / 25, 5 / 25, 10 / 25, 15 / 25, 20 / 25, 1.0)


def trajectory_episodes(episodes: int, saved: list[int]) -> list[int]:
    """Of the ``saved`` policy snapshots, those closest to Fig. 6's fractions of a run of
    ``episodes`` episodes (each at most once, in order)."""
    if not saved:
        return []
    chosen = [min(saved, key=lambda e: abs(e - f * episodes)) for f in TRAJECTORY_FRACTIONS]
    return sorted(set(chosen))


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
        write_policy_file(final, run_dir / "actor.pt")
        for name in ("checkpoint.pt", "checkpoint.pt.sha256", "metrics.csv"):
            (run_dir / name).unlink(missing_ok=True)
        shutil.rmtree(run_dir / "policies")


def write_policy_file(snapshot: Path, out: Path) -> None:
    """A run's saved policy (``RUN/policies/episode_*.pt``) as a file that carries its run's
    config, so that ``load_policy`` and ``evaluate`` read it without the run folder."""
    policy = load_trusted(snapshot, "cpu")
    policy["config"] = json.loads((snapshot.parent.parent / "config.json").read_text())
    atomic_write_with(out, lambda file: torch.save(policy, file))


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
    config = TrainConfig.load(run_dir / "config.json")
    saved = sorted(int(p.stem.split("_")[1]) for p in (run_dir / "policies").glob("episode_*.pt"))
    chosen = trajectory_episodes(config.episodes, saved)
    positions = {}
    for episode in chosen:
        policy = load_policy(run_dir, episode)
        env = config.task.make_env(1, config.device)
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
