"""The multi-agent particle world's physics (OpenAI MPE, SPEC §1), batched over copies.

Shapes: E copies, N trackers, P = N(N−1)/2 tracker pairs. Vectors are 2-D. Tensors are
copies-last (``[N, 2, E]``), see ``mad3pg.env.tracking``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class ContactPairs:
    """The tracker pairs (a, b), a < b, as matrices on the flat state ``[4(N+1), E]``
    (entity k's x, y, vx, vy in rows 4k..4k+3; the target, entity N, has no contacts).

    Pairwise differences and the sum of pair forces per tracker are linear maps; as matrix
    products they avoid slow reductions over the size-2 vector dimension on the CPU.
    """

    difference: torch.Tensor  # [2P, 4(N+1)]: row 2p + c gives (p_a − p_b)_c
    norm_sum: torch.Tensor  # [2P, 2P]: ‖·‖² of each pair, written to both of its rows
    incidence: torch.Tensor  # [2N, 2P]: +1 onto a, −1 onto b (Newton's third law)

    @classmethod
    def build(cls, num_agents: int, device: torch.device | str = "cpu") -> ContactPairs:
        pairs = [(a, b) for a in range(num_agents) for b in range(a + 1, num_agents)]
        difference = torch.zeros(2 * len(pairs), 4 * (num_agents + 1))
        norm_sum = torch.zeros(2 * len(pairs), 2 * len(pairs))
        incidence = torch.zeros(2 * num_agents, 2 * len(pairs))
        for p, (a, b) in enumerate(pairs):
            for c in range(2):
                difference[2 * p + c, 4 * a + c] = 1.0
                difference[2 * p + c, 4 * b + c] = -1.0
                incidence[2 * a + c, 2 * p + c] = 1.0
                incidence[2 * b + c, 2 * p + c] = -1.0
            norm_sum[2 * p : 2 * p + 2, 2 * p : 2 * p + 2] = 1.0
        return cls(difference.to(device), norm_sum.to(device), incidence.to(device))


def contact_force(
    state: torch.Tensor, pairs: ContactPairs, size: float, strength: float, margin: float
) -> torch.Tensor:
    """MPE's soft contact force on every tracker, summed over the others (SPEC §1):

    ``f_ab = strength · (p_a − p_b)/d · margin·log(1 + exp((2·size − d)/margin))``,
    ``d = ‖p_a − p_b‖``, and ``f_ba = −f_ab``.

    state  # [N+1, 4, E]  ->  force  # [N, 2, E]
    """
    delta = pairs.difference @ state.view(-1, state.shape[-1])  # [2P, E]
    dist = pairs.norm_sum.mm(delta * delta).sqrt_()  # [2P, E], each pair's d twice
    overlap = torch.rsub(dist, 2.0 * size)  # 2·size − d
    # margin·softplus(overlap/margin) in its overflow-free form relu(x) + m·log1p(exp(−|x|/m));
    # torch's own softplus takes ~10× longer here (no vectorised CPU kernel). The exponent is
    # floored at −20, as softplus thresholds at 20 (the error is below 1e-11): torch takes slow
    # paths for log1p of arguments under 1e-10 and for subnormal floats.
    penetration = overlap.abs().mul_(-1.0 / margin).clamp_min_(-20.0).exp_().log1p_()
    penetration.mul_(margin)
    penetration += overlap.relu_()
    pair_force = delta.mul_(penetration.div_(dist.clamp_min_(1e-12))).mul_(strength)  # [2P, E]
    return (pairs.incidence @ pair_force).view(-1, 2, state.shape[-1])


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
