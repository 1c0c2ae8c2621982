"""DQN with shared parameters (``--algo dqn --share-params``): one Q-network Q(o_i, ·) over
the 5 moves for all agents, on a set encoder (``set_encoders.py``), so it acts on any graph.

The update is the per-agent learner's (``dqn.py``: Huber loss on the (double) DQN target,
Polyak or periodic target copies) on B agent-transitions, averaged over agents, with one clip
of the network's whole gradient norm.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from mad3pg.algorithms.dqn import (
    NUM_ACTIONS,
    DQNConfig,
    dqn_target,
    epsilon_greedy,
    epsilon_schedule,
)
from mad3pg.algorithms.learner import LearnerSpec, Metrics, OffPolicyLearner
from mad3pg.algorithms.set_encoders import SetEncoder, SlotLayout, initialised
from mad3pg.buffers import Transitions
from mad3pg.topology import Topology


class SharedQ(nn.Module):
    """Q(o_i, ·): obs [..., N, D] -> [..., N, 5]"""

    def __init__(self, width: int, hidden: int) -> None:
        super().__init__()
        self.encoder = SetEncoder(width, hidden)
        self.hidden = nn.Linear(hidden, hidden)
        self.out = nn.Linear(hidden, NUM_ACTIONS)

    def forward(self, obs: torch.Tensor, layout: SlotLayout) -> torch.Tensor:
        return self.out(F.relu(self.hidden(self.encoder(obs, layout))))


class SharedDQN:
    """One Q-network for all agents, with its target network."""

    DIAGNOSTICS: ClassVar[tuple[str, ...]] = ("loss", "q", "grad_norm")

    def __init__(self, topology: Topology, config: DQNConfig, *, slot_width: int = 4,
                 link_slots=None, device="cpu",
                 generator: torch.Generator | None = None) -> None:  # fmt: skip
        self.config, self.device = config, torch.device(device)
        self.num_agents = topology.num_agents
        self.layout = SlotLayout.build(topology, slot_width, link_slots).to(self.device)
        self.q = initialised(SharedQ(slot_width, config.hidden), generator, "torch").to(device)
        self.q_target = {k: v.detach().clone() for k, v in self.q.state_dict().items()}
        self.optimizer = torch.optim.Adam(self.q.parameters(), lr=config.lr, fused=True)
        self.updates = 0

    @classmethod
    def from_spec(cls, spec: LearnerSpec, config: DQNConfig, *, device="cpu",
                  generator: torch.Generator | None = None) -> SharedDQN:  # fmt: skip
        return cls(spec.topology, config, slot_width=spec.slot_width, link_slots=spec.link_slots,
                   device=device, generator=generator)  # fmt: skip

    def minibatch_bytes(self, batch_size: int) -> int:
        return 4 * 4 * batch_size * 4 * self.config.hidden

    def exploration(self, progress: float) -> float:
        return epsilon_schedule(self.config, progress)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, exploration: float = 0.0, generator=None) -> torch.Tensor:
        """obs [E, N, D] -> move indices [E, N], ε-greedy with ε = ``exploration``."""
        return epsilon_greedy(self.q(obs, self.layout).argmax(dim=-1), exploration, generator)

    def update(self, batch: Transitions) -> Metrics:
        """One Huber-loss step on B/N joint transitions × N agents, then the target update."""
        cfg = self.config
        with torch.no_grad():
            next_q_target = torch.func.functional_call(self.q, self.q_target,
                                                       (batch.next_obs, self.layout))  # fmt: skip
            next_q_online = self.q(batch.next_obs, self.layout) if cfg.double else None
            target = dqn_target(batch.rewards, batch.terminated[:, None], next_q_target,
                                cfg.gamma, next_q_online)  # fmt: skip
        q = self.q(batch.obs, self.layout).gather(-1, batch.actions[..., None]).squeeze(-1)
        loss = F.smooth_l1_loss(q, target, reduction="none").mean(dim=0)  # [N]
        self.optimizer.zero_grad(set_to_none=True)
        loss.mean().backward()
        norm = torch.nn.utils.clip_grad_norm_(list(self.q.parameters()), cfg.grad_clip)
        self.optimizer.step()
        self.updates += 1
        with torch.no_grad():
            weights = self.q.state_dict()
            for key, value in self.q_target.items():
                if cfg.target_update_every == 0:
                    value.lerp_(weights[key], cfg.tau)
                elif self.updates % cfg.target_update_every == 0:
                    value.copy_(weights[key])
        return {"loss": loss.detach(), "q": q.detach().mean(dim=0),
                "grad_norm": norm.detach().expand(self.num_agents)}  # fmt: skip

    def policy_state(self) -> dict:
        return {f"q.{k}": v.detach().cpu().clone() for k, v in self.q.state_dict().items()}

    def load_policy_state(self, state: dict) -> None:
        self.q.load_state_dict({k[2:]: v for k, v in state.items() if k.startswith("q.")})

    def state_dict(self) -> dict:
        return {"q": self.q.state_dict(), "q_target": self.q_target,
                "optimizer": self.optimizer.state_dict(), "updates": self.updates}  # fmt: skip

    def load_state_dict(self, state: dict) -> None:
        self.q.load_state_dict(state["q"])
        for key, value in state["q_target"].items():
            self.q_target[key].copy_(value)
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = state["updates"]


if TYPE_CHECKING:  # the type checker holds the learner to its kind's contract (learner.py)
    _contract: type[OffPolicyLearner] = SharedDQN
