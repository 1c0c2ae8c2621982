"""The full, typed configuration of one training run; saved as ``config.json`` in the run folder.

The task (graph + ``TrackingConfig``) is kept apart from the learner's hyperparameters
(the algorithm's own config class: ``DDPGConfig``, ``PPOConfig``, ``DQNConfig`` or
``ConsensusConfig``) and from the run's own settings (episodes, seed, parallel copies, ...).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

from mad3pg.algorithms.registry import ALGORITHMS, PAPER_HPARAMS, Algorithm, get_algorithm
from mad3pg.env.tracking import TrackingConfig
from mad3pg.options import require_integers
from mad3pg.topology import Topology, resolve_topology


@dataclass(frozen=True)
class TrainConfig:
    """One run. Defaults reproduce the paper's Table 2 on its N = 3 graph, POSG rewards."""

    algo: str = "mad3pg"
    """``mad3pg`` (critic sees self + graph neighbours), ``maddpg`` (all), ``ddpg`` (self),
    ``ppo``, ``dqn`` (discrete moves) or ``consensus`` (the control law, no learning)."""
    topology: str | Topology = "paper-n3"
    """Preset name, family like ``ring-6``, ``grid-10x10`` or ``geometric-50``, path to a graph
    JSON file, or a ``Topology``."""
    episodes: int = 25_000
    """Training episodes (paper: 25,000), summed over all parallel copies."""
    seed: int = 0
    """Drives everything: initial weights, exploration noise, replay sampling, episode starts."""
    num_envs: int | None = None
    """Parallel environment copies E; episodes must be a multiple of it. None: the algorithm's
    default, 250 for MAD3PG, MADDPG and DDPG (as good as 50 or better, and faster:
    results/ddpg_settings.md), 50 for the others. The DDPG family's update schedule counts
    transitions, so E changes how often the policy that collects data changes, not the
    number of updates; PPO's rollout is E episodes."""
    device: str = "cpu"
    """Torch device of the envs, the networks and the replay buffer (``cpu``, ``cuda``...)."""
    eval_every: int = 1000
    """Deterministic evaluation every this many episodes (0: only at the end)."""
    eval_episodes: int = 100
    """Episodes of each periodic evaluation (a fixed set of starts)."""
    final_eval_episodes: int = 1000
    """Episodes of the final evaluation written to ``eval.json`` (paper: 1000)."""
    eval_seed: int = 1_000_000
    """Evaluation episode e starts from the env seeded with (eval_seed, e)."""
    checkpoint_every: int = 5000
    """Full checkpoint (networks, optimisers, replay, RNG) every this many episodes."""
    snapshot_every: int = 1000
    """Actor weights saved to ``policies/`` every this many episodes (for trajectory plots)."""
    env: TrackingConfig | None = None
    """The task's options (rewards, target motion, physics); None: the defaults, in the
    algorithm's action mode."""
    learner: object = None
    """The algorithm's hyperparameters (its config class); None: its defaults."""

    def __post_init__(self) -> None:
        algorithm = get_algorithm(self.algo)
        # None stands for "the algorithm's defaults"; fill them in so the config is complete
        if self.env is None:
            object.__setattr__(self, "env", TrackingConfig(actions=algorithm.actions))
        if self.learner is None:
            object.__setattr__(self, "learner", algorithm.config_class())
        if self.num_envs is None:
            object.__setattr__(self, "num_envs", algorithm.num_envs)
        if not isinstance(self.learner, algorithm.config_class):
            raise ValueError(
                f"{self.algo} takes a {algorithm.config_class.__name__} as learner, "
                f"got {type(self.learner).__name__}"
            )
        require_integers(self, ("episodes", "num_envs", "eval_episodes", "final_eval_episodes"))
        require_integers(
            self,
            ("seed", "eval_seed", "eval_every", "checkpoint_every", "snapshot_every"),
            minimum=0,
        )
        if self.episodes % self.num_envs:
            raise ValueError(
                f"option episodes ({self.episodes}) must be a multiple of num_envs "
                f"({self.num_envs}): every copy runs the same number of episodes"
            )
        if self.env.actions != algorithm.actions:
            raise ValueError(
                f"{self.algo} acts in the {algorithm.actions} action mode, "
                f"got actions={self.env.actions!r}"
            )
        minibatches = getattr(self.learner, "minibatches", None)  # on-policy learners
        rollout = self.num_envs * self.env.episode_length
        if minibatches is not None and 2 * minibatches > rollout:
            raise ValueError(
                f"option minibatches ({minibatches}) must leave at least 2 transitions per "
                f"minibatch of a rollout of num_envs × episode_length = {rollout}"
            )
        resolve_topology(self.topology)  # refuse a bad graph before anything is written

    @property
    def graph(self) -> Topology:
        return resolve_topology(self.topology)

    @property
    def algorithm(self) -> Algorithm:
        return ALGORITHMS[self.algo]

    @property
    def learning_starts(self) -> int:
        """Off-policy learners: transitions before the first update (default: batch × episode
        length, SPEC §5)."""
        if self.learner.learning_starts is not None:
            return self.learner.learning_starts
        return self.learner.batch_size * self.env.episode_length

    def to_dict(self) -> dict:
        data = dataclasses.asdict(self)
        data["topology"] = self.graph.to_json()  # the graph itself, so the run folder stands alone
        return data

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        data = dict(data)
        graph = data.get("topology")
        if isinstance(graph, dict):
            data["topology"] = Topology(graph["A"], graph["B"], name=graph.get("name", "custom"))
        data["env"] = TrackingConfig(**data.get("env", {}))
        learner_class = get_algorithm(data.get("algo", cls.algo)).config_class
        saved = getattr(learner_class, "LEGACY_DEFAULTS", {}) | (data.get("learner") or {})
        data["learner"] = learner_class(**saved)
        return cls(**data)

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: Path) -> TrainConfig:
        return cls.from_dict(json.loads(Path(path).read_text()))


def learner_option_owners() -> dict[str, list[str]]:
    """Learner option name -> the algorithms that take it."""
    owners: dict[str, list[str]] = {}
    for algorithm in ALGORITHMS.values():
        for f in dataclasses.fields(algorithm.config_class):
            owners.setdefault(f.name, []).append(algorithm.name)
    return owners


def config_from_options(
    options: dict, base: TrainConfig | None = None, *, paper_hparams: bool = False
) -> TrainConfig:
    """``base`` (or the defaults) with flat ``options`` routed to the run, the task
    (``TrackingConfig``) or the learner by name; unknown names, and learner options the chosen
    algorithm does not have, are refused. A change of algorithm starts from its own learner
    defaults, action mode and (unless ``base`` set another) number of env copies.
    ``paper_hparams``: the paper's Table 2 values (``PAPER_HPARAMS``) where the learner has
    them, before ``options``."""
    base = base or TrainConfig()
    algorithm = get_algorithm(options.get("algo", base.algo))
    learner_owners = learner_option_owners()
    run_fields = {f.name for f in dataclasses.fields(TrainConfig)} - {"env", "learner"}
    env_fields = {f.name for f in dataclasses.fields(TrackingConfig)}
    learner_fields = {f.name for f in dataclasses.fields(algorithm.config_class)}
    groups: dict[str, dict] = {"run": {}, "env": {}, "learner": {}}
    for name, value in options.items():
        if name in run_fields:
            groups["run"][name] = value
        elif name in env_fields:
            groups["env"][name] = value
        elif name in learner_fields:
            groups["learner"][name] = value
        elif name in learner_owners:
            raise ValueError(
                f"option {name!r} does not apply to {algorithm.name}; it is an option of "
                f"{', '.join(learner_owners[name])}"
            )
        else:
            known = sorted(run_fields | env_fields | set(learner_owners))
            raise ValueError(f"unknown option {name!r}; the options are: {', '.join(known)}")
    same = algorithm.name == base.algo
    if not same and "num_envs" not in options and base.num_envs == base.algorithm.num_envs:
        groups["run"]["num_envs"] = None  # base had its algorithm's default E: take the new one's
    learner = base.learner if same else algorithm.config_class()
    env = base.env if same else dataclasses.replace(base.env, actions=algorithm.actions)
    if paper_hparams:
        learner = dataclasses.replace(
            learner, **{k: v for k, v in PAPER_HPARAMS.items() if k in learner_fields}
        )
    return dataclasses.replace(
        base,
        **groups["run"],
        env=dataclasses.replace(env, **groups["env"]),
        learner=dataclasses.replace(learner, **groups["learner"]),
    )
