"""Set encoders: eq. (8) observations read as sets, so one network serves any graph.

An agent's observation is a self part X_i and K slots of width w (4, or 5 with a link flag):
its neighbours' α_ij·X̃_j, its target slot β_i·X̃_T, and padding. ``SlotLayout`` (env) reads which
slot is which from the graph; ``SetEncoder`` maps an observation to a fixed width whatever
the slots,

    h_i = ReLU(W [X_i, Σ_j α_ij X̃_j, β_i X̃_T, β_i, d_i, mean_j φ(α_ij X̃_j, α_ij)]),

d_i the number of neighbour slots, φ a ReLU layer shared by all slots, the sums and mean over
i's neighbour slots only (masked). The plain sum Σ_j α_ij X̃_j is what the consensus law
reads (``consensus.py``), so the law lies within the actor's reach on every graph; the mean of
φ is invariant to the slots' order and count. ``SharedActor``: a_i = tanh(W_2 ReLU(W_1 h_i)),
or that as a residual on the consensus law.
The shared learners (``shared_ddpg.py``, ``shared_ppo.py``) build on them.
"""

from __future__ import annotations

import math
from typing import TypeVar

import torch
from torch import nn
from torch.nn import functional as F

from mad3pg.algorithms.consensus import ConsensusConfig, compensated_action, linear_local_action
from mad3pg.env.physics import ContactModel
from mad3pg.env.tracking import SlotLayout

ACTION_SIZE = 2


class SetEncoder(nn.Module):
    """Eq. (8) observations of any slot layout -> ``hidden`` features (module docstring).
    obs [..., N, D] (D = 4 + K·w) -> [..., N, hidden]"""

    def __init__(self, width: int, hidden: int) -> None:
        super().__init__()
        self.slot = nn.Linear(width + 1, hidden)  # φ(α X̃_j, α)
        # X_i, Σ_j α X̃_j, β X̃_T, β, d_i, mean φ
        self.merge = nn.Linear(4 + width + width + 1 + 1 + hidden, hidden)

    def forward(self, obs: torch.Tensor, layout: SlotLayout) -> torch.Tensor:
        w = layout.width
        own = obs[..., :4]
        slots = obs[..., 4:].unflatten(-1, (-1, w))[..., : layout.weight.shape[1], :]  # [.., K, w]
        neighbour = layout.neighbour.to(obs.dtype)[..., None]  # [N, K, 1]
        weight = layout.weight[..., None].expand(*slots.shape[:-1], 1)
        degree = neighbour.sum(dim=-2)  # [N, 1]
        summed = (slots * neighbour).sum(dim=-2)  # Σ_j α_ij X̃_j
        encoded = F.relu(self.slot(torch.cat([slots, weight], dim=-1)))
        pooled = (encoded * neighbour).sum(dim=-2) / degree.clamp_min(1.0)
        target = layout.target.to(obs.dtype)[..., None]  # [N, K, 1]
        target_slot = (slots * target).sum(dim=-2)
        beta = (layout.weight[..., None] * target).sum(dim=-2)  # [N, 1]
        lead = obs.shape[:-2]
        parts = [own, summed, target_slot, beta.expand(*lead, -1, -1),
                 degree.expand(*lead, -1, -1), pooled]  # fmt: skip
        return F.relu(self.merge(torch.cat(parts, dim=-1)))


class SharedActor(nn.Module):
    """a_i = tanh(W_2 ReLU(W_1 h_i)), h_i = the set encoding of o_i.

    ``law_gains`` (K_p, K_d): a residual on the consensus law (``consensus.py``),
    a_i = clip(u_i + tanh(W_2 ReLU(W_1 h_i)), −1, 1), u_i the law's clipped action read from
    the same slots. With W_2 started at zero (``start_at_law``) the untrained actor is the law,
    so learning starts from the best distributed controller we know instead of from noise.
    ``law_contacts`` (c, the env's contact model): the law with ``contact_compensation`` c.
    ``law_linear`` (gains, the env's contact model): a residual on the linear local law
    (``consensus.linear_local_action``) instead.

    ``message_rounds`` R > 0: before acting, the agents exchange R rounds of messages along
    the graph's links within the step, each round

        m_j = ReLU(W_m h_j),   h_i ← ReLU(W_u [h_i, Σ_j α_ij m_j / Σ_j α_ij]),

    over i's neighbour slots (the same weights every round), so a_i reads its R-hop
    in-neighbourhood's observations: the channel whose hand-made law (a neighbour's action
    of the same step) takes 8-29% of the law-to-MPC margin on the directed graphs
    (``results/information_ceiling.md``). It needs the whole joint observation [..., N, D]
    and the layout's ``source``."""

    def __init__(
        self,
        width: int,
        hidden: int,
        law_gains: tuple[float, float] | None = None,
        law_contacts: tuple[float, ContactModel] | None = None,
        law_linear: tuple[tuple[float, ...], ContactModel | None] | None = None,
        message_rounds: int = 0,
    ):
        super().__init__()
        self.encoder = SetEncoder(width, hidden)
        self.hidden = nn.Linear(hidden, hidden)
        self.out = nn.Linear(hidden, ACTION_SIZE)
        self.law_gains = law_gains
        self.law_contacts = law_contacts if law_gains is not None else None
        self.law_linear = law_linear
        self.message_rounds = message_rounds
        if message_rounds:  # registered last: without them, the same draws as before
            self.message = nn.Linear(hidden, hidden)
            self.update = nn.Linear(2 * hidden, hidden)

    @property
    def residual(self) -> bool:
        return self.law_gains is not None or self.law_linear is not None

    def start_at_law(self) -> SharedActor:
        with torch.no_grad():
            self.out.weight.zero_()
            self.out.bias.zero_()
        return self

    def forward_with_preactivation(self, obs: torch.Tensor, layout: SlotLayout):
        """obs [..., N, D] -> (actions, the tanh's input), each [..., N, 2]"""
        features = self.encoder(obs, layout)
        for _ in range(self.message_rounds):
            features = self.listen(features, layout)
        pre = self.out(F.relu(self.hidden(features)))
        if self.law_linear is not None:
            gains, contact = self.law_linear
            law = linear_local_action(obs, gains, layout, contact)
        elif self.law_gains is not None:
            law = compensated_action(obs, *self.law_gains, layout, self.law_contacts)
        else:
            return torch.tanh(pre), pre
        return (law + torch.tanh(pre)).clamp(-1.0, 1.0), pre

    def forward(self, obs: torch.Tensor, layout: SlotLayout) -> torch.Tensor:
        return self.forward_with_preactivation(obs, layout)[0]

    def listen(self, features: torch.Tensor, layout: SlotLayout) -> torch.Tensor:
        """One round of messages (class doc): features [..., N, H] -> [..., N, H]"""
        if layout.source is None:
            raise ValueError("message rounds need the layout's source (SlotLayout.build)")
        heard = F.relu(self.message(features))[..., layout.source, :]  # [..., N, K, H]
        weight = (layout.weight * layout.neighbour)[..., None]  # [N, K, 1]
        mean = (heard * weight).sum(dim=-2) / weight.sum(dim=-2).clamp_min(1e-12)
        return F.relu(self.update(torch.cat([features, mean], dim=-1)))


Net = TypeVar("Net", bound=nn.Module)


def initialised(net: Net, generator: torch.Generator | None, init: str) -> Net:
    """Every layer drawn from ``generator``: ``torch``, nn.Linear's U(±1/√fan_in) for weights
    and biases, or ``glorot``, Glorot-uniform weights and zero biases."""
    with torch.no_grad():
        for layer in net.modules():
            if isinstance(layer, nn.Linear):
                fan_out, fan_in = layer.weight.shape
                bound = math.sqrt(6 / (fan_in + fan_out)) if init == "glorot" else fan_in**-0.5
                layer.weight.uniform_(-bound, bound, generator=generator)
                if init == "glorot":
                    layer.bias.zero_()
                else:
                    layer.bias.uniform_(-(fan_in**-0.5), fan_in**-0.5, generator=generator)
    return net


def residual_gains(config) -> tuple[float, float] | None:
    """The (K_p, K_d) a residual actor starts at (a learner config's ``residual_law`` with
    ``law_gain_p``/``law_gain_d``, the law's own where None), or None for a plain actor or one
    started at a linear law (``law_linear_gains``, ``residual_linear``)."""
    if not config.residual_law or config.law_linear_gains is not None:
        return None
    law = ConsensusConfig()
    gain_p = law.gain_p if config.law_gain_p is None else config.law_gain_p
    return gain_p, law.gain_d if config.law_gain_d is None else config.law_gain_d


def residual_contacts(config, contact: ContactModel | None) -> tuple[float, ContactModel] | None:
    """(c, the env's contact model) of a residual actor whose law answers the contact force
    (a learner config's ``law_contact_compensation`` c > 0), or None."""
    weight = config.law_contact_compensation
    return (weight, contact) if config.residual_law and weight > 0 and contact else None


def residual_linear(config, contact: ContactModel | None):
    """(gains, the env's contact model) of a residual actor started at a linear local law (a
    learner config's ``law_linear_gains``), or None."""
    gains = config.law_linear_gains
    return (tuple(gains), contact) if config.residual_law and gains is not None else None


def shared_actor(
    width: int,
    hidden: int,
    law_gains: tuple[float, float] | None,
    generator: torch.Generator | None,
    init="torch",
    law_contacts: tuple[float, ContactModel] | None = None,
    law_linear: tuple[tuple[float, ...], ContactModel | None] | None = None,
    message_rounds: int = 0,
) -> SharedActor:
    """The shared actor drawn from ``generator``; with ``law_gains``, a residual on the
    consensus law at those gains (and ``law_contacts``), or with ``law_linear`` on that linear
    local law, started at the law; with ``message_rounds``, its agents talking first."""
    actor = SharedActor(width, hidden, law_gains, law_contacts, law_linear, message_rounds)
    actor = initialised(actor, generator, init)
    return actor.start_at_law() if actor.residual else actor
