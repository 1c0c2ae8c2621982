"""The training loop of every algorithm: E env copies, a transition-counted update schedule
(off-policy learners) or one rollout per round of E episodes (on-policy), periodic evaluation,
per-episode metrics, atomic checkpoints and exact resume.

A run folder holds:

- ``config.json``: the full ``TrainConfig`` (the graph itself included);
- ``metrics.csv``: one row per training episode (columns in ``METRIC_COLUMNS``);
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

import contextlib
import hashlib
import json
import re
import shutil
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Protocol

import torch
from tqdm import tqdm

from mad3pg.algorithms import registry
from mad3pg.algorithms.learner import (
    Learner,
    LearnerSpec,
    Metrics,
    OffPolicyLearner,
    OnPolicyLearner,
)
from mad3pg.buffers import ReplayBuffer, Transitions
from mad3pg.env.links import COMM_OPTIONS, evaluation_task
from mad3pg.env.rng import MASK32, as_seed, hash32, mix32, mix32_int
from mad3pg.env.tracking import TrackingConfig, TrackingEnv, step_memory_bytes
from mad3pg.evaluation import episode_positions, evaluate_policy
from mad3pg.files import (
    LOCK_NAME,
    FolderLock,
    RunFileError,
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
from mad3pg.memory import available_memory
from mad3pg.options import check_device
from mad3pg.training.config import TrainConfig
from mad3pg.training.schedule import make_schedule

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
    if resume:
        if out is None:
            raise RunFolderError("resume needs the run folder to continue")
        run_dir = Path(out)
        _refuse_symlinks(run_dir)
        saved = _load_run_config(run_dir)
        if config is not None and config.to_dict() != saved.to_dict():
            raise RunFolderError(f"{run_dir} was started with another config; resume uses its own")
        config = saved
        if (run_dir / "eval.json").exists():
            raise RunFolderError(f"{run_dir} holds a finished run; there is nothing to resume")
        if not (run_dir / "checkpoint.pt").exists():
            raise RunFolderError(f"{run_dir} has no checkpoint to resume from")
    else:
        config = config or TrainConfig()
        run_dir = Path(out) if out is not None else default_run_dir(config)
        _refuse_symlinks(run_dir)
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
                _check_fresh(run_dir, overwrite)
            trainer = _Trainer(config, run_dir, callbacks, eval_gif, learner)  # no writes
            if not resume:
                _clear(run_dir)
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


def check_runnable(config: TrainConfig, learner: Learner | None = None) -> None:
    """What a valid config can still lack on this machine: its device, and the memory of the
    replay, the env copies and the networks together (``learner``: the run's, if built)."""
    check_device(config.device)
    needed = memory_estimate(config, learner)
    available = available_memory() if config.device == "cpu" else None
    total = sum(needed.values())
    if available is not None and total > available:
        parts = ", ".join(f"{name} {size / 2**30:.2f}" for name, size in needed.items())
        raise MemoryError(
            f"the run needs about {total / 2**30:.1f} GiB ({parts} GiB), more than the "
            f"{available / 2**30:.1f} GiB available: lower buffer_size or num_envs"
        )


def memory_estimate(config: TrainConfig, learner: Learner | None = None) -> dict[str, int]:
    """Bytes the run's largest parts take: replay (or PPO's rollout), one step of the widest
    env batch (training or evaluation), and the networks with their gradients, Adam moments
    and targets. ``learner``: the run's, if already built."""
    graph, env, layout = config.graph, config.env, config.task.layout
    n, agents = graph.num_agents, learner or build_learner(config)
    copies = max(config.num_envs, config.eval_episodes, config.final_eval_episodes)
    parts = {"env": step_memory_bytes(n, copies, env.contacts)}
    if isinstance(agents, OffPolicyLearner):
        replay = config.learner.replay
        per_transition = ReplayBuffer.transition_bytes(
            n, layout.replay_obs_shape, layout.action_shape, layout.action_dtype,
            layout.link_shape, replay.n_step > 1,
        )  # fmt: skip
        parts["replay"] = replay.buffer_size * per_transition
        parts["minibatch"] = agents.minibatch_bytes(replay.batch_size)
    elif isinstance(agents, OnPolicyLearner):
        per_step = 4 * n * (2 * layout.obs_dim + 2 + 4)  # obs, next obs, action, reward, ...
        parts["rollout"] = config.num_envs * env.episode_length * per_step
    weights = _numel(agents.state_dict())  # networks and their targets
    parts["networks"] = 4 * 4 * weights  # + gradients and two Adam moments
    return parts


def _numel(state: object) -> int:
    if isinstance(state, torch.Tensor):
        return state.numel()
    if isinstance(state, dict):
        return sum(_numel(value) for value in state.values())
    if isinstance(state, (list, tuple)):
        return sum(_numel(value) for value in state)
    return 0


def _load_run_config(run_dir: Path) -> TrainConfig:
    path = run_dir / "config.json"
    if not path.exists():
        raise RunFolderError(f"{run_dir} is not a run folder (no config.json)")
    return TrainConfig.load(path)


def _refuse_symlinks(run_dir: Path) -> None:
    """A symlink where a run file should be would redirect our writes: refuse it."""
    if not run_dir.exists():
        return
    names = (*TRAINING_FILES, "eval.json", "checkpoint.pt.tmp", "policies")
    for path in [run_dir / name for name in names] + list(run_dir.glob("policies/*")):
        refuse_symlink(path)


def _check_fresh(run_dir: Path, overwrite: bool) -> None:
    present = [name for name in RUN_FILES if (run_dir / name).exists()]
    if (run_dir / "policies").exists():
        present.append("policies/")
    if present and not overwrite:
        state = "a finished run" if "eval.json" in present else "an unfinished run"
        hint = "" if "eval.json" in present else " or --resume to continue it"
        raise RunFolderError(
            f"{run_dir} already holds {state} ({', '.join(present)}); "
            f"pass --overwrite to replace it{hint}"
        )


def _clear(run_dir: Path) -> None:
    for name in (*RUN_FILES, "checkpoint.pt.sha256"):
        (run_dir / name).unlink(missing_ok=True)
    shutil.rmtree(run_dir / "policies", ignore_errors=True)


def build_learner(config: TrainConfig) -> Learner:
    """The run's learner with its initial weights (drawn from ``config.seed``)."""
    layout = config.task.layout
    spec = LearnerSpec(config.graph, layout.obs_sizes, layout.obs_dim, layout.slot_width,
                       layout.link_slots)  # fmt: skip
    return registry.build(
        config.algo,
        spec,
        config.learner,
        device=config.device,
        generator=torch.Generator().manual_seed(config.seed),
    )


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
        atomic_write_with(folder / f"episode_{self.episode:06d}.pt", _saver(state))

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
        write_checksummed(self.run_dir / "checkpoint.pt", _saver(state))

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


def _saver(state: dict):
    return lambda file: torch.save(state, file)


def load_trusted(path: Path, device: str) -> dict:
    """``torch.load`` of one of our files: tensors and plain containers only, never code
    (``weights_only=True``; a crafted pickle cannot run)."""
    refuse_symlink(path)
    return torch.load(path, map_location=device, weights_only=True)


class TrainedPolicy:
    """The deterministic policy of a run (actors ``a_i = μ_i(o_i)``, PPO's means, DQN's greedy
    moves, the consensus law): obs [E, N, D] -> actions [E, N, A] (DQN: [E, N])."""

    def __init__(self, run_dir: str | Path, episode: int | None = None) -> None:
        run_dir = Path(run_dir)
        if run_dir.is_file():  # a policy file that carries its run's config
            self._load_file(run_dir, episode)
            return
        self.config = _load_run_config(run_dir)
        check_device(self.config.device)
        saved = {int(p.stem.split("_")[1]): p for p in (run_dir / "policies").glob("episode_*.pt")}
        if not saved and (run_dir / "actor.pt").exists():  # a compact record: the final one
            saved = {load_trusted(run_dir / "actor.pt", "cpu")["episode"]: run_dir / "actor.pt"}
        wanted = max(saved, default=None) if episode is None else episode
        if wanted not in saved:
            episodes = ", ".join(map(str, sorted(saved))) or "none"
            which = "any" if episode is None else f"episode {episode}'s"
            raise RunFolderError(
                f"{run_dir} has no saved policy ({which} snapshot is missing; saved after "
                f"episodes: {episodes})"
            )
        state = load_trusted(saved[wanted], self.config.device)
        self.episode = state["episode"]
        self.learner = build_learner(self.config)
        self.learner.load_policy_state(state)

    def _load_file(self, path: Path, episode: int | None) -> None:
        state = load_trusted(path, "cpu")
        if "config" not in state:
            raise RunFolderError(f"{path} is not a policy file (it has no run config)")
        self.config = TrainConfig.from_dict(state["config"])
        if episode is not None and episode != state["episode"]:
            raise RunFolderError(f"{path} holds the policy after episode {state['episode']}")
        check_device(self.config.device)
        self.episode = state["episode"]
        self.learner = build_learner(self.config)
        self.learner.load_policy_state(state)  # copied onto the learner's device

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        return self.learner.act(obs)


def load_policy(run_dir: str | Path, episode: int | None = None) -> TrainedPolicy:
    """The run's latest saved actors, or those saved after ``episode`` training episodes;
    ``run_dir`` may also be a policy file (a record's ``actor.pt``, or one of
    ``results/reproduction/policies/*.pt``)."""
    return TrainedPolicy(run_dir, episode)


def pretrained_policy(
    graph: str,
    algo: str,
    seed: int = 0,
    reward: str = "private",
    root: str | Path = "results/reproduction",
) -> TrainedPolicy:
    """A committed reproduction policy by graph, algorithm and seed (from a clone of the
    repository: ``root/policies/GRAPH__REWARD__ALGO__seedS.pt``); ``algo`` ``mad3pg-tuned``
    and the like name a run of the learner preset ``tuned``."""
    path = Path(root) / "policies" / f"{graph}__{reward}__{algo}__seed{seed}.pt"
    if not path.exists():
        have = sorted(p.stem for p in path.parent.glob("*.pt"))
        raise RunFolderError(f"no policy {path}; {path.parent} has: {', '.join(have) or 'none'}")
    return TrainedPolicy(path)


def evaluate_run(
    run_dir: str | Path,
    episodes: int | None = None,
    seed: int | None = None,
    out: str | Path | None = None,
    overwrite: bool = False,
    communication: dict | None = None,
) -> tuple[dict, Path]:
    """Evaluate a run's final policy and write the result (default ``run_dir/eval.json``).

    A finished run's ``eval.json`` is rewritten only when the request matches it (the same
    episodes and seed give the same numbers) or with ``overwrite``; an unfinished run's
    evaluation must go to another file (``out``), since ``eval.json`` marks a run finished.
    ``out`` may not be one of the files training writes. ``communication``: link options
    (``mad3pg.env.links.COMM_OPTIONS``) to evaluate under instead of the training ones; the
    result then goes to ``out``, which must be given, and records them.
    """
    run_dir = Path(run_dir)
    if communication and out is None:
        raise RunFolderError(
            "an evaluation under other communication options needs --out FILE: eval.json "
            "holds the run's evaluation under its own"
        )
    if run_dir.is_file():  # a policy file: its evaluation goes beside it by default
        return _evaluate_policy_file(run_dir, episodes, seed, out, overwrite, communication)
    path = Path(out) if out is not None else run_dir / "eval.json"
    inside = path.resolve().parent == run_dir.resolve()
    if inside and path.name in TRAINING_FILES or _is_within(path, run_dir / "policies"):
        raise RunFolderError(f"--out {path} is one of the run's own files; choose another file")
    finished = (run_dir / "eval.json").exists()
    if inside and path.name == "eval.json" and not finished:
        raise RunFolderError(
            f"{run_dir} is unfinished (no eval.json); pass --out FILE outside the run's own "
            "files to evaluate its latest policy without marking it finished"
        )
    policy = load_policy(run_dir)
    config = policy.config
    episodes = config.final_eval_episodes if episodes is None else episodes
    seed = config.eval_seed if seed is None else seed
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"evaluation episodes must be a positive integer, got {episodes!r}")
    as_seed(seed)  # refused before comparing with the previous evaluation, not after
    refuse_symlink(path)
    previous = json.loads(path.read_text()) if path.exists() else None
    if previous is not None and not overwrite:
        if (previous.get("episodes"), previous.get("seed")) != (episodes, seed):
            raise RunFolderError(
                f"{path} holds an evaluation with episodes={previous.get('episodes')} and "
                f"seed={previous.get('seed')}; pass --overwrite to replace it"
            )
    with FolderLock(run_dir) if inside else contextlib.nullcontext():
        result = evaluate_under(policy, communication, episodes, seed)
        kept = {k: v for k, v in (previous or {}).items() if k not in result}
        result = {**result, **kept, "policy_episode": policy.episode}
        atomic_write_text(path, json_text(result, f"the evaluation of {run_dir}"))
    return result, path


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
    return result


def _evaluation_task(config: TrainConfig, communication: dict | None) -> TrackingConfig:
    """The run's task, or it under other communication options, refused if the policy would
    read observations of another layout."""
    if not communication:
        return config.env
    task = evaluation_task(config.env, communication)
    trained = TrackingEnv(config.graph, config=config.env).obs_sizes
    now = TrackingEnv(config.graph, config=task).obs_sizes
    if now != trained:
        raise ValueError(
            f"the policy reads observations of sizes {list(trained)}; under these options "
            f"they would be {list(now)} (link_flags and comm_base change the layout)"
        )
    return task


def _evaluate_policy_file(
    file: Path, episodes: int | None, seed: int | None, out, overwrite: bool,
    communication: dict | None = None,
) -> tuple[dict, Path]:  # fmt: skip
    policy = load_policy(file)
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
    atomic_write_text(path, json_text(result, f"the evaluation of {file}"))
    return result, path
