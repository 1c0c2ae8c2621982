"""A tracking task as a value: the graph and the env options, with its envs and its layout.

Everything that needs an env of a run (training, evaluation, the memory budget, building a
learner) asks the run's ``Task``: ``make_env(num_envs, device)`` builds one, and ``layout``
answers what learners and the replay must know of its observations and links without a
second env being built for it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import torch

from mad3pg.env.tracking import TrackingConfig, TrackingEnv
from mad3pg.topology import Topology


@dataclass(frozen=True)
class Layout:
    """What an env's observations, actions and links look like (independent of E)."""

    num_agents: int
    obs_sizes: tuple[int, ...]
    """Each agent's unpadded eq. (8) observation size."""
    obs_dim: int
    """The padded observation size D."""
    slot_width: int
    """Entries per observation slot: 4, or 5 with link flags."""
    link_slots: Any
    """The env's ``LinkSlots`` when links vary (``mad3pg.env.links``), else None."""
    link_shape: tuple[int, int] | None
    """The link state's ``[N, K]`` when links vary, else None."""
    discrete: bool
    """Whether actions are the 5 discrete moves (``[E, N]`` ints) or ``[E, N, 2]`` floats."""

    @property
    def action_shape(self) -> tuple[int, ...]:
        """One env copy's action shape: ``()`` per agent for moves, ``(2,)`` for forces."""
        return () if self.discrete else (2,)

    @property
    def action_dtype(self) -> torch.dtype:
        return torch.long if self.discrete else torch.float32

    @property
    def replay_obs_shape(self) -> tuple[int, ...]:
        """What a replayed transition stores per step: the state ``[N+1, 4]`` (eq. (8) is
        rebuilt on sampling) or, when links vary, the observations ``[N, D]`` as they were."""
        if self.link_shape is None:
            return (self.num_agents + 1, 4)
        return (self.num_agents, self.obs_dim)


@dataclass(frozen=True, eq=False)
class Task:
    """The graph and the env options of a run."""

    graph: Topology
    config: TrackingConfig = field(default_factory=TrackingConfig)

    def make_env(self, num_envs: int = 1, device: str | torch.device = "cpu") -> TrackingEnv:
        return TrackingEnv(self.graph, num_envs=num_envs, device=device, config=self.config)

    @cached_property
    def layout(self) -> Layout:
        env = self.make_env()  # once per task: the layout does not depend on E or the device
        links = env.links
        return Layout(
            num_agents=env.num_agents,
            obs_sizes=tuple(env.obs_sizes),
            obs_dim=env.obs_dim,
            slot_width=env.slot_width,
            link_slots=links.slots if links is not None else None,
            link_shape=(links.up.shape[1], links.up.shape[2]) if links is not None else None,
            discrete=env.discrete,
        )
