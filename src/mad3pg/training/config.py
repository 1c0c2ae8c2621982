"""The full, typed configuration of one training run; saved as ``config.json`` in the run folder.

The task (graph + ``TrackingConfig``) is kept apart from the learner's hyperparameters
(the algorithm's own config class: ``DDPGConfig``, ``PPOConfig``, ``DQNConfig`` or
``ConsensusConfig``) and from the run's own settings (episodes, seed, parallel copies, ...).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from mad3pg.algorithms.catalogue import ON_POLICY
from mad3pg.algorithms.presets import preset_options
from mad3pg.algorithms.registry import ALGORITHMS, PAPER_HPARAMS, Algorithm, get_algorithm
from mad3pg.env.task import Task
from mad3pg.env.tracking import TrackingConfig
from mad3pg.files import atomic_write_text, json_text
from mad3pg.machine import machine_facts
from mad3pg.options import require_field_types, require_integers
from mad3pg.topology import Topology, resolve_topology

SEED_LIMIT = 2**64  # torch.Generator.manual_seed takes seeds below this


@dataclass(frozen=True)
class TrainConfig:
    """One run. Defaults reproduce the paper's Table 2 on its N = 3 graph, POSG rewards."""

    algo: str = "mad3pg"
    """``mad3pg`` (critic sees self + graph neighbours), ``maddpg`` (all), ``ddpg`` (self),
    ``ppo``, ``dqn`` (discrete moves) or ``consensus`` (the control law, no learning)."""
    topology: str | Topology = "paper-n3"
    """Preset name, family like ``ring-6``, ``grid-10x10`` or ``geometric-50``, path to a graph
    JSON file, or a ``Topology``."""
    episodes: int = None  # type: ignore[assignment]  # filled in by __post_init__
    """Training episodes, summed over all parallel copies. None: the algorithm's default, the
    paper's 25,000 (1000 for the MPC, a yardstick that does not learn and costs more per
    step)."""
    seed: int = 0
    """Drives everything: initial weights, exploration noise, replay sampling, episode starts;
    0 ≤ seed < 2**64 (torch's seed range)."""
    num_envs: int = None  # type: ignore[assignment]  # filled in by __post_init__
    """Parallel environment copies E; episodes must be a multiple of it. None: the algorithm's
    default capped at ``episodes``: 250 for MAD3PG, MADDPG and DDPG (as good as 50 or better,
    and faster: results/ddpg_settings.md), 50 for the others. The DDPG family's update
    schedule counts transitions, so E changes how often the policy that collects data
    changes, not the number of updates; PPO's rollout is E episodes."""
    device: str = "cpu"
    """Torch device of the envs, the networks and the replay buffer (``cpu``, ``cuda``...)."""
    eval_every: int = 1000
    """Deterministic evaluation every this many episodes (0: only at the end)."""
    eval_episodes: int = 100
    """Episodes of each periodic evaluation (a fixed set of starts)."""
    final_eval_episodes: int = 1000
    """Episodes of the final evaluation written to ``eval.json`` (paper: 1000)."""
    eval_seed: int = 1_000_000
    """Evaluation episode e starts from the env seeded with (eval_seed, e); below 2**64."""
    checkpoint_every: int = 5000
    """Full checkpoint (networks, optimisers, replay, RNG) every this many episodes."""
    snapshot_every: int = 1000
    """Actor weights saved to ``policies/`` every this many episodes (for trajectory plots)."""
    env: TrackingConfig = None  # type: ignore[assignment]  # filled in by __post_init__
    """The task's options (rewards, target motion, physics); None: the defaults, in the
    algorithm's action mode."""
    learner: Any = None
    """The algorithm's hyperparameters (its config class); None: its defaults."""
    if TYPE_CHECKING:
        _graph: ClassVar[Topology]  # set per instance by __post_init__; not a saved field

    def __post_init__(self) -> None:
        if not isinstance(self.algo, str):
            raise ValueError(f"option algo must be str, got {self.algo!r}")
        algorithm = get_algorithm(self.algo)
        # None stands for "the algorithm's defaults"; fill them in so the config is complete
        if self.env is None:
            object.__setattr__(self, "env", TrackingConfig(actions=algorithm.actions))
        if self.learner is None:
            object.__setattr__(self, "learner", algorithm.config_class())
        if self.episodes is None:
            object.__setattr__(self, "episodes", algorithm.episodes)
        if self.num_envs is None and isinstance(self.episodes, int):
            # a user who did not choose E gets a valid one for a short run too
            object.__setattr__(self, "num_envs", default_num_envs(algorithm, self.episodes))
        require_field_types(self)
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
        for name in ("seed", "eval_seed"):
            if getattr(self, name) >= SEED_LIMIT:
                raise ValueError(f"option {name} must be below 2**64, got {getattr(self, name)}")
        if self.episodes % self.num_envs:
            raise ValueError(_divisibility_message(self.episodes, self.num_envs))
        if self.env.actions != algorithm.actions:
            raise ValueError(
                f"{self.algo} acts in the {algorithm.actions} action mode, "
                f"got actions={self.env.actions!r}"
            )
        rollout = self.num_envs * self.env.episode_length
        minibatches = self.learner.rollout.minibatches if algorithm.training == ON_POLICY else 0
        if 2 * minibatches > rollout:
            raise ValueError(
                f"option minibatches ({minibatches}) must leave at least 2 transitions per "
                f"minibatch of a rollout of num_envs × episode_length = {rollout}"
            )
        # read once: the run keeps this graph even if its JSON file changes or goes away
        object.__setattr__(self, "_graph", resolve_topology(self.topology))

    @property
    def graph(self) -> Topology:
        return self._graph

    @cached_property
    def task(self) -> Task:
        """The run's graph and env options: its envs and their layout."""
        return Task(self.graph, self.env)

    @property
    def algorithm(self) -> Algorithm:
        return ALGORITHMS[self.algo]

    @property
    def learning_starts(self) -> int:
        """Off-policy learners: transitions before the first update (default: batch × episode
        length)."""
        replay = self.learner.replay
        if replay.learning_starts is not None:
            return replay.learning_starts
        return replay.batch_size * self.env.episode_length

    def to_dict(self) -> dict:
        data = dataclasses.asdict(self)
        data["env"] = self.env.to_dict()  # the motions' options flat, as the task's others
        data["topology"] = self.graph.to_json()  # the graph itself, so the run folder stands alone
        return data

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        """The config of a ``to_dict`` layout, checked: every key known, every run key present,
        each value of its type (an empty or foreign JSON must not run on defaults)."""
        if isinstance(data, dict):  # the machine that ran it is no part of the config
            data = {k: v for k, v in data.items() if k != "machine"}
        _require_keys(data, {f.name for f in dataclasses.fields(cls)}, "the config", all_=True)
        graph = data["topology"]
        if isinstance(graph, dict):
            _require_keys(graph, {"A", "B", "name"}, "topology", required={"A", "B"})
            data["topology"] = Topology(graph["A"], graph["B"], name=str(graph.get("name")))
        elif not isinstance(graph, str):
            raise ValueError(f"topology must be a graph object or a name, got {graph!r}")
        env = data["env"]
        _require_keys(env, set(TrackingConfig.option_names()), "env")
        data["env"] = TrackingConfig.from_options(**env)
        if not isinstance(data["algo"], str):
            raise ValueError(f"algo must be a name, got {data['algo']!r}")
        learner_class = get_algorithm(data["algo"]).config_class
        learner = data["learner"]
        _require_keys(learner, {f.name for f in dataclasses.fields(learner_class)}, "learner")
        data["learner"] = learner_class(**(getattr(learner_class, "LEGACY_DEFAULTS", {}) | learner))
        return cls(**data)

    def save(self, path: Path) -> None:
        """``to_dict`` as JSON, and under ``machine`` the machine writing it (what the same
        seed reproduces on: ``mad3pg.machine.machine_facts``), which ``from_dict`` leaves out."""
        data = self.to_dict() | {"machine": machine_facts()}
        atomic_write_text(path, json_text(data, str(path)))

    @classmethod
    def load(cls, path: Path) -> TrainConfig:
        """``from_dict`` of a ``config.json``; any fault is reported with the file's name."""
        try:
            return cls.from_dict(json.loads(Path(path).read_text()))
        except ValueError as error:  # JSON errors and TopologyError are ValueErrors too
            raise ValueError(f"{path}: {error}") from None


def _require_keys(
    data: object,
    known: set[str],
    what: str,
    required: frozenset[str] | set[str] = frozenset(),
    all_: bool = False,
) -> None:
    if not isinstance(data, dict):
        raise ValueError(f"{what} must be a JSON object, got {type(data).__name__}: {data!r}")
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"{what} has unknown keys: {', '.join(unknown)}")
    missing = sorted((known if all_ else required) - set(data))
    if missing:
        raise ValueError(f"{what} lacks the keys: {', '.join(missing)}")


def default_num_envs(algorithm: Algorithm, episodes: int) -> int:
    """E when none is chosen: the algorithm's default, capped at the run's episodes."""
    return max(1, min(algorithm.num_envs, episodes))


def _divisibility_message(episodes: int, num_envs: int) -> str:
    lower = max(d for d in range(1, num_envs + 1) if episodes % d == 0)
    upper = next((d for d in range(num_envs + 1, episodes + 1) if episodes % d == 0), None)
    copies = f"num_envs {lower}" + (f" or {upper}" if upper else "")
    below = episodes - episodes % num_envs
    runs = f"episodes {below} or {below + num_envs}" if below else f"episodes {num_envs}"
    return (
        f"option episodes ({episodes}) must be a multiple of num_envs ({num_envs}): every copy "
        f"runs the same number of episodes; the nearest valid values are {copies}, or {runs}"
    )


def learner_option_owners() -> dict[str, list[str]]:
    """Learner option name -> the algorithms that take it."""
    owners: dict[str, list[str]] = {}
    for algorithm in ALGORITHMS.values():
        for f in dataclasses.fields(algorithm.config_class):
            owners.setdefault(f.name, []).append(algorithm.name)
    return owners


def _refuse_replaced(config_class: type, given: dict) -> None:
    """Refuse an option given beside one it replaces (the config class's ``REPLACES``): a
    config cannot tell a default given on purpose from one left out, but the options can."""
    for name, replaced in getattr(config_class, "REPLACES", {}).items():
        clash = [other for other in replaced if other in given]
        if name in given and clash:
            raise ValueError(f"option {name} replaces {', '.join(clash)}: give one law")


def config_from_options(
    options: dict,
    base: TrainConfig | None = None,
    *,
    paper_hparams: bool = False,
    preset: str | None = None,
) -> TrainConfig:
    """``base`` (or the defaults) with flat ``options`` routed to the run, the task
    (``TrackingConfig``) or the learner by name; unknown names, and learner options the chosen
    algorithm does not have, are refused. A change of algorithm starts from its own learner
    defaults, action mode and (unless ``base`` set another) number of env copies.
    ``paper_hparams``: the paper's Table 2 values (``PAPER_HPARAMS``) where the learner has
    them, before ``options``. ``preset``: a named learner preset (``mad3pg.algorithms.presets``,
    ``tuned``), after those and before ``options``, so an explicit option overrides it."""
    base = base or TrainConfig()
    algorithm = get_algorithm(options.get("algo", base.algo))
    preset_values = {} if preset is None else preset_options(preset, algorithm.name)
    learner_owners = learner_option_owners()
    run_fields = {f.name for f in dataclasses.fields(TrainConfig)} - {"env", "learner"}
    env_fields = set(TrackingConfig.option_names())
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
    _refuse_replaced(algorithm.config_class, groups["learner"])
    same = algorithm.name == base.algo
    if "episodes" not in options and base.episodes == base.algorithm.episodes:
        groups["run"]["episodes"] = None  # base had the default budget: the new run's own
    if "num_envs" not in options and base.num_envs == default_num_envs(
        base.algorithm, base.episodes
    ):
        groups["run"]["num_envs"] = None  # base had the default E: recompute it for the new run
    learner = base.learner if same else algorithm.config_class()
    env = base.env if same else dataclasses.replace(base.env, actions=algorithm.actions)
    if paper_hparams:
        learner = dataclasses.replace(
            learner, **{k: v for k, v in PAPER_HPARAMS.items() if k in learner_fields}
        )
    learner = dataclasses.replace(learner, **preset_values)
    return dataclasses.replace(
        base,
        **groups["run"],
        env=TrackingConfig.from_options(env, **groups["env"]),
        learner=dataclasses.replace(learner, **groups["learner"]),
    )
