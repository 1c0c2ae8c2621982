"""The multi-agent particle world's physics (OpenAI MPE), batched over copies.

Shapes: E copies, N trackers, P = N(N−1)/2 tracker pairs. Vectors are 2-D. Tensors are
copies-last (``[N, 2, E]``), see ``mad3pg.env.tracking``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class ContactPairs:
    """The tracker pairs (a, b), a < b, all N(N−1)/2 of them (the target has no contacts).

    Kept as two index vectors: the pair tensors of a step are then ``[P, 2, E]`` (2.5M numbers
    at N = 100, E = 250), where matrices over the flat state would grow as N⁴.
    """

    first: torch.Tensor  # [P] long: a
    second: torch.Tensor  # [P] long: b

    @classmethod
    def build(cls, num_agents: int, device: torch.device | str = "cpu") -> ContactPairs:
        first, second = torch.triu_indices(num_agents, num_agents, offset=1, device=device)
        return cls(first, second)

    def __len__(self) -> int:
        return self.first.numel()


def contact_force(
    state: torch.Tensor, pairs: ContactPairs, size: float, strength: float, margin: float
) -> torch.Tensor:
    """MPE's soft contact force on every tracker, summed over the others:

    ``f_ab = strength · (p_a − p_b)/d · margin·log(1 + exp((2·size − d)/margin))``,
    ``d = ‖p_a − p_b‖``, and ``f_ba = −f_ab``.

    state  # [N+1, 4, E]  ->  force  # [N, 2, E]
    """
    pos = state[:-1, :2]  # [N, 2, E]
    delta = pos.index_select(0, pairs.first) - pos.index_select(0, pairs.second)  # [P, 2, E]
    dist = (delta[:, 0].square() + delta[:, 1].square()).sqrt_()  # [P, E]
    overlap = torch.rsub(dist, 2.0 * size)  # 2·size − d
    # margin·softplus(overlap/margin) in its overflow-free form relu(x) + m·log1p(exp(−|x|/m));
    # torch's own softplus takes ~10× longer here (no vectorised CPU kernel). The exponent is
    # floored at −20, as softplus thresholds at 20 (the error is below 1e-11): torch takes slow
    # paths for log1p of arguments under 1e-10 and for subnormal floats.
    penetration = overlap.abs().mul_(-1.0 / margin).clamp_min_(-20.0).exp_().log1p_()
    penetration.mul_(margin)
    penetration += overlap.relu_()
    scale = penetration.div_(dist.clamp_min_(1e-12)).mul_(strength)  # [P, E]
    pair_force = delta.mul_(scale[:, None])  # [P, 2, E]: on a; b gets the opposite
    force = torch.zeros_like(pos)
    force.index_add_(0, pairs.first, pair_force)
    return force.index_add_(0, pairs.second, pair_force, alpha=-1.0)


@dataclass(frozen=True)
class ContactModel:
    """What it takes to predict the contact force from the trackers' positions (the env's
    ``tracker_size``, ``contact_force``, ``contact_margin``) and to answer it with an action
    (``sensitivity``, force per unit action)."""

    size: float
    strength: float
    margin: float
    sensitivity: float

    @classmethod
    def of(cls, config) -> ContactModel | None:
        """A ``TrackingConfig``'s contact model, or None when it has no contacts."""
        if not config.contacts:
            return None
        return cls(config.tracker_size, config.contact_force, config.contact_margin,
                   config.sensitivity)  # fmt: skip


def push_from(relative: torch.Tensor, mask: torch.Tensor, model: ContactModel) -> torch.Tensor:
    """The contact force on a tracker from the trackers at ``relative`` positions p_j − p_i
    where ``mask`` is 1, ``contact_force``'s formula read from the tracker's side:
    Σ_j −(p_j − p_i)/d · strength · margin·log(1 + exp((2·size − d)/margin)).

    relative  # [..., K, 2], mask  # [..., K]  ->  force  # [..., 2]
    """
    dist = torch.linalg.vector_norm(relative, dim=-1).clamp_min(1e-12)  # [..., K]
    penetration = model.margin * torch.nn.functional.softplus(
        (2 * model.size - dist) / model.margin
    )
    scale = penetration * model.strength / dist * mask
    return -(relative * scale[..., None]).sum(dim=-2)


def integrate(
    pos: torch.Tensor,
    vel: torch.Tensor,
    force: torch.Tensor,
    *,
    dt: float,
    damping: float,
    mass: float,
    max_speed: float | None,
) -> None:
    """One semi-implicit Euler step, in place, exactly as MPE's ``World.integrate_state``:

    ``v ← v·(1 − damping) + (F/m)·dt``, clamp ``‖v‖`` to ``max_speed``, then ``p ← p + v·dt``.

    pos, vel, force  # [N, 2, E]
    """
    vel.mul_(1.0 - damping).add_(force, alpha=dt / mass)
    if max_speed is not None:
        speed = torch.linalg.vector_norm(vel, dim=1, keepdim=True)  # [N, 1, E]
        vel.mul_((max_speed / speed.clamp_min_(1e-12)).clamp_max_(1.0))
    pos.add_(vel, alpha=dt)
