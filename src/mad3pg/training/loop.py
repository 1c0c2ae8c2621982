"""The training loop of every algorithm: E env copies, a transition-counted update schedule
(off-policy learners) or one rollout per round of E episodes (on-policy), periodic evaluation,
per-episode metrics, atomic checkpoints and exact resume, into a run folder
(``mad3pg.training.run_folder`` describes its files).
"""

from __future__ import annotations

import contextlib
import json
import time
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Protocol

import torch

from mad3pg.algorithms.learner import Learner, Metrics
from mad3pg.buffers import Transitions
from mad3pg.evaluation import bind_policy, episode_positions, evaluate_policy
from mad3pg.files import (
    LOCK_NAME,
    FolderLock,
    append_text,
    atomic_write_text,
    csv_text,
    json_text,
    refuse_symlink,
    write_checksummed,
)
from mad3pg.options import check_device, require_integer
from mad3pg.threads import ThreadGovernor, contention_warning
from mad3pg.training.budget import check_runnable
from mad3pg.training.config import TrainConfig
from mad3pg.training.policy import build_learner
from mad3pg.training.progress import RunProgress
from mad3pg.training.run_folder import (
    EVALUATION_COLUMNS,
    RunFolderError,
    check_fresh,
    clear_run,
    evaluations_until,
    loss_columns,
    metric_columns,
    read_checkpoint,
    resolve_run,
    save_snapshot,
    saver,
    trim_to_checkpoint,
)
from mad3pg.training.schedule import Diagnostics, make_schedule
from mad3pg.training.seeds import exploration_seed, round_seed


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
    adapt_threads: bool = True,
) -> Path:
    """Train one run into the folder ``out`` and return it.

    ``resume``: continue the unfinished run in ``out`` from its checkpoint (its saved config is
    used; ``config`` must then be None or equal to it). ``overwrite``: replace whatever run is
    in ``out``. ``progress``: show a progress bar (None: on a terminal, else a plain line
    at least every 20 s).
    ``stop_after_episodes``: stop early, as a killed run would, after that many episodes
    (used to test resuming). ``callbacks``: ``Callback`` objects told of each round, each
    periodic evaluation and the end. ``eval_gif``: at each periodic evaluation, also draw its
    first episode to ``gifs/episode_XXXXXX.gif``. ``adapt_threads``: lower torch's threads
    while other processes keep the cores busy (``mad3pg.threads.ThreadGovernor``); off, the
    run keeps the thread count it is given.

    Everything that can be checked is checked before the first write; the folder is locked
    for the whole run, so a second writer is refused.
    """
    if resume and overwrite:
        raise RunFolderError("choose one of resume and overwrite")
    config, run_dir = resolve_run(config, out, resume)
    check_device(config.device)  # before the learner is built on it
    learner = build_learner(config)
    check_runnable(config, learner)
    if warning := contention_warning():
        warnings.warn(warning, RuntimeWarning, stacklevel=2)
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
            governor = ThreadGovernor() if adapt_threads else None
            return trainer.run(resume, progress, stop_after_episodes, governor)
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
    ``threads``: torch CPU threads for this run (restored after); None: as many as torch
    has, fewer while other processes hold the cores (``train``'s ``adapt_threads``).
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
    before, adapt = torch.get_num_threads(), threads is None
    if threads is not None:
        torch.set_num_threads(require_integer(threads, "threads"))
    try:
        if resume == "must" or (resume == "auto" and (out / "checkpoint.pt").exists()):
            train(None, out, resume=True, progress=False, callbacks=callbacks, adapt_threads=adapt)
        else:
            train(config, out, overwrite=True, progress=False, callbacks=callbacks,
                  adapt_threads=adapt)  # fmt: skip
    finally:
        torch.set_num_threads(before)
    return json.loads((out / "eval.json").read_text())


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
    def run(
        self, resume: bool, progress: bool | None, stop_after: int | None,
        governor: ThreadGovernor | None = None,
    ) -> Path:  # fmt: skip
        cfg = self.config
        if resume:
            self._load_checkpoint()
        else:
            atomic_write_text(self.run_dir / "metrics.csv", csv_text([self.columns]))
            atomic_write_text(self.run_dir / "losses.csv", csv_text([self.loss_columns]))
            atomic_write_text(self.run_dir / "evaluations.csv", csv_text([EVALUATION_COLUMNS]))
            atomic_write_text(self.run_dir / "evaluations.jsonl", "")
        self.started = time.perf_counter()
        bar = RunProgress(cfg.episodes, self.episode, f"{cfg.algo} {cfg.graph.name}", progress)
        with bar:
            while self.episode < cfg.episodes:
                if governor is not None:
                    governor.adjust()  # fewer threads while others hold the cores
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
                bar.update(self.episode, reward=f"{rows[-1][3]:.4f}", updates=self.updates)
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
        bind_policy(learner, env)  # again each round: an evaluation bound it to its own env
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
        env = cfg.task.make_env(1, cfg.device)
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
        save_snapshot(self.run_dir, self.episode, self.learner.policy_state())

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
        state = read_checkpoint(self.run_dir, self.config.device)
        self.episode, self.transitions = state["episode"], state["transitions"]
        self.updates, self.wall_offset = state["updates"], state["wall_seconds"]
        try:
            self.learner.load_state_dict(state["learner"])
            self.schedule.load_state_dict(state["buffer"])
        except (RuntimeError, KeyError, ValueError) as error:  # shapes, missing parts
            first = str(error).strip().splitlines()[0][:300]
            raise RunFolderError(
                f"{self.run_dir}/checkpoint.pt does not fit the run's config.json (was it "
                f"edited after the run started?): {first}"
            ) from None
        self.generator.set_state(state["generator"].cpu())
        cfg = self.config
        evaluations = evaluations_until(self.episode, cfg.eval_every, cfg.num_envs)
        trim_to_checkpoint(self.run_dir, self.episode, self.columns, self.loss_columns,
                           evaluations)  # fmt: skip
