"""PPO with shared parameters (``--algo ppo --share-params``): one Gaussian actor, one log σ
and one value function for all agents, on set encoders (``set_encoders.py``), so the policy
runs on any graph, N and degree.

The objective is the per-agent learner's (``ppo.py``: clipped surrogate, GAE(λ), value loss,
entropy bonus), averaged over agents; a minibatch is a share of the rollout's joint steps with
all their agents, its advantages normalised over the minibatch, and one clip of each
network's whole gradient norm.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, ClassVar

import torch
from torch import nn
from torch.nn import functional as F

from mad3pg.algorithms.learner import LearnerSpec, Metrics, OnPolicyLearner
from mad3pg.algorithms.ppo import PPOConfig, clipped_surrogate_loss, gae, gaussian_log_prob
from mad3pg.algorithms.set_encoders import (
    ACTION_SIZE,
    SetEncoder,
    SlotLayout,
    initialised,
    residual_contacts,
    residual_gains,
    residual_linear,
    shared_actor,
)
from mad3pg.buffers import Transitions
from mad3pg.env.physics import ContactModel
from mad3pg.topology import Topology


class SharedValue(nn.Module):
    """V(o_i) for every agent: obs [..., N, D] -> [..., N]"""

    def __init__(self, width: int, hidden: int) -> None:
        super().__init__()
        self.encoder = SetEncoder(width, hidden)
        self.hidden = nn.Linear(hidden, hidden)
        self.out = nn.Linear(hidden, 1)

    def forward(self, obs: torch.Tensor, layout: SlotLayout) -> torch.Tensor:
        return self.out(F.relu(self.hidden(self.encoder(obs, layout)))).squeeze(-1)


class SharedPPO:
    """PPO with one actor μ(o_i), one log σ and one value function V(o_i) for all agents."""

    DIAGNOSTICS: ClassVar[tuple[str, ...]] = (
        "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction",
    )  # fmt: skip

    def __init__(self, topology: Topology, config: PPOConfig, *, slot_width: int = 4,
                 link_slots=None, device="cpu", generator: torch.Generator | None = None,
                 contact: ContactModel | None = None) -> None:  # fmt: skip
        if config.message_rounds and link_slots is not None:
            raise ValueError("option message_rounds needs fixed links: a message would cross "
                             "a link that is down")  # fmt: skip
        self.config, self.device = config, torch.device(device)
        self.num_agents = topology.num_agents
        self.layout = SlotLayout.build(topology, slot_width, link_slots).to(self.device)
        self.actor = shared_actor(slot_width, config.hidden, residual_gains(config), generator,
                                  law_contacts=residual_contacts(config, contact),
                                  law_linear=residual_linear(config, contact),
                                  message_rounds=config.message_rounds)  # fmt: skip
        self.critic = initialised(SharedValue(slot_width, config.hidden), generator, "torch")
        self.actor.to(self.device)
        self.critic.to(self.device)
        self.log_std = nn.Parameter(torch.full((ACTION_SIZE,), config.log_std_init,
                                               device=self.device))  # fmt: skip
        parameters = [*self.actor.parameters(), self.log_std, *self.critic.parameters()]
        self.optimizer = torch.optim.Adam(parameters, lr=config.lr, eps=1e-5)
        self.updates = 0

    @classmethod
    def from_spec(cls, spec: LearnerSpec, config: PPOConfig, *, device="cpu",
                  generator: torch.Generator | None = None) -> SharedPPO:  # fmt: skip
        return cls(spec.topology, config, slot_width=spec.slot_width, link_slots=spec.link_slots,
                   device=device, generator=generator, contact=spec.contact)  # fmt: skip

    def exploration(self, progress: float) -> float:
        return 1.0

    @torch.no_grad()
    def act(self, obs: torch.Tensor, exploration: float = 0.0, generator=None) -> torch.Tensor:
        """obs [E, N, D] -> the mean μ(o_i), or with ``exploration`` > 0 a sample of N(μ, σ²)
        (unclipped: the env clips).  [E, N, 2]"""
        mean = self.actor(obs, self.layout)
        if exploration <= 0:
            return mean
        noise = torch.randn(mean.shape, generator=generator, device=mean.device)
        return mean + self.log_std.exp() * noise

    def learn(self, rollout: Transitions, generator: torch.Generator) -> Metrics:
        """PPO on one rollout (fields ``[T, E, ...]``): epochs × minibatches of its joint
        steps; the ``DIAGNOSTICS`` averaged over the steps (each ``[N]``)."""
        cfg = self.config
        with torch.no_grad():
            values = self.critic(rollout.obs, self.layout)  # [T, E, N]
            next_values = self.critic(rollout.next_obs, self.layout)
            advantages, returns = gae(
                rollout.rewards, values, next_values,
                rollout.terminated[..., None].expand_as(values),
                rollout.truncated[..., None].expand_as(values), cfg.gamma, cfg.gae_lambda,
            )  # fmt: skip
        n, dim = self.num_agents, rollout.obs.shape[-1]
        obs = rollout.obs.reshape(-1, n, dim)  # [M, N, D]: M joint steps
        actions = rollout.actions.reshape(-1, n, ACTION_SIZE)
        advantages, returns = advantages.reshape(-1, n), returns.reshape(-1, n)
        with torch.no_grad():
            old_log_prob = gaussian_log_prob(actions, self.actor(obs, self.layout), self.log_std)
        data = (obs, actions, old_log_prob, advantages, returns)
        steps = []
        for _ in range(cfg.epochs):
            order = torch.randperm(obs.shape[0], generator=generator, device=generator.device)
            for index in order.to(self.device).tensor_split(cfg.minibatches):
                steps.append(self._step(*(x[index] for x in data)))
        self.updates += len(steps)
        return {k: torch.stack([step[k] for step in steps]).mean(dim=0) for k in steps[0]}

    def _step(self, obs, actions, old_log_prob, advantages, returns) -> dict[str, torch.Tensor]:
        """One clipped Adam step on a minibatch ([B, N, ...]); diagnostics per agent, [N]."""
        cfg = self.config
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        log_prob = gaussian_log_prob(actions, self.actor(obs, self.layout), self.log_std)
        policy_loss = clipped_surrogate_loss(log_prob.T, old_log_prob.T, advantages.T,
                                             cfg.clip_range)  # fmt: skip  # [N]
        value_loss = 0.5 * (self.critic(obs, self.layout) - returns).square().mean(dim=0)
        entropy = (self.log_std + 0.5 * math.log(2 * math.pi * math.e)).sum()
        loss = (policy_loss + cfg.value_coef * value_loss).mean() - cfg.entropy_coef * entropy
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_([*self.actor.parameters(), self.log_std], cfg.grad_clip)
        torch.nn.utils.clip_grad_norm_(list(self.critic.parameters()), cfg.grad_clip)
        self.optimizer.step()
        with torch.no_grad():
            log_ratio = (log_prob - old_log_prob).T  # [N, B]
            clipped = (log_ratio.exp() - 1).abs() > cfg.clip_range
            return {
                "policy_loss": policy_loss.detach(),
                "value_loss": value_loss.detach(),
                "entropy": entropy.detach().expand(self.num_agents),
                "approx_kl": (-log_ratio).mean(dim=1),
                "clip_fraction": clipped.float().mean(dim=1),
            }

    def policy_state(self) -> dict:
        """The shared actor's weights and log σ: the same for any graph."""
        state = {f"actor.{k}": v.detach().cpu().clone() for k, v in self.actor.state_dict().items()}
        return {**state, "log_std": self.log_std.detach().cpu().clone()}

    def load_policy_state(self, state: dict) -> None:
        prefix = "actor."
        self.actor.load_state_dict({k[len(prefix) :]: v for k, v in state.items()
                                    if k.startswith(prefix)})  # fmt: skip
        with torch.no_grad():
            self.log_std.copy_(state["log_std"])

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "log_std": self.log_std.detach().clone(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        with torch.no_grad():
            self.log_std.copy_(state["log_std"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = state["updates"]


if TYPE_CHECKING:  # the type checker holds the learner to its kind's contract (learner.py)
    _contract: type[OnPolicyLearner] = SharedPPO
