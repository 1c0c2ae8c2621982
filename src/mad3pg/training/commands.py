"""The ``mad3pg`` commands about one run: ``train``, ``evaluate`` and ``render``. Each has
``<name>_arguments(parser)``, its flags, and ``<name>_command(args) -> exit code``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from mad3pg.algorithms.presets import LEARNER_PRESETS, describe
from mad3pg.env.links import COMM_OPTIONS
from mad3pg.env.target import TARGET_MOTIONS
from mad3pg.env.tracking import ACTION_MODES, TrackingConfig, TrackingEnv
from mad3pg.flags import add_dataclass_flags, add_shared_flags
from mad3pg.training.evaluate import SELECTION_SEED

TOPOLOGY_HELP = (
    "preset (paper-n3, paper-n5-a1..a4), family with size (chain-5, ring-6, grid-10x10, "
    "geometric-50, ...) or a JSON file {'A': [[...]], 'B': [...]}"
)
# the train command's own flags, not config options
_TRAIN_FLAGS = {"out", "resume", "overwrite", "threads", "progress", "tensorboard", "eval_gif",
                "config", "print_config", "paper_hparams", "preset"}  # fmt: skip
_NOT_OPTIONS = {"command", "handler", "command_line"}  # what mad3pg.cli.main sets


def train_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Train one run. Writes DIR/config.json, DIR/metrics.csv (one row per episode), "
        "DIR/evaluations.csv, checkpoints and, at the end, DIR/eval.json. Defaults are the "
        "paper's Table 2 on its N = 3 graph (PPO and DQN: the usual settings of each, see "
        "--paper-hparams)."
    )
    add = parser.add_argument
    add("--out", default=None, help="run folder (default: runs/TOPOLOGY__REWARD__ALGO__seedS)")
    add("--resume", action="store_true", help="continue the unfinished run in --out")
    add("--overwrite", action="store_true", help="replace the run in --out")
    add("--threads", type=int, default=None,
        help="torch CPU threads, fixed (default: one per usable core, fewer while other "
             "processes keep the cores busy)")  # fmt: skip
    add("--progress", action=argparse.BooleanOptionalAction, default=None,
        help="progress bar (default: on a terminal only)")  # fmt: skip
    add("--tensorboard", action="store_true",
        help="also log training reward, losses and evaluations for TensorBoard in "
        "DIR/tensorboard (needs the extra mad3pg[tensorboard])")  # fmt: skip
    add("--eval-gif", action="store_true", help="at each periodic evaluation, also draw its "
        "first episode to DIR/gifs/episode_XXXXXX.gif")  # fmt: skip
    add("--config", default=None, metavar="FILE",
        help="train options from a YAML (or JSON) file: flat options by name (lr_actor: 0.001) "
        "or a whole config as --print-config shows it; flags given as well override it",
    )  # fmt: skip
    add("--print-config", action="store_true",
        help="print the resolved config (the config.json it would write) and exit")  # fmt: skip
    add("--paper-hparams", action="store_true",
        help="the paper's Table 2 values where the learner has them (lr 0.01, gamma 0.95, "
        "hidden 64), before the other options; for PPO and DQN, whose defaults differ")  # fmt: skip
    add("--preset", default=None, choices=tuple(LEARNER_PRESETS),
        help="named learner settings beside the paper's defaults, before the other options "
        "(an explicit flag overrides them): tuned = the DDPG family's settings from "
        f"results/ddpg_tuned.md ({describe('tuned')})")  # fmt: skip
    _config_flags(parser)


def _config_flags(parser: argparse.ArgumentParser) -> None:
    """A flag per option of the run, the task, every target motion and every learner."""
    from mad3pg.algorithms.registry import ALGORITHMS
    from mad3pg.training.config import TrainConfig

    add_dataclass_flags(parser.add_argument_group("run"), TrainConfig, skip=("env", "learner"))
    # the algorithm decides the action mode; the motions' options get flags of their own
    task = parser.add_argument_group("task")
    add_dataclass_flags(task, TrackingConfig, skip=("actions", "target_options"))
    motions = {name: motion.Params for name, motion in TARGET_MOTIONS.items()}
    add_shared_flags(parser.add_argument_group("target motion (each option applies to the "
                                               "motions its help names)"), motions)  # fmt: skip
    learners = {name: algorithm.config_class for name, algorithm in ALGORITHMS.items()}
    add_shared_flags(parser.add_argument_group("algorithm (each option applies to the "
                                               "algorithms its help names)"), learners)  # fmt: skip


def set_threads(threads: int | None) -> None:
    """A command's ``--threads``: torch's CPU threads fixed at that count (None: as they are)."""
    if threads is not None:
        if threads < 1:
            raise ValueError(f"--threads must be a positive integer, got {threads}")
        torch.set_num_threads(threads)


def train_command(args: argparse.Namespace) -> int:
    from mad3pg.training import train

    set_threads(args.threads)
    config = _resolved_config(args)
    if args.print_config:
        print(json.dumps(config.to_dict(), indent=2))
        return 0
    if config is not None and (note := no_updates_note(config)):
        print(note)
    callbacks = []
    if args.tensorboard:
        from mad3pg.training.run_folder import default_run_dir
        from mad3pg.training.tensorboard import TensorBoardLogger

        folder = Path(args.out) if args.out else default_run_dir(config)
        callbacks.append(TensorBoardLogger(folder / "tensorboard"))
    run_dir = train(
        config, args.out, resume=args.resume, overwrite=args.overwrite,
        progress=args.progress, callbacks=callbacks, eval_gif=args.eval_gif,
        adapt_threads=args.threads is None,
    )  # fmt: skip
    result = json.loads((run_dir / "eval.json").read_text())
    print(
        f"wrote {run_dir}: tracking reward {result['tracking_reward']:.4f} over "
        f"{result['episodes']} evaluation episodes, {result['wall_seconds']:.0f} s"
    )
    return 0


def no_updates_note(config) -> str | None:
    """Why an off-policy run too short to reach its first update learns nothing, or None."""
    from mad3pg.algorithms.catalogue import OFF_POLICY

    if config.algorithm.training != OFF_POLICY:
        return None
    steps = config.env.episode_length
    transitions, starts = config.episodes * steps, config.learning_starts
    if transitions >= starts:
        return None
    return (
        f"no updates: the run ends before learning starts at {starts:,} transitions "
        f"({config.episodes:,} episodes × {steps} steps = {transitions:,} transitions), so its "
        f"policy stays the untrained initial one (it may score below a random policy); train "
        f"at least {-(-starts // steps):,} episodes or lower --learning-starts"
    )


def _resolved_config(args: argparse.Namespace):
    """The run's config from --config, the presets and the flags; None with --resume (the
    run folder's own)."""
    from mad3pg.training.config import config_from_options

    options = {k: v for k, v in vars(args).items() if k not in _TRAIN_FLAGS | _NOT_OPTIONS}
    if args.resume:
        if args.out is None:
            raise ValueError("--resume needs --out DIR, the run folder to continue")
        own = ("paper_hparams", "preset", "config", "print_config")
        if options or any(getattr(args, name) for name in own):
            names = sorted(options) + [name for name in own if getattr(args, name)]
            given = ", ".join("--" + name.replace("_", "-") for name in names)
            raise ValueError(f"--resume takes every option from DIR/config.json; drop {given}")
        return None
    base, file_options = config_file(args.config) if args.config else (None, {})
    from_file = file_options.pop("paper_hparams", False)
    if not isinstance(from_file, bool):  # bool("false") is True
        raise ValueError(f"paper_hparams in {args.config} must be true or false, got {from_file!r}")
    preset = args.preset or file_options.pop("preset", None)
    if preset is not None and not isinstance(preset, str):
        raise ValueError(f"preset in {args.config} must be a preset's name, got {preset!r}")
    paper_hparams = args.paper_hparams or from_file
    return config_from_options(
        {**file_options, **options}, base, paper_hparams=paper_hparams, preset=preset
    )


def config_file(path: str):
    """A ``--config`` file (YAML, or JSON, which YAML reads too): either a full config in the
    ``config.json`` layout (what ``--print-config`` prints), giving the base config, or flat
    train options by flag name (``lr_actor`` or ``lr-actor``). Returns (base, options)."""
    from mad3pg.documents import read_document
    from mad3pg.training.config import TrainConfig

    data = read_document(path, f"--config {path}")
    if not isinstance(data, dict):
        raise ValueError(f"--config {path} must hold a mapping of options, got {data!r}")
    if isinstance(data.get("env"), dict) or isinstance(data.get("learner"), dict):
        try:
            return TrainConfig.from_dict(data), {}
        except ValueError as error:
            raise ValueError(f"--config {path}: {error}") from None
    return None, {str(key).replace("-", "_"): value for key, value in data.items()}


def evaluate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Run the policy of a finished run deterministically on a fixed set of episode starts "
        "and write tracking_reward (Table 3), episode_reward_mean and episode_reward_var "
        "(Table 4's E(r), D(r)), final_distance_mean and per-agent figures."
    )
    add = parser.add_argument
    add("run_dir", help="the run folder, or a policy file (a record's actor.pt, policies/*.pt)")
    add("--episodes", type=int, default=None,
        help="evaluation episodes (default: the run's, 1000)")  # fmt: skip
    add("--seed", type=int, default=None,
        help="episode e starts from (seed, e) (default: the run's)")  # fmt: skip
    add("--out", default=None, help="JSON file (default: RUN_DIR/eval.json, or FILE.eval.json)")
    add("--overwrite", action="store_true", help="replace a different eval.json")
    add("--topology", default=None,
        help=f"evaluate on another graph, {TOPOLOGY_HELP}, with the run's other options "
        "(needs --out; a shared-parameter policy runs on any graph, per-agent actors only on "
        "their own layout)")  # fmt: skip
    add("--best-snapshot", type=int, default=None, metavar="STARTS",
        help="evaluate instead the saved policy (RUN/policies) that scores best on STARTS "
        f"held-out episode starts (seed {SELECTION_SEED}, none of the evaluation ones); needs "
        "--out")  # fmt: skip
    group = parser.add_argument_group(
        "communication to evaluate under (default: the run's own; needs --out)"
    )
    add_dataclass_flags(group, TrackingConfig, only=COMM_OPTIONS)


def evaluate_command(args: argparse.Namespace) -> int:
    from mad3pg.training import evaluate_run

    communication = {name: getattr(args, name) for name in COMM_OPTIONS if hasattr(args, name)}
    result, path = evaluate_run(args.run_dir, args.episodes, args.seed, out=args.out,
                                overwrite=args.overwrite, communication=communication,
                                topology=args.topology,
                                selection_episodes=args.best_snapshot)  # fmt: skip
    if "selection" in result:
        print(f"chose the snapshot after episode {result['policy_episode']} "
              f"({args.best_snapshot} held-out starts, seed {SELECTION_SEED})")  # fmt: skip
    print(
        f"wrote {path}: tracking reward {result['tracking_reward']:.4f}, "
        f"E(r) {result['episode_reward_mean']:.4g}, D(r) {result['episode_reward_var']:.3g}, "
        f"final distance {result['final_distance_mean']:.3f} ({result['episodes']} episodes)"
    )
    return 0


def render_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Run one episode and draw the trajectories (trackers in colour, target in red, graph "
        "links as grey arrows): with RUN_DIR, the run's latest saved policy (or --episode's) "
        "on its first evaluation start; without, a random policy on --topology."
    )
    add = parser.add_argument
    add("run_dir", nargs="?", default=None, help="a run folder or a policy file (optional)")
    add("--out", default="episode.png", help="a .png (still) or .gif (animation)")
    add("--episode", type=int, default=None,
        help="with RUN_DIR: the policy saved after this many training episodes")  # fmt: skip
    add("--topology", default=None, help=f"without RUN_DIR: {TOPOLOGY_HELP} (default: paper-n3)")
    add("--seed", type=int, default=None,
        help="episode start (default: the run's eval_seed, or 0)")  # fmt: skip
    add("--target", default=None, choices=tuple(TARGET_MOTIONS),
        help="without RUN_DIR: target motion (default: maneuvering)")  # fmt: skip
    add("--actions", default=None, choices=ACTION_MODES,
        help="without RUN_DIR: action mode (default: continuous)")  # fmt: skip
    add("--overwrite", action="store_true", help="replace an existing --out")


def render_command(args: argparse.Namespace) -> int:
    from mad3pg.env.render import save_trajectory_gif, save_trajectory_plot
    from mad3pg.evaluation import episode_positions

    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".gif"):
        raise ValueError(f"--out must name a .png or .gif file, got {str(out)!r}")
    if out.exists() and not args.overwrite:
        raise ValueError(f"{str(out)!r} exists; pass --overwrite to replace it")
    policy, env, seed, who = _episode_to_draw(args)
    positions, rewards = episode_positions(policy, env, seed)
    tracking_reward = rewards.mean().item()
    trail = positions.numpy()  # [T+1, N+1, 2]
    title = f"{who} on {env.topology.name}, seed {seed}\ntracking reward {tracking_reward:.4f}"
    save = save_trajectory_gif if out.suffix.lower() == ".gif" else save_trajectory_plot
    save(trail, env.topology, out, title)
    print(f"wrote {out} (mean private reward per agent and step {tracking_reward:.4f})")
    return 0


def _episode_to_draw(args: argparse.Namespace):
    """(policy, env, seed, a caption for the policy): the run's, or a random one."""
    world = {"--topology": args.topology, "--target": args.target, "--actions": args.actions}
    if args.run_dir is not None:
        given = [flag for flag, value in world.items() if value is not None]
        if given:
            raise ValueError(f"{', '.join(given)} cannot be used with RUN_DIR (the run's own)")
        from mad3pg.training import load_policy

        policy = load_policy(args.run_dir, args.episode)
        config = policy.config
        env = config.task.make_env(1, config.device)
        seed = config.eval_seed if args.seed is None else args.seed
        return policy, env, seed, f"{config.algo} after {policy.episode} episodes"
    if args.episode is not None:
        raise ValueError("--episode needs RUN_DIR (a run's saved policy)")
    world = {"target": args.target or "maneuvering", "actions": args.actions or "continuous"}
    env = TrackingEnv(args.topology or "paper-n3", num_envs=1, **world)
    seed = 0 if args.seed is None else args.seed
    return _random_policy(env, torch.Generator().manual_seed(seed)), env, seed, "random policy"


def _random_policy(env: TrackingEnv, generator: torch.Generator):
    def act(obs):
        if env.discrete:
            return torch.randint(env.num_actions, env.action_shape, generator=generator)
        return torch.rand(env.action_shape, generator=generator) * 2 - 1

    return act
