"""Independent DQN on the env's 5-action discrete mode.

Each agent has its own Q-network ``Q_i(o_i, ·)`` over the moves stay, +x, −x, +y, −y
(``TrackingEnv``'s ``DISCRETE_MOVES``), stacked across agents like the DDPG family. ε-greedy
exploration on a linear schedule, the shared replay buffer, a target network moved by Polyak
τ after every update (the paper's Table 2) or copied every k updates (the DQN paper's way),
Huber loss, optionally the double-DQN target (van Hasselt et al. 2016).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import torch
import torch.nn.functional as F

from mad3pg.algorithms.learner import LearnerSpec, Metrics, OffPolicyLearner, ReplaySchedule
from mad3pg.buffers import Transitions
from mad3pg.env.tracking import DISCRETE_MOVES
from mad3pg.networks import StackedMLP, per_agent_clip_, prefix_mask
from mad3pg.options import (
    require_batch_fits,
    require_field_types,
    require_integers,
    require_non_negative,
    require_positive,
    require_positive_or_none,
    require_rate,
    require_unit_interval,
)
from mad3pg.topology import Topology

NUM_ACTIONS = len(DISCRETE_MOVES)


@dataclass(frozen=True)
class DQNConfig:
    """Defaults: the paper's Table 2 and the DDPG family's schedule (γ 0.95, Polyak τ 0.01,
    batch 1024, replay 10⁶, one update per 100 transitions, gradient norm 0.5) with the usual
    DQN learning rate 1e-3 and ε from 1 to 0.05 over the first 10% of the episodes
    (Stable-Baselines3's exploration schedule); ``--paper-hparams`` sets lr 0.01."""

    lr: float = 1e-3
    """Adam learning rate of all the learner's networks."""
    gamma: float = 0.95
    """Discount factor."""
    tau: float = 0.01
    """Polyak rate of the target networks after every update (when target_update_every is 0)."""
    target_update_every: int = 0
    """If > 0: copy the Q-networks into the targets every this many updates instead of Polyak."""
    double: bool = False
    """Double-DQN target: the online network picks the next action, the target scores it."""
    batch_size: int = 1024
    """Transitions per update."""
    buffer_size: int = 1_000_000
    """Replay capacity (FIFO)."""
    hidden: int = 64
    """Units in each of the two hidden ReLU layers."""
    update_every: int = 100
    """One update of every agent per this many environment transitions (all copies counted)."""
    learning_starts: int | None = None
    """Transitions collected before the first update; None: batch_size × episode_length."""
    grad_clip: float = 0.5
    """Gradient norm limit per agent."""
    epsilon_start: float = 1.0
    """ε of the ε-greedy exploration at the start."""
    epsilon_final: float = 0.05
    """ε after the decay, kept to the end."""
    epsilon_fraction: float = 0.1
    """Fraction of the training episodes over which ε decays linearly."""
    share_params: bool = False
    """One Q-network for all agents, on set encoders that read any graph (``shared_dqn.py``);
    a batch is then ``batch_size`` agent-transitions."""

    def __post_init__(self) -> None:
        require_field_types(self)
        require_integers(self, ("batch_size", "buffer_size", "hidden", "update_every"))
        require_batch_fits(self)
        require_integers(self, ("target_update_every",), minimum=0)
        require_positive(self, ("lr", "grad_clip"))
        require_non_negative(self, ("epsilon_fraction",))
        require_unit_interval(self, ("gamma", "epsilon_start", "epsilon_final"))
        require_rate(self, ("tau",))
        require_positive_or_none(self, ("learning_starts",))

    @property
    def replay(self) -> ReplaySchedule:
        return ReplaySchedule(self.buffer_size, self.batch_size, self.update_every,
                              self.learning_starts, self.gamma,
                              agent_transitions=self.share_params)  # fmt: skip


def epsilon_schedule(config: DQNConfig, progress: float) -> float:
    """ε after ``progress`` (0..1) of the training episodes: linear, then constant."""
    if config.epsilon_fraction == 0:
        return config.epsilon_final
    fraction = min(progress / config.epsilon_fraction, 1.0)
    return config.epsilon_start + (config.epsilon_final - config.epsilon_start) * fraction


def epsilon_greedy(greedy: torch.Tensor, epsilon: float, generator) -> torch.Tensor:
    """``greedy`` moves, each replaced with probability ε by a uniformly random one."""
    if epsilon <= 0:
        return greedy
    explore = torch.rand(greedy.shape, generator=generator, device=greedy.device)
    random = torch.randint(NUM_ACTIONS, greedy.shape, generator=generator, device=greedy.device)
    return torch.where(explore < epsilon, random, greedy)


def dqn_target(
    rewards: torch.Tensor,
    terminated: torch.Tensor,
    next_q_target: torch.Tensor,
    gamma: float,
    next_q_online: torch.Tensor | None = None,
) -> torch.Tensor:
    """y = r + γ·(1 − terminated)·Q'(o', a*), a* = argmax_a Q'(o', a), or with ``next_q_online``
    (double DQN) a* = argmax_a Q(o', a). rewards, terminated [..., B]; next Q [..., B, 5]."""
    chooser = next_q_target if next_q_online is None else next_q_online
    best = chooser.argmax(dim=-1, keepdim=True)
    next_value = next_q_target.gather(-1, best).squeeze(-1)
    return rewards + gamma * (~terminated).to(rewards.dtype) * next_value


class DQN:
    """N independent Q-networks ``Q_i(o_i, ·)``, stacked, with their target networks."""

    DIAGNOSTICS: ClassVar[tuple[str, ...]] = ("loss", "q", "grad_norm")

    def __init__(
        self,
        topology: Topology,
        obs_sizes: list[int],
        obs_dim: int,
        config: DQNConfig | None = None,
        *,
        device: str | torch.device = "cpu",
        generator: torch.Generator | None = None,
    ) -> None:
        self.config = cfg = config or DQNConfig()
        self.device = torch.device(device)
        self.obs_dim = obs_dim
        self.q = StackedMLP(
            prefix_mask(obs_sizes, obs_dim), NUM_ACTIONS, hidden=cfg.hidden, generator=generator
        ).to(self.device)
        self.q_target = self.q.params.detach().clone()  # [N, P]
        self.optimizer = torch.optim.Adam([self.q.params], lr=cfg.lr)
        self.updates = 0

    @classmethod
    def from_spec(
        cls,
        spec: LearnerSpec,
        config: DQNConfig,
        *,
        device: str | torch.device = "cpu",
        generator: torch.Generator | None = None,
    ) -> DQN:
        return cls(spec.topology, list(spec.obs_sizes), spec.obs_dim, config, device=device,
                   generator=generator)  # fmt: skip

    def minibatch_bytes(self, batch_size: int) -> int:
        """A minibatch through the Q-networks and their targets: inputs and hidden
        activations, kept for the backward pass (a few copies)."""
        n = self.q.params.shape[0]
        return 4 * 4 * batch_size * n * (self.obs_dim + 2 + 2 * self.config.hidden)

    def exploration(self, progress: float) -> float:
        return epsilon_schedule(self.config, progress)

    @torch.no_grad()
    def act(
        self,
        obs: torch.Tensor,
        exploration: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """obs [E, N, D] -> move indices [E, N]: argmax_a Q_i(o_i, a), or with probability
        ε = ``exploration`` a uniformly random move."""
        greedy = self.q(obs.transpose(0, 1)).argmax(dim=-1).T
        return epsilon_greedy(greedy, exploration, generator)

    def update(self, batch: Transitions) -> Metrics:
        """One Huber-loss step of every agent's Q-network, then the target update."""
        cfg = self.config
        obs, next_obs = batch.obs.transpose(0, 1), batch.next_obs.transpose(0, 1)  # [N, B, D]
        with torch.no_grad():
            next_q_target = self.q(next_obs, self.q_target)  # [N, B, 5]
            next_q_online = self.q(next_obs) if cfg.double else None
            # a time-limit truncation still bootstraps; only termination stops it
            target = dqn_target(
                batch.rewards.T, batch.terminated, next_q_target, cfg.gamma, next_q_online
            )
        q = self.q(obs).gather(-1, batch.actions.T[..., None]).squeeze(-1)  # [N, B]
        loss = F.smooth_l1_loss(q, target, reduction="none").mean(dim=1)  # [N]
        (grad,) = torch.autograd.grad(loss.sum(), self.q.params)
        grad_norm = per_agent_clip_(grad, cfg.grad_clip)
        self.q.params.grad = grad
        self.optimizer.step()
        self.updates += 1
        if cfg.target_update_every == 0:
            self.q_target.lerp_(self.q.params.detach(), cfg.tau)
        elif self.updates % cfg.target_update_every == 0:
            self.q_target.copy_(self.q.params.detach())
        return {"loss": loss.detach(), "q": q.detach().mean(dim=1), "grad_norm": grad_norm}

    def policy_state(self) -> dict:
        return {"q": self.q.params.detach().cpu()}

    def load_policy_state(self, state: dict) -> None:
        with torch.no_grad():
            self.q.params.copy_(state["q"])

    def state_dict(self) -> dict:
        return {
            "q": self.q.params.detach().clone(),
            "q_target": self.q_target.clone(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        with torch.no_grad():
            self.q.params.copy_(state["q"])
            self.q_target.copy_(state["q_target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = state["updates"]


if TYPE_CHECKING:  # the type checker holds the learner to its kind's contract (learner.py)
    _contract: type[OffPolicyLearner] = DQN
