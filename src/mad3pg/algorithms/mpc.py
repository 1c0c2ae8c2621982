"""A full-information receding-horizon planner (MPC): a yardstick, not a distributed policy.

It sees the true state of every tracker and of the target (the env it acts in, given by
``bind_env``), predicts the target at constant velocity, and picks all trackers' actions over
the next H steps to maximise eq. (9) summed over agents and steps, for the env's own k, m and
graph (A, B). It applies the first action and plans again at the next step, from the previous
plan shifted by one step.

Without contacts the dynamics are linear (``mad3pg.env.physics.integrate``, no speed cap):
with a = 1 − damping and b = dt·sensitivity/mass,

    v_{k+1} = a·v_k + b·u_k,   p_{k+1} = p_k + dt·v_{k+1}
    ⇒ p_k = p̄_k + Σ_j G_kj·u_j,   p̄_k = p_0 + dt·(a + … + a^k)·v_0,
      G_kj = dt·b·(1 + a + … + a^{k−1−j}) for j < k, else 0.

Eq. (9)'s −Σ_i r_i = k Σ_ij α_ij ‖p_i − p_j‖² + m Σ_i β_i ‖p_i − p_T‖² is pᵀQp − 2m(β⊙p_T)ᵀp
+ const per coordinate, with Q = k(D_out + D_in − A − Aᵀ) + m·diag(β) ⪰ 0 (D: degrees). So a
plan is a box-constrained convex quadratic program,

    min_{u ∈ [−1, 1]^{H×N×2}} J(u) = Σ_{k=1..H} p_kᵀ Q p_k − 2m (β ⊙ p_T,k)ᵀ p_k,
    ∇J = 2 Gᵀ(Q P − mβ P_T) = 2 (GᵀG)(Q U) + 2 Gᵀ(Q P̄ − mβ P_T),

solved by projected gradient with Nesterov's acceleration (FISTA), step 1/L,
L = 2 λ_max(GᵀG) λ_max(Q). The contact force of the current step is known from the current
state and enters p̄ (it pushes u_0 like an action); later contacts are not modelled, which cost
10–20× more and gained nothing (issue 28). A speed cap (``max_speed``) is not modelled either.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from mad3pg.algorithms.learner import FixedController, Learner, LearnerSpec
from mad3pg.env import physics
from mad3pg.env.tracking import TrackingConfig, TrackingEnv
from mad3pg.options import require_field_types, require_integers
from mad3pg.topology import Topology

# FISTA needs iterations in proportion to √κ, κ = λ_max(Q)/λ_min(Q) (Nesterov): the defaults
# (30 per step, 500 at the first) suffice up to κ = 100 (paper-n3: 16, tree-10: 84) and are
# scaled by √(κ/100) above it. grid-10x10 (κ = 2581) gets 153 per step: with 30 it scored
# −0.0353 on its first 100 starts, below the consensus law's −0.0338; with 150, −0.0235.
WELL_CONDITIONED = 100.0
BASE_ITERATIONS, BASE_FIRST_ITERATIONS = 30, 500
# Above this many trackers Q is used as a sparse matrix (N + 2·|links| entries): at N = 100 on
# grid-10x10 a solver iteration takes 58 ms with it, 81 ms dense (E = 1000, one thread).
DENSE_COST_MAX_AGENTS = 15


@dataclass(frozen=True)
class MPCConfig:
    """The planner's horizon and its solver's iterations."""

    horizon: int = 20
    """H, the steps each plan looks ahead (eq. (9) summed over them)."""
    iterations: int | None = None
    """Solver (FISTA) iterations per step, from the previous plan shifted by one step. None:
    30, times √(κ/100) where the plan's cost matrix Q has a condition number κ above 100
    (grid-10x10: 153)."""
    first_iterations: int | None = None
    """Solver iterations at an episode's first step, which has no previous plan. None: 500,
    or 10 × the per-step iterations where that is more."""

    def __post_init__(self) -> None:
        require_field_types(self)
        chosen = [n for n in ("iterations", "first_iterations") if getattr(self, n) is not None]
        require_integers(self, ("horizon", *chosen))

    def solver_iterations(self, condition: float) -> tuple[int, int]:
        """(per step, first step) for a plan whose Q has condition number ``condition``."""
        scale = max(1.0, math.sqrt(condition / WELL_CONDITIONED))
        steps = self.iterations or math.ceil(BASE_ITERATIONS * scale)
        return steps, self.first_iterations or max(BASE_FIRST_ITERATIONS, 10 * steps)


@dataclass(frozen=True)
class PlanModel:
    """The linear model above for one task: p_k = p̄_k + Σ_j G_kj u_j and the cost matrix Q."""

    gain: torch.Tensor  # G  [H, H]: row k−1 for p_k, column j for u_j
    drift: torch.Tensor  # dt·(a + … + a^k)  [H]: how v_0 moves p_k
    cost: torch.Tensor  # Q  [N, N], dense or sparse (CSR)
    target_weight: torch.Tensor  # m·β  [N]
    step_size: float  # 1/L
    condition: float  # κ(Q) = λ_max(Q)/λ_min(Q), which sets the iterations a plan needs
    dt: float
    sensitivity: float

    @classmethod
    def build(cls, topology: Topology, config: TrackingConfig, horizon: int) -> PlanModel:
        a, dt = 1.0 - config.damping, config.dt
        b = dt * config.sensitivity / config.mass
        powers = a ** torch.arange(horizon + 1, dtype=torch.float64)  # a^0 … a^H
        partial = torch.cumsum(powers, 0)  # 1 + a + … + a^l
        k, j = torch.meshgrid(torch.arange(1, horizon + 1), torch.arange(horizon), indexing="ij")
        gain = torch.where(j < k, dt * b * partial[(k - 1 - j).clamp_min(0)], 0.0)  # [H, H]
        drift = dt * (partial[1:] - 1.0)  # dt·(a + … + a^k)  [H]
        cost, target_weight = eq9_cost(topology, config.reward_k, config.reward_m)
        spectrum = torch.linalg.eigvalsh(cost)  # ascending; λ_min > 0: every agent reaches B
        lipschitz = 2 * torch.linalg.eigvalsh(gain.T @ gain)[-1] * spectrum[-1]
        if topology.num_agents > DENSE_COST_MAX_AGENTS:
            with warnings.catch_warnings():  # torch calls CSR "beta"; its matmul is all we use
                warnings.simplefilter("ignore", UserWarning)
                cost = cost.to_sparse_csr()
        return cls(gain.float(), drift.float(), cost.float(), target_weight.float(),
                   1.0 / float(lipschitz), float(spectrum[-1] / spectrum[0]), dt,
                   config.sensitivity)  # fmt: skip


def eq9_cost(topology: Topology, k: float, m: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Q = k(D_out + D_in − A − Aᵀ) + m·diag(β)  [N, N] and m·β  [N] (float64), so that
    −Σ_i r_i of eq. (9) is pᵀQp − 2(mβ⊙p_T)ᵀp + m Σ_i β_i‖p_T‖² per coordinate."""
    alpha = topology.adjacency().double()  # [N, N], row i: whom i listens to
    beta = topology.target_links().double()  # [N]
    degrees = torch.diag(alpha.sum(1) + alpha.sum(0))
    return k * (degrees - alpha - alpha.T) + m * torch.diag(beta), m * beta


def predict(
    model: PlanModel, state: torch.Tensor, plan: torch.Tensor, contact: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Tracker positions under ``plan`` and the target's at constant velocity, steps 1..H.

    state [N+1, 4, E] (the env's layout), plan [N, H, 2, E], contact [N, 2, E] (this step's
    contact force) -> positions [N, H, 2, E], target [H, 2, E]
    """
    free, target = free_response(model, state, contact)
    moved = torch.matmul(model.gain, plan.flatten(2))  # Σ_j G_kj u_j  [N, H, 2E]
    return free + moved.view_as(plan), target


def free_response(
    model: PlanModel, state: torch.Tensor, contact: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """p̄ [N, H, 2, E] (no action; this step's contact force acts as u_0 = f_c/sensitivity)
    and the target's constant-velocity path p_T,k = p_T + k·dt·v_T  [H, 2, E]."""
    n = state.shape[0] - 1
    pos, vel = state[:n, None, :2], state[:n, None, 2:]  # [N, 1, 2, E]
    free = pos + model.drift[:, None, None] * vel  # [N, H, 2, E]
    if contact is not None:
        free = free + model.gain[:, 0, None, None] * (contact[:, None] / model.sensitivity)
    steps = model.dt * torch.arange(1, len(model.drift) + 1, device=state.device)  # [H]
    target = state[n, None, :2] + steps[:, None, None] * state[n, None, 2:]  # [H, 2, E]
    return free, target


def plan_actions(
    model: PlanModel, state: torch.Tensor, plan: torch.Tensor, iterations: int,
    contact: torch.Tensor | None = None,
) -> torch.Tensor:  # fmt: skip
    """FISTA on the plan's QP from ``plan``: state [N+1, 4, E], plan [N, H, 2, E] -> the
    improved plan [N, H, 2, E], every action in [−1, 1]."""
    n, horizon = plan.shape[:2]
    free, target = free_response(model, state, contact)
    # ∇J(U) = 2·(GᵀG)·(Q U) + c, c = 2 Gᵀ(Q P̄ − mβ P_T): c is fixed for the whole plan
    offset = _apply_cost(model.cost, free) - model.target_weight[:, None, None, None] * target
    linear = 2 * torch.matmul(model.gain.T, offset.flatten(2))  # [N, H, 2E]
    curvature = 2 * model.gain.T @ model.gain  # [H, H]
    u = plan.flatten(2)  # [N, H, 2E]
    y, previous, t = u, u, 1.0
    for _ in range(iterations):
        gradient = torch.matmul(curvature, _apply_cost(model.cost, y)).add_(linear)
        u = y.sub(gradient, alpha=model.step_size).clamp_(-1.0, 1.0)  # projected step
        t_next = (1.0 + math.sqrt(1.0 + 4.0 * t * t)) / 2.0
        y = u + (t - 1.0) / t_next * (u - previous)  # Nesterov's momentum
        previous, t = u, t_next
    return u.view(n, horizon, *plan.shape[2:])


def _apply_cost(cost: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Q x over the agents: x [N, ...] -> [N, ...] (Q dense or sparse)."""
    return (cost @ x.reshape(x.shape[0], -1)).view_as(x)


class MPC(FixedController):
    """The planner behind the learner contract: it acts (from the bound env's state) and never
    learns."""

    def __init__(self, topology: Topology, config: MPCConfig | None = None) -> None:
        self.topology = topology
        self.config = config or MPCConfig()
        self.env: TrackingEnv | None = None
        self.plan: torch.Tensor | None = None  # [N, H, 2, E], the last plan

    @classmethod
    def from_spec(
        cls,
        spec: LearnerSpec,
        config: MPCConfig,
        *,
        device: str | torch.device = "cpu",
        generator: torch.Generator | None = None,
    ) -> MPC:
        return cls(spec.topology, config)

    def bind_env(self, env: TrackingEnv) -> None:
        """Plan from ``env``'s state from now on (see ``mad3pg.evaluation.bind_policy``)."""
        self.env, self.plan = env, None
        self.model = PlanModel.build(env.topology, env.config, self.config.horizon)
        self.iterations, self.first_iterations = self.config.solver_iterations(self.model.condition)
        self.contacts = env.config.contacts and env.num_agents > 1
        if self.contacts:
            self.pairs = physics.ContactPairs.build(env.num_agents, env.device)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, exploration: float = 0.0, generator=None) -> torch.Tensor:
        """The first action of a fresh plan from the bound env's true state; ``obs`` only
        checks that the env is the one acted in.  obs [E, N, D] -> actions [E, N, 2]"""
        env = self.env
        if env is None or env.num_envs != obs.shape[0]:
            raise RuntimeError(
                "the MPC plans from the env it acts in: call bind_policy(policy, env) (or "
                "bind_env) with that env before acting"
            )
        state, cfg = env.state, env.config  # [N+1, 4, E]
        contact = None
        if self.contacts:
            contact = physics.contact_force(state, self.pairs, cfg.tracker_size,
                                            cfg.contact_force, cfg.contact_margin)  # fmt: skip
        self.plan = plan_actions(self.model, state, *self._start(env), contact)
        return self.plan[:, 0].permute(2, 0, 1).contiguous()  # [E, N, 2]

    def _start(self, env: TrackingEnv) -> tuple[torch.Tensor, int]:
        """Where this step's solve starts and for how many iterations: at an episode's first
        step from rest (u = 0), else from the last plan shifted by a step (its last action
        repeated)."""
        shape = (env.num_agents, self.config.horizon, 2, env.num_envs)
        if env.t == 0 or self.plan is None or self.plan.shape != shape:
            return torch.zeros(shape, device=env.device), self.first_iterations
        shifted = torch.cat((self.plan[:, 1:], self.plan[:, -1:]), dim=1)
        return shifted, self.iterations


if TYPE_CHECKING:  # the type checker holds the learner to its kind's contract (learner.py)
    _contract: type[Learner] = MPC
