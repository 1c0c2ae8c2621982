"""The DDPG family with shared parameters (``--share-params``): one actor and one critic
serve every agent, and their set encoders (``set_encoders.py``) read any graph, any N and
any degree. Actor: a_i = tanh(W_2 ReLU(W_1 h_i)), h_i the set encoding of o_i.

Critic i sees its view V_i (the method's, or the K-hop in-neighbourhood, ``critic_hops``)
as a set too: Q_i = MLP([e_i, a_i, mean_{j ∈ V_i∖i} ψ(e_j, a_j), |V_i∖i|]), e = the critic's
own encoder of each viewed agent's observation. Each agent's observation is encoded once per
batch and gathered into every view, so a critic costs what its view holds.

Updates: B agent-transitions, the B/N joint transitions of the sample with all their agents,
so the update's cost does not grow with N (at a fixed view size). The losses are the per-agent
learner's (``ddpg_family.py``, Algorithm 1) averaged over agents; one network, one clip of its
whole gradient norm. With ``neighbourhood_actor`` the actor's loss is −mean_j Q_j(o, μ(o)),
every viewed action from the policy, so ∂/∂a_i sums Q_i and each critic whose view holds i.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, ClassVar

import torch
from torch import nn
from torch.nn import functional as F

from mad3pg.algorithms.ddpg_family import (
    DDPGConfig,
    critic_link_slots,
    critic_slots,
    exploring,
    noise_schedule,
    view_of,
)
from mad3pg.algorithms.learner import LearnerSpec, Metrics, OffPolicyLearner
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


class SharedCritic(nn.Module):
    """Q_i(o_i, a_i, {(o_j, a_j) : j ∈ V_i∖i}) for every agent i at once, its view as a set."""

    def __init__(self, width: int, hidden: int, layer_norm: bool = False) -> None:
        super().__init__()
        self.encoder = SetEncoder(width, hidden)
        self.other = nn.Linear(hidden + ACTION_SIZE, hidden)  # ψ(e_j, a_j)
        self.hidden = nn.Linear(hidden + ACTION_SIZE + hidden + 1, hidden)
        self.out = nn.Linear(hidden, 1)
        self.layer_norm = layer_norm

    def forward(self, obs, actions, own_actions, view: torch.Tensor, others: torch.Tensor,
                layout: SlotLayout) -> torch.Tensor:  # fmt: skip
        """obs [B, N, D], actions [B, N, A] (the viewed agents'), own_actions [B, N, A] (a_i),
        view [N, V] (agent i's slot v: whom it views, slot 0 itself), others [B or 1, N, V]
        (1 where slot v is a viewed agent other than i, and heard) -> Q [B, N]"""
        encoded = self.encoder(obs, layout)  # [B, N, H]: each agent once
        batch, n = obs.shape[:2]
        viewed = torch.cat([encoded, actions], dim=-1)[:, view.flatten()]  # [B, N·V, H+A]
        viewed = viewed.view(batch, n, view.shape[1], -1)
        mask = others[..., None]
        count = mask.sum(dim=-2).expand(batch, -1, -1)  # [B, N, 1]
        pooled = (F.relu(self.other(viewed)) * mask).sum(dim=-2) / count.clamp_min(1.0)
        x = self.hidden(torch.cat([encoded, own_actions, pooled, count], dim=-1))
        if self.layer_norm:
            x = F.layer_norm(x, x.shape[-1:])
        return self.out(F.relu(x)).squeeze(-1)


class SharedDDPG:
    """MAD3PG, MADDPG or DDPG (its critic view, or ``critic_hops``) with one actor and one
    critic for all agents."""

    DIAGNOSTICS: ClassVar[tuple[str, ...]] = (
        "critic_loss", "actor_loss", "q", "critic_grad_norm", "actor_grad_norm",
    )  # fmt: skip

    def __init__(self, topology: Topology, view: str, config: DDPGConfig, *,
                 slot_width: int = 4, link_slots=None, device="cpu",
                 generator: torch.Generator | None = None,
                 contact: ContactModel | None = None) -> None:  # fmt: skip
        if config.other_actions != "buffer":
            raise ValueError("share_params takes the other agents' actions from the buffer only")
        self.config, self.device = config, torch.device(device)
        self.num_agents = topology.num_agents
        self.layout = SlotLayout.build(topology, slot_width, link_slots).to(self.device)
        self.view, masks_links = view_of(topology, view, config.critic_hops, link_slots)
        index, valid = critic_slots(self.view)
        others = valid.clone()
        others[:, 0] = False  # slot 0 is agent i itself
        self.critic_index, self.others = index.to(self.device), others.float().to(self.device)
        self.link_where = None
        if masks_links:
            self.link_where = critic_link_slots(index, valid, link_slots).to(self.device)
        hidden, width = config.hidden, slot_width
        # weights drawn on the CPU from the run's generator, then moved
        self.actor = shared_actor(width, hidden, residual_gains(config), generator, config.init,
                                  residual_contacts(config, contact),
                                  residual_linear(config, contact))  # fmt: skip
        self.critic = initialised(SharedCritic(width, hidden, config.critic_layer_norm),
                                   generator, config.init)  # fmt: skip
        self.critic2 = None
        if config.twin_critics:
            self.critic2 = initialised(SharedCritic(width, hidden, config.critic_layer_norm),
                                        generator, config.init)  # fmt: skip
        for net in self._networks().values():
            net.to(self.device)
        self.targets = {name: _frozen_copy(net) for name, net in self._networks().items()}
        self.optimizers = {
            name: torch.optim.Adam(net.parameters(), fused=True,
                                   lr=config.lr_actor if name == "actor" else config.lr_critic)
            for name, net in self._networks().items()
        }  # fmt: skip
        self.noise_generator = torch.Generator(self.device).manual_seed(
            int(torch.randint(2**62, (1,), generator=generator))
        )
        self.critic_updates = 0
        unlearnt = torch.full((self.num_agents,), math.nan, device=self.device)
        self._last_actor = {"actor_loss": unlearnt, "actor_grad_norm": unlearnt}

    def _networks(self) -> dict[str, nn.Module]:
        nets: dict[str, nn.Module] = {"actor": self.actor, "critic": self.critic}
        if self.critic2 is not None:
            nets["critic2"] = self.critic2
        return nets

    @classmethod
    def from_spec(cls, spec: LearnerSpec, config: DDPGConfig, *, device="cpu",
                  generator: torch.Generator | None = None) -> SharedDDPG:  # fmt: skip
        if spec.critic_view is None:
            raise ValueError("the DDPG family needs a critic view")
        return cls(spec.topology, spec.critic_view, config, slot_width=spec.slot_width,
                   link_slots=spec.link_slots, device=device, generator=generator,
                   contact=spec.contact)  # fmt: skip

    @property
    def updates(self) -> int:
        return self.critic_updates

    def minibatch_bytes(self, batch_size: int) -> int:
        """B agent-transitions through the critics: V viewed agents' features each."""
        width = self.critic_index.shape[1] * (self.config.hidden + ACTION_SIZE) * 3
        return 4 * 4 * batch_size * width

    def exploration(self, progress: float) -> float:
        return noise_schedule(self.config, progress)

    @property
    def actor_has_learnt(self) -> bool:
        return self.critic_updates > self.config.critic_warmup

    @torch.no_grad()
    def act(self, obs: torch.Tensor, exploration: float = 0.0, generator=None) -> torch.Tensor:
        """a_i = μ(o_i), plus clipped Gaussian noise of σ = ``exploration``.
        obs [E, N, D] -> [E, N, 2]"""
        actions = self.actor(obs, self.layout)
        uniform = self.config.random_start and not self.actor_has_learnt
        return exploring(actions, exploration, uniform, generator)

    def _heard(self, links: torch.Tensor | None) -> torch.Tensor:
        """[B or 1, N, V]: 1 where critic i's slot v is a viewed other agent whose link was up."""
        if self.link_where is None or links is None:
            return self.others[None]
        batch = links.shape[0]
        up = torch.cat([links.reshape(batch, -1), links.new_ones(batch, 1)], dim=1)
        heard = up[:, self.link_where.flatten()].view(batch, *self.link_where.shape)
        return self.others[None] * heard.to(self.others.dtype)

    def _q(self, critic, obs, actions, own, links, params=None) -> torch.Tensor:
        args = (obs, actions, own, self.critic_index, self._heard(links), self.layout)
        if params is None:
            return critic(*args)
        return torch.func.functional_call(critic, params, args)

    @torch.no_grad()
    def td_target(self, batch: Transitions) -> torch.Tensor:
        """y_i = r_i + γ·(1 − terminal)·Q'_i(o', μ'(o')) (Algorithm 1, line 14).  -> [B, N]"""
        cfg = self.config
        next_actions = torch.func.functional_call(self.actor, self.targets["actor"],
                                                  (batch.next_obs, self.layout))  # fmt: skip
        if cfg.target_noise > 0:
            noise = torch.randn(next_actions.shape, generator=self.noise_generator,
                                device=next_actions.device)  # fmt: skip
            noise = (cfg.target_noise * noise).clamp_(-cfg.target_noise_clip, cfg.target_noise_clip)
            next_actions = (next_actions + noise).clamp_(-1.0, 1.0)
        q_next = self._q(self.critic, batch.next_obs, next_actions, next_actions,
                         batch.next_links, self.targets["critic"])  # fmt: skip
        if self.critic2 is not None:
            q2 = self._q(self.critic2, batch.next_obs, next_actions, next_actions,
                         batch.next_links, self.targets["critic2"])  # fmt: skip
            q_next = torch.minimum(q_next, q2)
        gamma = cfg.gamma if batch.discount is None else batch.discount[:, None]
        return batch.rewards + gamma * (~batch.terminated).float()[:, None] * q_next

    def update(self, batch: Transitions) -> Metrics:
        """One update on B/N joint transitions × N agents: critic(s), then actor and targets
        (with the per-agent learner's warm-up and policy delay)."""
        cfg = self.config
        target = self.td_target(batch)  # [B, N]
        q = self._q(self.critic, batch.obs, batch.actions, batch.actions, batch.links)
        critic_loss = (target - q).square().mean(dim=0)  # [N], each agent's
        critic_norm = self._descend("critic", critic_loss.mean())
        if self.critic2 is not None:
            q2 = self._q(self.critic2, batch.obs, batch.actions, batch.actions, batch.links)
            self._descend("critic2", (target - q2).square().mean())
        self.critic_updates += 1
        critic_step = {"critic_loss": critic_loss.detach(), "q": q.detach().mean(dim=0),
                       "critic_grad_norm": critic_norm.expand(self.num_agents)}  # fmt: skip
        delayed = (self.critic_updates - 1 - cfg.critic_warmup) % cfg.policy_delay
        if self.critic_updates <= cfg.critic_warmup or delayed:
            if self.critic_updates <= cfg.critic_warmup:
                self._move_targets(("critic", "critic2"))
            return {**critic_step, **self._last_actor}
        actions, pre = self.actor.forward_with_preactivation(batch.obs, self.layout)
        viewed = actions if cfg.neighbourhood_actor else batch.actions  # others' a_j
        q_policy = self._q(self.critic, batch.obs, viewed, actions, batch.links)
        actor_loss = -q_policy.mean(dim=0) + cfg.actor_reg * pre.square().mean(dim=(0, 2))
        actor_norm = self._descend("actor", actor_loss.mean())
        self._move_targets(("actor", "critic", "critic2"))
        self._last_actor = {"actor_loss": actor_loss.detach(),
                            "actor_grad_norm": actor_norm.expand(self.num_agents)}  # fmt: skip
        return {**critic_step, **self._last_actor}

    def _descend(self, name: str, loss: torch.Tensor) -> torch.Tensor:
        """One Adam step of network ``name`` alone, its whole gradient clipped to grad_clip.
        Returns the norm before clipping."""
        net = self._networks()[name]
        params = list(net.parameters())
        grads = torch.autograd.grad(loss, params)
        for param, grad in zip(params, grads):
            param.grad = grad
        norm = torch.nn.utils.clip_grad_norm_(params, self.config.grad_clip, foreach=True)
        self.optimizers[name].step()
        return norm.detach()

    @torch.no_grad()
    def _move_targets(self, names) -> None:
        for name in names:
            if name in self.targets:
                net = self._networks()[name]
                for key, value in net.state_dict().items():
                    self.targets[name][key].lerp_(value, self.config.tau)

    def policy_state(self) -> dict:
        """The shared actor's weights: the same for any graph."""
        return {f"actor.{k}": v.detach().cpu().clone() for k, v in self.actor.state_dict().items()}

    def load_policy_state(self, state: dict) -> None:
        prefix = "actor."
        weights = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
        self.actor.load_state_dict(weights)

    def state_dict(self) -> dict:
        return {
            "networks": {n: net.state_dict() for n, net in self._networks().items()},
            "targets": {n: {k: v.clone() for k, v in t.items()} for n, t in self.targets.items()},
            "optimizers": {n: opt.state_dict() for n, opt in self.optimizers.items()},
            "noise_generator": self.noise_generator.get_state(),
            "critic_updates": self.critic_updates,
            "last_actor": self._last_actor,
        }

    def load_state_dict(self, state: dict) -> None:
        for name, net in self._networks().items():
            net.load_state_dict(state["networks"][name])
            for key, value in state["targets"][name].items():
                self.targets[name][key].copy_(value)
            self.optimizers[name].load_state_dict(state["optimizers"][name])
        self.noise_generator.set_state(state["noise_generator"])
        self.critic_updates = state["critic_updates"]
        self._last_actor = state["last_actor"]


def _frozen_copy(net: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in net.state_dict().items()}


if TYPE_CHECKING:  # the type checker holds the learner to its kind's contract (learner.py)
    _contract: type[OffPolicyLearner] = SharedDDPG
