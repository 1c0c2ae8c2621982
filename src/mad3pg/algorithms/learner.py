"""The learner contract: what the training loop, evaluation and the policy files may ask of
a learner, and what a learner's config declares for the loop.

Three kinds, one per training schedule (``mad3pg.training.schedule``):

- ``OffPolicyLearner``: ``update(batch)`` on replay samples; its config has ``replay``;
- ``OnPolicyLearner``: ``learn(rollout, generator)`` on each round's fresh transitions;
  its config has ``rollout``;
- a fixed controller (``Learner`` alone): it acts and never learns.

Every learner is built by ``from_spec(spec, config, device=..., generator=...)``, counts its
gradient steps in ``updates``, and names its per-update diagnostics in ``DIAGNOSTICS``.
``update`` and ``learn`` return the same ``Metrics``: one ``[N]`` tensor per diagnostic.

A learner that acts from the true state rather than from eq. (8) (the full-information MPC,
``mad3pg.algorithms.mpc``) also has ``bind_env(env)``: it is a
``mad3pg.evaluation.StateReader``, and ``act(obs)`` plans from that env's ``state`` and ``t``.
Whoever makes an env for a learner or policy to act in passes it on with
``mad3pg.evaluation.bind_policy(policy, env)`` before acting: the training loop at each
round, ``evaluate_policy`` and ``episode_positions`` (so ``evaluate``, ``render`` and the
trajectory records); for every other learner it does nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import torch

from mad3pg.buffers import Transitions
from mad3pg.topology import Topology

Metrics = dict[str, torch.Tensor]
"""Diagnostic name -> its value per agent  # [N]; the loop averages them per round."""


@dataclass(frozen=True)
class LearnerSpec:
    """What a learner is built for: the graph, the observation layout and its critic view."""

    topology: Topology
    obs_sizes: tuple[int, ...]
    """Each agent's unpadded eq. (8) observation size."""
    obs_dim: int
    """The padded observation size D."""
    slot_width: int = 4
    """Entries per observation slot: 4, or 5 with a link flag (``mad3pg.env.links``)."""
    link_slots: Any = None
    """The env's ``LinkSlots`` (slot -> entity, per agent) when links vary, else None."""
    critic_view: str | None = None
    """The method's critic view (``mad3pg.algorithms.critic_views``), from the catalogue."""
    contact: Any = None
    """The env's ``ContactModel`` (``mad3pg.env.physics``), None without contacts: for the
    laws that answer the contact force (``contact_compensation``)."""


@dataclass(frozen=True)
class ReplaySchedule:
    """What an off-policy loop needs of its learner's config."""

    buffer_size: int
    """Replay capacity in transitions."""
    batch_size: int
    """Transitions per update."""
    update_every: int
    """One update per this many transitions collected (over all env copies)."""
    learning_starts: int | None
    """Transitions before the first update; None: batch_size × episode length."""
    gamma: float
    """Discount of the n-step returns the replay stores."""
    n_step: int = 1
    """Steps per stored return (1: one-step TD)."""
    agent_transitions: bool = False
    """Whether ``batch_size`` counts agent-transitions (a shared-parameter learner): then a
    batch is batch_size / N joint transitions, rounded up, with all their agents."""

    def joint_batch(self, num_agents: int) -> int:
        """Joint transitions to sample per update."""
        if self.agent_transitions:
            return -(-self.batch_size // num_agents)
        return self.batch_size


@dataclass(frozen=True)
class RolloutSchedule:
    """What an on-policy loop needs of its learner's config: a rollout is one round of E
    episodes, cut into this many minibatches."""

    minibatches: int


class Learner(Protocol):
    """Every learner: acting, and saving and loading what acting and resuming need."""

    DIAGNOSTICS: ClassVar[tuple[str, ...]]
    """The names ``update``/``learn`` return, the columns of ``losses.csv``."""

    @property
    def updates(self) -> int:
        """Gradient steps made so far."""
        ...

    def exploration(self, progress: float) -> float:
        """The exploration level after ``progress`` (0..1) of the training episodes."""
        ...

    def act(
        self, obs: torch.Tensor, exploration: float = 0.0, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """obs [E, N, D] -> actions [E, N, A] (discrete: [E, N]); deterministic at 0."""
        ...

    def policy_state(self) -> dict:
        """What acting needs (saved in ``policies/``)."""
        ...

    def load_policy_state(self, state: dict) -> None: ...

    def state_dict(self) -> dict:
        """Everything a resumed run needs (saved in ``checkpoint.pt``)."""
        ...

    def load_state_dict(self, state: dict) -> None: ...


@runtime_checkable
class OffPolicyLearner(Learner, Protocol):
    def update(self, batch: Transitions) -> Metrics:
        """One gradient step on a replay sample (fields ``[B, ...]``)."""
        ...

    def minibatch_bytes(self, batch_size: int) -> int:
        """Memory an update's activations take, for the run's memory budget."""
        ...


class FixedController:
    """What a controller that never learns shares with the contract: no diagnostics, no
    updates, no exploration and nothing to save (the consensus law, the MPC yardstick)."""

    DIAGNOSTICS: ClassVar[tuple[str, ...]] = ()
    updates = 0

    def exploration(self, progress: float) -> float:
        return 0.0

    def policy_state(self) -> dict:
        return {}

    def load_policy_state(self, state: dict) -> None:
        pass

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass


class LearnerClass(Protocol):
    """A learner class, as the catalogue names it: built for a task by ``from_spec``."""

    def from_spec(
        self,
        spec: LearnerSpec,
        config: Any,
        *,
        device: str | torch.device = "cpu",
        generator: torch.Generator | None = None,
    ) -> Learner: ...


@runtime_checkable
class OnPolicyLearner(Learner, Protocol):
    def learn(self, rollout: Transitions, generator: torch.Generator) -> Metrics:
        """Learn from one rollout (fields ``[T, E, ...]``); ``updates`` grows by its steps."""
        ...
