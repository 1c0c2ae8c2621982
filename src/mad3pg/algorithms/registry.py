"""Every algorithm by name, with the capability flags the training loop dispatches on.

A learner offers ``act(obs, exploration, generator)``, ``exploration(progress)``,
``policy_state()`` / ``load_policy_state()`` (what acting needs, saved in ``policies/``) and
``state_dict()`` / ``load_state_dict()`` (everything, for checkpoints). Off-policy learners add
``update(batch)`` on replay samples; on-policy ones ``learn(rollout, generator)`` on each round's
fresh transitions; a fixed controller neither.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from mad3pg.algorithms.consensus import Consensus, ConsensusConfig
from mad3pg.algorithms.ddpg_family import DDPGConfig, DDPGFamily
from mad3pg.algorithms.dqn import DQN, DQNConfig
from mad3pg.algorithms.ppo import PPO, PPOConfig
from mad3pg.topology import Topology

OFF_POLICY, ON_POLICY, FIXED = "off-policy", "on-policy", "fixed"
# the paper's Table 2 values, applied by --paper-hparams where a learner has the option
PAPER_HPARAMS = {"lr": 0.01, "gamma": 0.95, "hidden": 64}


@dataclass(frozen=True)
class Algorithm:
    name: str
    summary: str
    training: str  # OFF_POLICY (replay buffer), ON_POLICY (rollouts) or FIXED (no learning)
    actions: str  # the env's action mode: "continuous" or "discrete"
    critic_view: str | None  # which agents a critic sees: neighbours, all, self; None: no critic
    config_class: type
    build: Callable[..., object]  # (topology, obs_sizes, obs_dim, config, device, generator)
    num_envs: int = 50  # default parallel env copies E (results/ddpg_settings.md for 250)

    @property
    def learns(self) -> bool:
        return self.training != FIXED


def _ddpg_family(view: str):
    def build(topology, obs_sizes, obs_dim, config, device, generator, layout):
        return DDPGFamily(
            topology, obs_sizes, obs_dim, view, config, device=device, generator=generator,
            link_slots=layout.link_slots,
        )  # fmt: skip

    return build


def _build(cls):
    def build(topology, obs_sizes, obs_dim, config, device, generator, layout):
        return cls(topology, obs_sizes, obs_dim, config, device=device, generator=generator)

    return build


ALGORITHMS: dict[str, Algorithm] = {
    a.name: a
    for a in (
        Algorithm(
            "mad3pg",
            "MAD3PG: distributed critics over self + graph neighbours (the paper)",
            OFF_POLICY, "continuous", "neighbours", DDPGConfig, _ddpg_family("neighbours"),
            num_envs=250,
        ),
        Algorithm(
            "maddpg",
            "MADDPG: centralised critics over all agents",
            OFF_POLICY, "continuous", "all", DDPGConfig, _ddpg_family("all"),
            num_envs=250,
        ),
        Algorithm(
            "ddpg",
            "DDPG: independent critics over self only",
            OFF_POLICY, "continuous", "self", DDPGConfig, _ddpg_family("self"),
            num_envs=250,
        ),
        Algorithm(
            "ppo",
            "independent PPO, Gaussian policies, clipped objective, GAE",
            ON_POLICY, "continuous", "self", PPOConfig, _build(PPO),
        ),
        Algorithm(
            "dqn",
            "independent DQN on the 5-move discrete mode, ε-greedy, target networks",
            OFF_POLICY, "discrete", "self", DQNConfig, _build(DQN),
        ),
        Algorithm(
            "consensus",
            "distributed consensus-tracking controller (no learning), a yardstick",
            FIXED, "continuous", None, ConsensusConfig,
            lambda topology, obs_sizes, obs_dim, config, device, generator, layout: Consensus(
                config, slot_width=layout.slot_width
            ),
        ),
    )
}  # fmt: skip


def get_algorithm(name: str) -> Algorithm:
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algo {name!r}; choose one of {', '.join(ALGORITHMS)}")
    return ALGORITHMS[name]


def build(
    name: str,
    topology: Topology,
    obs_sizes: list[int],
    obs_dim: int,
    config=None,
    *,
    device: str | torch.device = "cpu",
    generator: torch.Generator | None = None,
    layout: ObservationLayout | None = None,
):
    """The learner ``name`` with its initial weights drawn from ``generator``; ``layout``: how
    the env's observations are laid out when its links vary (default: the fixed graph's)."""
    algorithm = get_algorithm(name)
    config = config if config is not None else algorithm.config_class()
    if not isinstance(config, algorithm.config_class):
        raise ValueError(
            f"{name} takes a {algorithm.config_class.__name__}, got {type(config).__name__}"
        )
    layout = layout or ObservationLayout()
    return algorithm.build(topology, obs_sizes, obs_dim, config, device, generator, layout)


@dataclass(frozen=True)
class ObservationLayout:
    """What a learner must know of an env whose links vary (``mad3pg.env.links``)."""

    slot_width: int = 4  # entries per observation slot: 4, or 5 with a link flag
    link_slots: object | None = None  # the env's LinkSlots: slot -> entity, per agent
