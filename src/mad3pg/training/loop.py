"""The training loop of every algorithm: E env copies, a transition-counted update schedule
(off-policy learners) or one rollout per round of E episodes (on-policy), periodic evaluation,
per-episode metrics, atomic checkpoints and exact resume, into a run folder
(``mad3pg.training.run_folder`` describes its files).
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Protocol

import torch
from tqdm import tqdm

from mad3pg.algorithms.learner import Learner, Metrics
from mad3pg.buffers import Transitions
from mad3pg.env.rng import MASK32, hash32, mix32, mix32_int
from mad3pg.env.tracking import TrackingEnv
from mad3pg.evaluation import episode_positions, evaluate_policy
from mad3pg.files import (
    LOCK_NAME,
    FolderLock,
    append_text,
    atomic_write_text,
    atomic_write_with,
    checksum_path,
    csv_text,
    json_text,
    refuse_symlink,
    trim_json_lines,
    trim_rows,
    verify_checksum,
    write_checksummed,
)
from mad3pg.options import check_device
from mad3pg.training.budget import check_runnable
from mad3pg.training.config import TrainConfig
from mad3pg.training.policy import build_learner
from mad3pg.training.run_folder import (
    EVALUATION_COLUMNS,
    RunFolderError,
    check_fresh,
    clear_run,
    load_trusted,
    loss_columns,
    metric_columns,
    resolve_run,
    saver,
)
from mad3pg.training.schedule import make_schedule


def train(
    config: TrainConfig | None = None,
    out: str | Path | None = None,
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool | None = None,
    stop_after_episodes: int | None = None,
    callbacks: Sequence[Callback] = (),
    eval_gif: bool = False,
) -> Path:
    """Train one run into the folder ``out`` and return it.

    ``resume``: continue the unfinished run in ``out`` from its checkpoint (its saved config is
    used; ``config`` must then be None or equal to it). ``overwrite``: replace whatever run is
    in ``out``. ``progress``: show a progress bar (None: only on a terminal).
    ``stop_after_episodes``: stop early, as a killed run would, after that many episodes
    (used to test resuming). ``callbacks``: ``Callback`` objects told of each round, each
    periodic evaluation and the end. ``eval_gif``: at each periodic evaluation, also draw its
    first episode to ``gifs/episode_XXXXXX.gif``.

    Everything that can be checked is checked before the first write; the folder is locked
    for the whole run, so a second writer is refused.
    """
    if resume and overwrite:
        raise RunFolderError("choose one of resume and overwrite")
    config, run_dir = resolve_run(config, out, resume)
    check_device(config.device)  # before the learner is built on it
    learner = build_learner(config)
    check_runnable(config, learner)
    created = not run_dir.exists()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise RunFolderError(f"cannot create the run folder {run_dir}: {error.strerror}") from None
    lock = FolderLock(run_dir)
    try:
        with lock:
            if not resume:
                check_fresh(run_dir, overwrite)
            trainer = _Trainer(config, run_dir, callbacks, eval_gif, learner)  # no writes
            if not resume:
                clear_run(run_dir)
                config.save(run_dir / "config.json")
            return trainer.run(resume, progress, stop_after_episodes)
    finally:
        # refused after making the folder: leave no trace (only if the folder was ours)
        if created and lock.acquired and not (run_dir / "config.json").exists():
            (run_dir / LOCK_NAME).unlink(missing_ok=True)
            with contextlib.suppress(OSError):
                run_dir.rmdir()


def run(
    config: TrainConfig,
    out: str | Path,
    *,
    resume: str = "auto",
    threads: int | None = None,
    callbacks: Sequence[Callback] = (),
) -> dict:
    """Bring the run of ``config`` in folder ``out`` to its end and return its ``eval.json``:
    what a Ray task, a Tune trainable, submitit or a notebook calls.

    ``resume="auto"``: start the run if ``out`` holds none (a start that died before its
    first checkpoint is started again), resume it from its checkpoint if it is unfinished, or
    return the finished result; a folder holding another config is refused. ``"never"``:
    always start afresh (replacing what is there); ``"must"``: resume, or fail.
    ``threads``: torch CPU threads for this run (restored after).
    """
    if resume not in ("auto", "never", "must"):
        raise ValueError(f"resume must be auto, never or must, got {resume!r}")
    out = Path(out)
    saved = out / "config.json"
    if saved.exists() and resume != "never":
        if TrainConfig.load(saved).to_dict() != config.to_dict():
            raise RunFolderError(f"{out} holds a run with another config; choose another folder")
        if (out / "eval.json").exists():
            return json.loads((out / "eval.json").read_text())
    before = torch.get_num_threads()
    if threads is not None:
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        torch.set_num_threads(threads)
    try:
        if resume == "must" or (resume == "auto" and (out / "checkpoint.pt").exists()):
            train(None, out, resume=True, progress=False, callbacks=callbacks)
        else:
            train(config, out, overwrite=True, progress=False, callbacks=callbacks)
    finally:
        torch.set_num_threads(before)
    return json.loads((out / "eval.json").read_text())


# Below these the first scheme, mix32 of the fold of (seed << 40) | (round << 1) | 1, never
# repeats a value: (seed << 8) ^ (2·round + 1) before the mix. Past them it did (seed s,
# round r + 128 = seed s + 1, round r), so seeds shared episode starts at E = 50.
_FIRST_SCHEME_SEEDS, _FIRST_SCHEME_ROUNDS = 2**24, 128


def round_seed(seed: int, round_index: int) -> int:
    """The env seed of the ``round_index``-th batch of E training episodes: a hash of both,
    so no two (seed, round) pairs share starts but by a 32-bit hash's chance. Within the
    first scheme's collision-free range its values are kept, so that runs trained before
    this change (every DDPG-family run at E = 250 and 25,000 episodes) reproduce."""
    if seed < _FIRST_SCHEME_SEEDS and round_index < _FIRST_SCHEME_ROUNDS:
        return mix32_int((seed << 40) | (round_index << 1) | 1)
    return mix32(hash32(seed) ^ mix32((round_index ^ 0x85EBCA6B) & MASK32))


def exploration_seed(seed: int) -> int:
    """The seed of the exploration-noise and replay-sampling generator (not the weights')."""
    return hash32(seed)


class Callback(Protocol):
    """What an outside launcher (Ray Tune, a notebook...) is told during a run; any method
    may be left out."""

    def on_evaluation(self, record: dict) -> None:
        """After each periodic evaluation: ``episode``, ``transitions``, ``tracking_reward``
        and ``losses`` (the last round's diagnostics, as in ``losses.csv``; {} before the
        first update)."""

    def on_round(self, record: dict) -> None:
        """After each training round of E episodes: ``episode`` (the round's last),
        ``transitions``, ``reward_mean`` and ``distance_mean`` (over the round's episodes),
        ``losses`` (the round's row of ``losses.csv``; {} without updates)."""

    def on_train_end(self, result: dict) -> None:
        """With the final evaluation, the run's ``eval.json``."""


class _Trainer:
    def __init__(
        self, config: TrainConfig, run_dir: Path, callbacks=(), eval_gif=False,
        learner: Learner | None = None,
    ) -> None:  # fmt: skip
        self.config, self.run_dir, self.callbacks = config, run_dir, tuple(callbacks)
        self.eval_gif = eval_gif
        self.last_losses: dict[str, float] = {}
        device = torch.device(config.device)
        self.env = config.task.make_env(config.num_envs, device)
        self.learner = learner or build_learner(config)
        # exploration noise and replay sampling; its state is checkpointed
        self.generator = torch.Generator(device).manual_seed(exploration_seed(config.seed))
        self.schedule = make_schedule(config, self.env, self.learner, self.generator)
        self.columns = metric_columns(self.env.num_agents)
        self.loss_columns = loss_columns(self.learner)
        self.episode = self.transitions = self.updates = 0
        self.wall_offset = 0.0  # seconds spent before a resume

    # -- the loop ----------------------------------------------------------------------
    def run(self, resume: bool, progress: bool | None, stop_after: int | None) -> Path:
        cfg = self.config
        if resume:
            self._load_checkpoint()
        else:
            atomic_write_text(self.run_dir / "metrics.csv", csv_text([self.columns]))
            atomic_write_text(self.run_dir / "losses.csv", csv_text([self.loss_columns]))
            atomic_write_text(self.run_dir / "evaluations.csv", csv_text([EVALUATION_COLUMNS]))
            atomic_write_text(self.run_dir / "evaluations.jsonl", "")
        self.started = time.perf_counter()
        bar = tqdm(
            total=cfg.episodes,
            initial=self.episode,
            unit="ep",
            disable=(not progress) if progress is not None else None,
            desc=f"{cfg.algo} {cfg.graph.name}",
        )
        with bar:
            while self.episode < cfg.episodes:
                rows, losses = self._train_round(self.episode // cfg.num_envs)
                self._append_rows("metrics.csv", rows)
                named = dict(zip(self.loss_columns[1:], losses[1:])) if losses else {}
                if losses:
                    self._append_rows("losses.csv", [losses])
                    self.last_losses = named
                self._tell(
                    "on_round",
                    {
                        "episode": rows[-1][0],
                        "transitions": self.transitions,
                        "reward_mean": sum(r[3] for r in rows) / len(rows),
                        "distance_mean": sum(r[-2] for r in rows) / len(rows),
                        "losses": dict(named),
                    },
                )
                previous, self.episode = self.episode, self.episode + cfg.num_envs
                bar.update(cfg.num_envs)
                bar.set_postfix(reward=f"{rows[-1][3]:.4f}", updates=self.updates)
                self._periodic(previous)
                if stop_after is not None and self.episode >= stop_after:
                    return self.run_dir
        result = self.evaluate(cfg.final_eval_episodes)
        result.update(
            algo=cfg.algo,
            topology=cfg.graph.name,
            reward_scheme=cfg.env.reward,
            training_episodes=self.episode,
            training_seed=cfg.seed,
            policy_episode=self.episode,
            wall_seconds=self.wall_seconds(),
        )
        text = json_text(result, f"{self.run_dir}'s final evaluation")
        atomic_write_text(self.run_dir / "eval.json", text)
        self._tell("on_train_end", result)
        return self.run_dir

    def _tell(self, event: str, data: dict) -> None:
        for callback in self.callbacks:
            if hasattr(callback, event):
                getattr(callback, event)(data)

    def _train_round(self, round_index: int) -> tuple[list[list], list | None]:
        """E episodes in lock-step, collecting and learning as the run's schedule says.
        Returns the metrics rows and the round's losses row (None without updates)."""
        env, cfg, learner, schedule = self.env, self.config, self.learner, self.schedule
        obs = env.reset(seed=round_seed(cfg.seed, round_index))
        schedule.start(obs)
        reward_sum = torch.zeros(env.num_envs, env.num_agents, device=env.device)  # [E, N]
        distance_sum = torch.zeros_like(reward_sum)
        exploration = learner.exploration(self.episode / cfg.episodes)
        diagnostics, updates_before = Diagnostics(), self.updates
        for _ in range(env.episode_length):
            actions = learner.act(obs, exploration, self.generator)  # [E, N, A] or [E, N]
            next_obs, rewards, terminated, truncated, info = env.step(actions)
            schedule.collect(
                Transitions(obs, actions, rewards, next_obs, terminated, truncated), info
            )
            reward_sum += info["graph_reward"]  # every link of the graph, up or down
            distance_sum += info["distance"]
            self.transitions += env.num_envs
            self._learn(schedule.due(self.transitions, self.updates), diagnostics)
            obs = next_obs
        self._learn(schedule.finish(), diagnostics)
        per_agent = (reward_sum / env.episode_length).cpu()  # [E, N]
        distance = (distance_sum / env.episode_length).mean(dim=1).cpu()  # [E]
        wall = round(self.wall_seconds(), 3)
        rows = [
            [
                self.episode + e + 1,
                self.transitions,
                self.updates,
                per_agent[e].mean().item(),
                *per_agent[e].tolist(),
                distance[e].item(),
                wall,
            ]
            for e in range(env.num_envs)
        ]
        losses: list | None = None
        if self.updates > updates_before and len(self.loss_columns) > 2:
            means = diagnostics.means()
            losses = [self.episode + env.num_envs, self.updates - updates_before]
            losses += [means[name] for name in self.loss_columns[2:]]
        return rows, losses

    def _learn(self, steps: Iterator[Metrics], diagnostics: Diagnostics) -> None:
        before = self.learner.updates
        for metrics in steps:  # each step learns as it is drawn
            diagnostics.add(metrics)
        self.updates += self.learner.updates - before

    def _periodic(self, previous: int) -> None:
        """Snapshots, evaluations and checkpoints whose period was crossed by this round."""
        cfg = self.config

        def crossed(every: int) -> bool:
            return every > 0 and self.episode // every > previous // every

        if crossed(cfg.snapshot_every) or self.episode == cfg.episodes:
            self._save_policy()
        if crossed(cfg.eval_every):
            result = self.evaluate(cfg.eval_episodes)
            row = [self.episode, *(result[c] for c in EVALUATION_COLUMNS[1:-1])]
            self._append_rows("evaluations.csv", [[*row, round(self.wall_seconds(), 3)]])
            record = {
                "episode": self.episode,
                "transitions": self.transitions,
                "episode_rewards": result["episode_rewards"],
            }
            append_text(self.run_dir / "evaluations.jsonl", json.dumps(record) + "\n")
            if self.eval_gif:
                self._draw_evaluation_episode()
            self._tell(
                "on_evaluation",
                {
                    "episode": self.episode,
                    "transitions": self.transitions,
                    "tracking_reward": result["tracking_reward"],
                    "losses": dict(self.last_losses),
                },
            )
        if crossed(cfg.checkpoint_every) or self.episode == cfg.episodes:
            self._save_checkpoint()

    @torch.no_grad()
    def _draw_evaluation_episode(self) -> None:
        """The first periodic-evaluation episode under the current policy, as a GIF."""
        from mad3pg.env.render import save_trajectory_gif

        cfg = self.config
        env = TrackingEnv(cfg.graph, num_envs=1, device=cfg.device, config=cfg.env)
        trail, _ = episode_positions(self.learner.act, env, cfg.eval_seed)  # its episode 0
        folder = self.run_dir / "gifs"
        refuse_symlink(folder)
        folder.mkdir(exist_ok=True)
        title = f"{cfg.algo} after {self.episode} episodes"
        path = folder / f"episode_{self.episode:06d}.gif"
        save_trajectory_gif(trail.numpy(), cfg.graph, path, title)

    def evaluate(self, episodes: int) -> dict:
        cfg = self.config
        return evaluate_policy(
            self.learner.act, cfg.graph, cfg.env, episodes, cfg.eval_seed, cfg.device
        )

    def wall_seconds(self) -> float:
        return self.wall_offset + time.perf_counter() - self.started

    # -- files -------------------------------------------------------------------------
    def _append_rows(self, name: str, rows: list[list]) -> None:
        append_text(self.run_dir / name, csv_text(rows))

    def _save_policy(self) -> None:
        folder = self.run_dir / "policies"
        refuse_symlink(folder)
        folder.mkdir(exist_ok=True)
        state = {"episode": self.episode, **self.learner.policy_state()}
        atomic_write_with(folder / f"episode_{self.episode:06d}.pt", saver(state))

    def _save_checkpoint(self) -> None:
        state = {
            "episode": self.episode,
            "transitions": self.transitions,
            "updates": self.updates,
            "wall_seconds": self.wall_seconds(),
            "learner": self.learner.state_dict(),
            "buffer": self.schedule.state_dict(),
            "generator": self.generator.get_state(),
        }
        write_checksummed(self.run_dir / "checkpoint.pt", saver(state))

    def _load_checkpoint(self) -> None:
        path = self.run_dir / "checkpoint.pt"
        if not checksum_path(path).exists():
            raise RunFolderError(
                f"{path} has no checksum file (checkpoint.pt.sha256; checkpoints written before "
                "checksums have none); if you trust it, write one with: sha256sum "
                f"{path} | cut -d' ' -f1 > {checksum_path(path)}"
            )
        verify_checksum(path)
        state = load_trusted(path, self.config.device)
        self.episode, self.transitions = state["episode"], state["transitions"]
        self.updates, self.wall_offset = state["updates"], state["wall_seconds"]
        self.learner.load_state_dict(state["learner"])
        self.schedule.load_state_dict(state["buffer"])
        self.generator.set_state(state["generator"].cpu())
        # rows written after the checkpoint belong to the lost stretch and are redone
        trim_rows(self.run_dir / "metrics.csv", self.columns, self.episode, self.episode)
        trim_rows(
            self.run_dir / "evaluations.csv",
            EVALUATION_COLUMNS,
            self.episode,
            self._evaluations_until(self.episode),
        )
        trim_json_lines(self.run_dir / "evaluations.jsonl", self.episode)
        trim_rows(self.run_dir / "losses.csv", self.loss_columns, self.episode)
        for snapshot in (self.run_dir / "policies").glob("episode_*.pt"):
            if int(snapshot.stem.split("_")[1]) > self.episode:
                snapshot.unlink()

    def _evaluations_until(self, episode: int) -> int:
        """Periodic evaluations the run has made by ``episode``: one per round that crossed a
        multiple of ``eval_every``."""
        every, copies = self.config.eval_every, self.config.num_envs
        if every == 0:
            return 0
        ends = range(copies, episode + 1, copies)
        return sum(1 for end in ends if end // every > (end - copies) // every)


class Diagnostics:
    """Sums of what the updates of a round return (each ``[N]``), on the device; read once
    per round, so logging adds no host sync per update."""

    def __init__(self) -> None:
        self.sums: dict[str, torch.Tensor] = {}
        self.count = 0

    def add(self, values: dict[str, torch.Tensor]) -> None:
        for name, value in values.items():
            self.sums[name] = self.sums.get(name, 0) + value.detach().float()
        self.count += 1

    def means(self) -> dict[str, float]:
        """Each value's mean over the updates and the agents."""
        return {name: (total.mean() / self.count).item() for name, total in self.sums.items()}
