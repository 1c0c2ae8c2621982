"""Independent PPO: each agent its own Gaussian actor and value function.

Clipped surrogate objective (Schulman et al. 2017, eq. 7), GAE(λ) advantages (Schulman et al.
2016, eq. 16), a value loss and an entropy bonus, several epochs of minibatches per rollout.
The N agents' networks are stacked like the DDPG family's, so one batched matmul serves all.

Bounded actions: the policy is a Gaussian N(μ_i(o_i), σ_i²) whose mean comes out of a tanh,
so μ ∈ [-1, 1]; a sample is stored and scored *unclipped* and the env clips it to [-1, 1]
(as in Stable-Baselines3 and CleanRL). The deterministic policy acts with μ.

Shapes: T steps, E env copies, N agents, D padded observation size, A = 2 action size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import torch

from mad3pg.algorithms.learner import LearnerSpec, Metrics, OnPolicyLearner, RolloutSchedule
from mad3pg.buffers import Transitions
from mad3pg.networks import StackedMLP, per_agent_clip_, prefix_mask
from mad3pg.options import (
    RESIDUAL_LAW_REPLACES,
    require_field_types,
    require_integers,
    require_non_negative,
    require_positive,
    require_residual_gains,
    require_shared,
    require_unit_interval,
)
from mad3pg.topology import Topology

ACTION_SIZE = 2


@dataclass(frozen=True)
class PPOConfig:
    """Defaults are the usual, well-tested PPO settings (Stable-Baselines3 / CleanRL:
    lr 3e-4, γ 0.99, λ 0.95, clip 0.2, 10 epochs, value coefficient 0.5, gradient norm 0.5,
    state-independent log σ starting at 0; entropy 0.01 as MAPPO uses on the MPE tasks,
    and few large minibatches as MAPPO does); ``--paper-hparams`` applies the paper's Table 2
    where it applies (lr 0.01, γ 0.95, 64-unit layers). One rollout is one round of E
    episodes (E × 100 transitions per agent)."""

    lr: float = 3e-4
    """Adam learning rate of all the learner's networks."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """λ of the generalised advantage estimate."""
    clip_range: float = 0.2
    """ε of the clipped surrogate: the ratio π/π_old is clipped to [1 − ε, 1 + ε]."""
    epochs: int = 10
    """Passes over each rollout."""
    minibatches: int = 4
    """Minibatches per pass (each holds rollout size / minibatches transitions per agent)."""
    value_coef: float = 0.5
    """Weight of the value loss 0.5·(V − return)²."""
    entropy_coef: float = 0.01
    """Weight of the entropy bonus."""
    grad_clip: float = 0.5
    """Gradient norm limit, per agent and per network (actor with log σ, value function)."""
    hidden: int = 64
    """Units in each of the two hidden ReLU layers."""
    log_std_init: float = 0.0
    """Initial log σ of every action dimension (σ = 1)."""
    share_params: bool = False
    """One actor, log σ and value function for all agents, on set encoders that read any
    graph (``shared_ppo.py``)."""
    residual_law: bool = False
    """The shared actor's mean is a learned correction to the consensus law, starting at the
    law (``set_encoders.SharedActor``); needs ``share_params``."""
    law_gain_p: float | None = None
    """K_p of the law the residual actor starts at (``residual_law``); None: the law's own
    (``ConsensusConfig``). A graph's tuned gains start it from the retuned law."""
    law_gain_d: float | None = None
    """K_d of the law the residual actor starts at, as ``law_gain_p``."""
    law_contact_compensation: float = 0.0
    """c, the weight of the residual actor's law's answer to the observed neighbours' contact
    force (``ConsensusConfig.contact_compensation``; ``residual_law``)."""
    law_linear_gains: tuple[float, ...] | None = None
    """Start the residual actor at the linear local law with these gains instead of the
    consensus law (``consensus.linear_local_action``: S_p, S_v, T_p, T_v, v_i, S_p/d, S_v/d,
    and an eighth, c, on the observed contacts), such as those ``mad3pg tune-law --family
    linear`` finds; not with ``law_gain_p``, ``law_gain_d`` or ``law_contact_compensation``."""
    message_rounds: int = 0
    """R > 0: the shared actor's agents exchange R rounds of learned messages along the
    graph's links before each action, so a_i reads its R-hop in-neighbourhood
    (``set_encoders.SharedActor``); beyond eq. (8), a channel of R messages per link and
    step. Needs ``share_params`` and fixed links."""

    REPLACES: ClassVar[dict[str, tuple[str, ...]]] = RESIDUAL_LAW_REPLACES

    def __post_init__(self) -> None:
        require_field_types(self)
        require_shared(self, "residual_law")
        require_residual_gains(self)
        require_shared(self, "message_rounds")
        require_integers(self, ("epochs", "minibatches", "hidden"))
        require_integers(self, ("message_rounds",), minimum=0)
        require_positive(self, ("lr", "clip_range", "grad_clip"))
        require_non_negative(self, ("value_coef", "entropy_coef"))
        require_unit_interval(self, ("gamma", "gae_lambda"))

    @property
    def rollout(self) -> RolloutSchedule:
        return RolloutSchedule(self.minibatches)


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    truncated: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE(λ) advantages and λ-returns over a rollout, all ``[T, ...]``.

    δ_t = r_t + γ·(1 − terminated_t)·V(o_{t+1}) − V(o_t), and
    A_t = δ_t + γλ·(1 − terminated_t)(1 − truncated_t)·A_{t+1}.
    ``next_values`` is V of the observation *after* step t, so at a time limit (truncated,
    not terminated) the value of the final observation is bootstrapped; the recursion stops
    at every episode end. Returns (advantages, advantages + values)."""
    not_terminal = (~terminated).to(values.dtype)
    continues = not_terminal * (~truncated).to(values.dtype)
    deltas = rewards + gamma * not_terminal * next_values - values
    advantages = torch.empty_like(values)
    running = torch.zeros_like(values[0])
    for t in reversed(range(rewards.shape[0])):  # a loop over time only, vectorised in E, N
        running = deltas[t] + gamma * lam * continues[t] * running
        advantages[t] = running
    return advantages, advantages + values


def gaussian_log_prob(actions: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor):
    """log N(actions; mean, diag σ²), summed over the action dimensions (the last)."""
    z = (actions - mean) * torch.exp(-log_std)
    return (-0.5 * z.square() - log_std - 0.5 * math.log(2 * math.pi)).sum(dim=-1)


def clipped_surrogate_loss(
    log_prob: torch.Tensor,
    old_log_prob: torch.Tensor,
    advantages: torch.Tensor,
    clip_range: float,
) -> torch.Tensor:
    """−mean_b min(ρ·A, clip(ρ, 1 − ε, 1 + ε)·A), ρ = π(a|o)/π_old(a|o); inputs [N, B] -> [N]"""
    ratio = torch.exp(log_prob - old_log_prob)
    clipped = ratio.clamp(1 - clip_range, 1 + clip_range)
    return -torch.minimum(ratio * advantages, clipped * advantages).mean(dim=-1)


class PPO:
    """N independent PPO agents, stacked: actors μ_i(o_i) with log σ_i, value functions V_i(o_i)."""

    DIAGNOSTICS: ClassVar[tuple[str, ...]] = (
        "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction",
    )  # fmt: skip

    def __init__(
        self,
        topology: Topology,
        obs_sizes: list[int],
        obs_dim: int,
        config: PPOConfig | None = None,
        *,
        device: str | torch.device = "cpu",
        generator: torch.Generator | None = None,
    ) -> None:
        self.config = cfg = config or PPOConfig()
        self.device = torch.device(device)
        n, mask = topology.num_agents, prefix_mask(obs_sizes, obs_dim)
        self.actor = StackedMLP(
            mask, ACTION_SIZE, hidden=cfg.hidden, tanh_output=True, generator=generator
        ).to(self.device)
        self.critic = StackedMLP(mask, 1, hidden=cfg.hidden, generator=generator).to(self.device)
        self.log_std = torch.nn.Parameter(
            torch.full((n, ACTION_SIZE), cfg.log_std_init, device=self.device)
        )
        self.optimizer = torch.optim.Adam(
            [self.actor.params, self.log_std, self.critic.params], lr=cfg.lr, eps=1e-5
        )
        self.updates = 0  # the loop's checkpoint counts them across a resume

    @classmethod
    def from_spec(
        cls,
        spec: LearnerSpec,
        config: PPOConfig,
        *,
        device: str | torch.device = "cpu",
        generator: torch.Generator | None = None,
    ) -> PPO:
        return cls(spec.topology, list(spec.obs_sizes), spec.obs_dim, config, device=device,
                   generator=generator)  # fmt: skip

    def exploration(self, progress: float) -> float:
        """PPO explores by sampling its own policy (1), whatever the progress."""
        return 1.0

    @torch.no_grad()
    def act(
        self,
        obs: torch.Tensor,
        exploration: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """obs [E, N, D] -> actions [E, N, A]: the mean μ_i(o_i), or with ``exploration`` > 0 a
        sample of N(μ, σ²) (unclipped: the env clips, the rollout keeps the sample)."""
        mean = self.actor(obs.transpose(0, 1)).transpose(0, 1)
        if exploration <= 0:
            return mean
        noise = torch.randn(mean.shape, generator=generator, device=mean.device)
        return mean + self.log_std.exp() * noise

    def values(self, obs: torch.Tensor) -> torch.Tensor:
        """V_i(o_i): obs [..., N, D] -> [..., N]"""
        flat = obs.reshape(-1, *obs.shape[-2:]).transpose(0, 1)  # [N, B, D]
        return self.critic(flat).squeeze(-1).T.reshape(obs.shape[:-1])

    def learn(self, rollout: Transitions, generator: torch.Generator) -> Metrics:
        """PPO on one rollout (fields ``[T, E, ...]``); returns the ``DIAGNOSTICS``, each
        agent's mean over the gradient steps (``[N]`` each), and counts the steps in
        ``updates``."""
        cfg = self.config
        n = self.log_std.shape[0]
        with torch.no_grad():
            values = self.values(rollout.obs)  # [T, E, N]
            next_values = self.values(rollout.next_obs)
            advantages, returns = gae(
                rollout.rewards,
                values,
                next_values,
                rollout.terminated[..., None].expand_as(values),
                rollout.truncated[..., None].expand_as(values),
                cfg.gamma,
                cfg.gae_lambda,
            )
        # agent-major flat batches: obs [N, M, D], actions [N, M, A], the rest [N, M]
        obs = rollout.obs.reshape(-1, n, rollout.obs.shape[-1]).transpose(0, 1)
        actions = rollout.actions.reshape(-1, n, ACTION_SIZE).transpose(0, 1)
        advantages, returns = advantages.reshape(-1, n).T, returns.reshape(-1, n).T
        with torch.no_grad():
            old_log_prob = gaussian_log_prob(actions, self.actor(obs), self.log_std[:, None])
        data = (obs, actions, old_log_prob, advantages, returns)
        steps = []
        for _ in range(cfg.epochs):
            order = torch.randperm(obs.shape[1], generator=generator, device=generator.device)
            for index in order.to(self.device).tensor_split(cfg.minibatches):
                steps.append(self._step(*(x[:, index] for x in data)))
        self.updates += len(steps)
        return {k: torch.stack([step[k] for step in steps]).mean(dim=0) for k in steps[0]}

    def _step(self, obs, actions, old_log_prob, advantages, returns) -> dict[str, torch.Tensor]:
        """One clipped Adam step on a minibatch of every agent ([N, B, ...]); returns the
        step's diagnostics, each [N]: losses, entropy, approximate KL (mean of old − new
        log-probability) and the fraction of ratios outside the clip range."""
        cfg = self.config
        # advantages normalised per agent and minibatch
        advantages = (advantages - advantages.mean(dim=1, keepdim=True)) / (
            advantages.std(dim=1, keepdim=True) + 1e-8
        )
        log_std = self.log_std[:, None]  # [N, 1, A]
        log_prob = gaussian_log_prob(actions, self.actor(obs), log_std)
        policy_loss = clipped_surrogate_loss(log_prob, old_log_prob, advantages, cfg.clip_range)
        value_loss = 0.5 * (self.critic(obs).squeeze(-1) - returns).square().mean(dim=1)
        # entropy of a diagonal Gaussian: Σ_d (log σ_d + ½ log 2πe)
        entropy = (self.log_std + 0.5 * math.log(2 * math.pi * math.e)).sum(dim=1)
        loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy  # [N]
        # the sum over agents gives each agent the gradient of its own loss alone
        actor_grad, log_std_grad, critic_grad = torch.autograd.grad(
            loss.sum(), [self.actor.params, self.log_std, self.critic.params]
        )
        actor_part = torch.cat([actor_grad, log_std_grad], dim=1)  # one network per agent
        per_agent_clip_(actor_part, cfg.grad_clip)
        per_agent_clip_(critic_grad, cfg.grad_clip)
        self.actor.params.grad = actor_part[:, : actor_grad.shape[1]].contiguous()
        self.log_std.grad = actor_part[:, actor_grad.shape[1] :].contiguous()
        self.critic.params.grad = critic_grad
        self.optimizer.step()
        with torch.no_grad():
            log_ratio = log_prob - old_log_prob  # [N, B]
            clipped = (log_ratio.exp() - 1).abs() > cfg.clip_range
            return {
                "policy_loss": policy_loss.detach(),
                "value_loss": value_loss.detach(),
                "entropy": entropy.detach(),
                "approx_kl": (-log_ratio).mean(dim=1),
                "clip_fraction": clipped.float().mean(dim=1),
            }

    def policy_state(self) -> dict:
        return {"actor": self.actor.params.detach().cpu(), "log_std": self.log_std.detach().cpu()}

    def load_policy_state(self, state: dict) -> None:
        with torch.no_grad():
            self.actor.params.copy_(state["actor"])
            self.log_std.copy_(state["log_std"])

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.params.detach().clone(),
            "log_std": self.log_std.detach().clone(),
            "critic": self.critic.params.detach().clone(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        self.load_policy_state(state)
        with torch.no_grad():
            self.critic.params.copy_(state["critic"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = state.get("updates", 0)  # absent from older checkpoints


if TYPE_CHECKING:  # the type checker holds the learner to its kind's contract (learner.py)
    _contract: type[OnPolicyLearner] = PPO
