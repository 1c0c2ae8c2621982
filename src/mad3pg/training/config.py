"""The full, typed configuration of one training run; saved as ``config.json`` in the run folder.

The task (graph + ``TrackingConfig``) is kept apart from the learner's hyperparameters
(``DDPGConfig``) and from the run's own settings (episodes, seed, parallel copies, ...).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from mad3pg.algorithms.ddpg_family import DDPGConfig
from mad3pg.env.tracking import TrackingConfig
from mad3pg.options import require_choice, require_integers
from mad3pg.topology import Topology, resolve_topology

# algorithm name -> which agents each critic sees (see algorithms/ddpg_family.py)
ALGORITHMS = {"mad3pg": "neighbours", "maddpg": "all", "ddpg": "self"}


@dataclass(frozen=True)
class TrainConfig:
    """One run. Defaults reproduce the paper's Table 2 on its N = 3 graph, POSG rewards."""

    algo: str = "mad3pg"
    """``mad3pg`` (critic sees self + graph neighbours), ``maddpg`` (all), ``ddpg`` (self)."""
    topology: str | Topology = "paper-n3"
    """Preset name, family like ``ring-6``, path to a graph JSON file, or a ``Topology``."""
    episodes: int = 25_000
    """Training episodes (paper: 25,000), summed over all parallel copies."""
    seed: int = 0
    """Drives everything: initial weights, exploration noise, replay sampling, episode starts."""
    num_envs: int = 50
    """Parallel environment copies E; episodes must be a multiple of it. The update schedule
    counts transitions, so E changes how often the policy that collects data changes, not the
    number of updates."""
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
    env: TrackingConfig = field(default_factory=TrackingConfig)
    """The task's options (rewards, target motion, physics)."""
    learner: DDPGConfig = field(default_factory=DDPGConfig)
    """The algorithm's hyperparameters."""

    def __post_init__(self) -> None:
        require_choice(self, "algo", ALGORITHMS)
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
        if self.env.actions != "continuous":
            raise ValueError(
                f"{self.algo} needs the continuous action mode, got {self.env.actions!r}"
            )
        resolve_topology(self.topology)  # refuse a bad graph before anything is written

    @property
    def graph(self) -> Topology:
        return resolve_topology(self.topology)

    @property
    def critic_view(self) -> str:
        return ALGORITHMS[self.algo]

    @property
    def learning_starts(self) -> int:
        """Transitions before the first update (default: batch × episode length, SPEC §5)."""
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
        data["learner"] = DDPGConfig(**data.get("learner", {}))
        return cls(**data)

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: Path) -> TrainConfig:
        return cls.from_dict(json.loads(Path(path).read_text()))


def config_from_options(options: dict, base: TrainConfig | None = None) -> TrainConfig:
    """``base`` (or the defaults) with flat ``options`` routed to the run, the task
    (``TrackingConfig``) or the learner (``DDPGConfig``) by name; unknown names are refused."""
    base = base or TrainConfig()
    groups = {"run": {}, "env": {}, "learner": {}}
    owners = {
        **{f.name: "learner" for f in dataclasses.fields(DDPGConfig)},
        **{f.name: "env" for f in dataclasses.fields(TrackingConfig)},
        **{f.name: "run" for f in dataclasses.fields(TrainConfig) if f.name not in groups},
    }
    for name, value in options.items():
        if name not in owners:
            raise ValueError(
                f"unknown option {name!r}; the options are: {', '.join(sorted(owners))}"
            )
        groups[owners[name]][name] = value
    return dataclasses.replace(
        base,
        **groups["run"],
        env=dataclasses.replace(base.env, **groups["env"]),
        learner=dataclasses.replace(base.learner, **groups["learner"]),
    )
