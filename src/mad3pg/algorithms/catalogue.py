"""The catalogue of methods: one row per method, read by everything that names one.

The registry (building a learner), the learner presets, the reproduction grid's labels, the
figures' colours, the runner's cost estimates, the CLI's help and the parametrised tests all
read this table, so a new method is one ``Method`` row plus its learner's module. Pure data
(no torch): the report and the figures read it without loading the training code.

The learner and its config class are named as ``"module:attribute"`` strings (or given as
the objects themselves, for a method registered from outside the package) and imported on
first use.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mad3pg.algorithms.learner import LearnerClass

OFF_POLICY, ON_POLICY, FIXED = "off-policy", "on-policy", "fixed"
TRAINING_KINDS = (OFF_POLICY, ON_POLICY, FIXED)
ACTION_MODES = ("continuous", "discrete")
DDPG = "ddpg"  # the family of the DDPG learner: one update, a critic view each


@dataclass(frozen=True)
class Method:
    """One method: what the tables call it, how it trains, and where its learner lives."""

    name: str
    """The ``--algo`` name, also the runs' folder-name part."""
    label: str
    """Its name in tables and figure legends."""
    colour: str
    """Its matplotlib colour in every figure."""
    summary: str
    """One line for the CLI's help."""
    training: str
    """``off-policy`` (replay buffer), ``on-policy`` (a rollout per round) or ``fixed``."""
    actions: str
    """The env's action mode it acts in: ``continuous`` or ``discrete``."""
    learner: str | type
    """The learner class (``module:Class``); built by its ``from_spec`` classmethod."""
    config: str | type
    """The learner's frozen config dataclass (``module:Class``)."""
    critic_view: str | None = None
    """Which agents a critic sees (``mad3pg.algorithms.critic_views``); None: no critic
    over other agents."""
    family: str | None = None
    """The family whose learner presets apply to it (``ddpg``: ``--preset tuned``)."""
    cost: float = 1.0
    """Relative cost per agent-episode; the runner starts the costliest runs first."""
    num_envs: int = 50
    """Default parallel env copies E."""
    episodes: int = 25_000
    """Default training episodes: the paper's 25,000. A fixed method's reward does not change
    with training, so its runs need no more than a short one (``reproduce`` caps them here)."""
    tuned_colour: str | None = None
    """Its colour under the learner preset ``tuned`` (None: its own colour), for a method of
    a family (the presets apply to families)."""
    shared_learner: str | type | None = None
    """The learner built when its config sets ``share_params`` (one network for all agents,
    ``module:Class``); None: the method has none."""

    def __post_init__(self) -> None:
        if self.training not in TRAINING_KINDS:
            raise ValueError(f"method {self.name}: training must be one of {TRAINING_KINDS}")
        if self.actions not in ACTION_MODES:
            raise ValueError(f"method {self.name}: actions must be one of {ACTION_MODES}")

    @property
    def learns(self) -> bool:
        return self.training != FIXED

    @property
    def learner_class(self) -> LearnerClass:
        return _resolve(self.learner)

    @property
    def shared_learner_class(self) -> LearnerClass:
        if self.shared_learner is None:
            raise ValueError(f"{self.name} has no shared-parameter learner (share_params)")
        return _resolve(self.shared_learner)

    @property
    def config_class(self) -> type[Any]:
        return _resolve(self.config)


def _resolve(target: str | type) -> Any:
    if not isinstance(target, str):
        return target
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)


_DDPG = ("mad3pg.algorithms.ddpg_family:DDPGFamily", "mad3pg.algorithms.ddpg_family:DDPGConfig")
_SHARED_DDPG = "mad3pg.algorithms.shared_ddpg:SharedDDPG"
METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("mad3pg", "MAD3PG", "tab:red",
               "MAD3PG: distributed critics over self + graph neighbours (the paper)",
               OFF_POLICY, "continuous", *_DDPG, critic_view="neighbours", family=DDPG,
               cost=2.0, num_envs=250, tuned_colour="darkred",
               shared_learner=_SHARED_DDPG),
        Method("maddpg", "MADDPG", "tab:blue", "MADDPG: centralised critics over all agents",
               OFF_POLICY, "continuous", *_DDPG, critic_view="all", family=DDPG,
               cost=2.0, num_envs=250, tuned_colour="navy",
               shared_learner=_SHARED_DDPG),
        Method("ddpg", "DDPG", "tab:green", "DDPG: independent critics over self only",
               OFF_POLICY, "continuous", *_DDPG, critic_view="self", family=DDPG,
               cost=2.0, num_envs=250, tuned_colour="darkgreen",
               shared_learner=_SHARED_DDPG),
        Method("ppo", "PPO", "tab:purple",
               "independent PPO, Gaussian policies, clipped objective, GAE",
               ON_POLICY, "continuous", "mad3pg.algorithms.ppo:PPO",
               "mad3pg.algorithms.ppo:PPOConfig", critic_view="self", cost=1.2,
               shared_learner="mad3pg.algorithms.shared_ppo:SharedPPO"),
        Method("dqn", "DQN", "tab:orange",
               "independent DQN on the 5-move discrete mode, ε-greedy, target networks",
               OFF_POLICY, "discrete", "mad3pg.algorithms.dqn:DQN",
               "mad3pg.algorithms.dqn:DQNConfig", critic_view="self", cost=1.2,
               shared_learner="mad3pg.algorithms.shared_dqn:SharedDQN"),
        Method("consensus", "consensus law", "black",
               "distributed consensus-tracking controller (no learning), a yardstick",
               FIXED, "continuous", "mad3pg.algorithms.consensus:Consensus",
               "mad3pg.algorithms.consensus:ConsensusConfig", cost=0.1),
        Method("mpc", "MPC (full information)", "dimgrey",
               "receding-horizon planner on the true state of all agents, a yardstick",
               FIXED, "continuous", "mad3pg.algorithms.mpc:MPC",
               "mad3pg.algorithms.mpc:MPCConfig", cost=1.0, num_envs=250, episodes=1000),
    )
}  # fmt: skip


def register(method: Method) -> Method:
    """Add a method to the catalogue (a name already taken is refused) and return it."""
    if method.name in METHODS:
        raise ValueError(f"a method named {method.name!r} is already in the catalogue")
    METHODS[method.name] = method
    return method


def get_method(name: str) -> Method:
    if not isinstance(name, str) or name not in METHODS:  # a config file may hold anything
        raise ValueError(f"unknown algo {name!r}; choose one of {', '.join(METHODS)}")
    return METHODS[name]


def family(name: str) -> tuple[str, ...]:
    """The methods of a family, in catalogue order."""
    return tuple(m.name for m in METHODS.values() if m.family == name)


def preset_method(algo: str, preset: str | None) -> str:
    """A run's table row: the algorithm, or ``ALGO-PRESET`` with a learner preset."""
    return algo if preset is None else f"{algo}-{preset}"


def labels() -> dict[str, str]:
    """Table label of every method, then of every family member under the preset ``tuned``."""
    found = {m.name: m.label for m in METHODS.values()}
    tuned = [m for m in METHODS.values() if m.family is not None]
    return found | {preset_method(m.name, "tuned"): f"{m.label} (tuned)" for m in tuned}


def colours() -> dict[str, str]:
    """Figure colour of every method, then of every family member under the preset ``tuned``."""
    found = {m.name: m.colour for m in METHODS.values()}
    tuned = [m for m in METHODS.values() if m.family is not None]
    return found | {preset_method(m.name, "tuned"): m.tuned_colour or m.colour for m in tuned}


class _LiveTable(Mapping[str, str]):
    """A read-only mapping recomputed from the catalogue on every access, so a method
    registered after import shows up in every table and figure that reads it."""

    def __init__(self, table: Callable[[], dict[str, str]]) -> None:
        self._table = table

    def __getitem__(self, key: str) -> str:
        return self._table()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._table())

    def __len__(self) -> int:
        return len(self._table())


LABELS: Mapping[str, str] = _LiveTable(labels)
COLOURS: Mapping[str, str] = _LiveTable(colours)
