"""MAD3PG, MADDPG and DDPG: one learner, three critic views (the paper's Algorithm 1).

The three methods differ only in which agents critic i sees:

- ``neighbours`` (MAD3PG): agent i and its graph neighbours N_i, ``Q_i(o_{i∪N_i}, a_{i∪N_i})``;
- ``all`` (MADDPG): every agent, the centralised critic;
- ``self`` (DDPG): agent i alone, the independent learner.

That choice is data: a boolean ``view  # [N, N]`` (``view[i, j]``: critic i sees agent j),
turned into slots: critic i reads ``[o_j, a_j]`` for j in its view, itself first, padded to
the largest view size V. One gather builds every critic's input, one batched network and one
update serve all three methods, and a critic costs what its view holds.

Shapes: B transitions in a batch, N agents, D padded observation size, A = 2 action size,
F = D + A per slot, V slots per critic (1 + the largest number of agents a critic views
besides itself).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import torch

from mad3pg.algorithms.critic_views import critic_view, get_critic_view, hop_view
from mad3pg.algorithms.learner import LearnerSpec, Metrics, OffPolicyLearner, ReplaySchedule
from mad3pg.buffers import Transitions
from mad3pg.networks import (
    CLIP_SCOPES,
    INITS,
    StackedMLP,
    per_agent_clip_,
    per_tensor_clip_,
    prefix_mask,
)
from mad3pg.options import (
    RESIDUAL_LAW_REPLACES,
    require_batch_fits,
    require_choice,
    require_field_types,
    require_integers,
    require_non_negative,
    require_positive,
    require_positive_or_none,
    require_rate,
    require_residual_gains,
    require_shared,
    require_unit_interval,
)
from mad3pg.topology import Topology

OTHER_ACTIONS = ("buffer", "current")
ACTION_SIZE = 2


@dataclass(frozen=True)
class DDPGConfig:
    """Hyperparameters of the DDPG family. Defaults are the paper's Table 2 and, where it is
    silent, the MADDPG reference code it follows: its update schedule and its
    gradient clipping. The comparison behind them: results/ddpg_settings.md."""

    lr_actor: float = 0.01
    """Adam learning rate of the actors."""
    lr_critic: float = 0.01
    """Adam learning rate of the critics."""
    gamma: float = 0.95
    """Discount factor."""
    tau: float = 0.01
    """Polyak rate of the target networks, applied after every update."""
    batch_size: int = 1024
    """Transitions per update."""
    buffer_size: int = 1_000_000
    """Replay capacity (FIFO)."""
    hidden: int = 64
    """Units in each of the two hidden ReLU layers of actors and critics."""
    update_every: int = 100
    """One update of every agent per this many environment transitions (all copies counted)."""
    learning_starts: int | None = None
    """Transitions collected before the first update; None: batch_size × episode_length."""
    grad_clip: float = 0.5
    """Gradient norm limit, per agent and network (actor, critic); see grad_clip_scope."""
    grad_clip_scope: str = "tensor"
    """What grad_clip bounds: each agent's whole ``network`` gradient, or each of its weight
    matrices and biases apart (``tensor``, as the MADDPG code's minimize_and_clip does)."""
    init: str = "torch"
    """Initial weights: ``torch`` (nn.Linear's default, U(±1/√fan_in) weights and biases) or
    ``glorot`` (Glorot-uniform weights, zero biases: the MADDPG code's TensorFlow layers)."""
    actor_reg: float = 1e-3
    """Weight of mean(pre-activation²) of the actor's tanh in its loss (MADDPG code)."""
    noise_std: float = 0.1
    """σ of the Gaussian exploration noise added to actions in [-1, 1] (then clipped)."""
    noise_std_final: float | None = None
    """If set, σ decays linearly from noise_std to this over the training episodes."""
    other_actions: str = "buffer"
    """Actor step: the other viewed agents' actions from the ``buffer`` (the paper), or from
    their ``current`` policies (detached, so no gradient reaches the other actors)."""
    twin_critics: bool = False
    """TD3's clipped double Q: two critics per agent, trained alike; the learning target takes
    the smaller of their target networks' values, the actor follows the first."""
    target_noise: float = 0.0
    """TD3's target policy smoothing: σ of the Gaussian noise on the target actions."""
    target_noise_clip: float = 0.5
    """Bound of that noise, before the actions are clipped to [-1, 1]."""
    policy_delay: int = 1
    """Actor and target updates once per this many critic updates (TD3: 2)."""
    critic_layer_norm: bool = False
    """Layer normalisation, without learned scale, of the critics' hidden units."""
    n_step: int = 1
    """Learning targets from returns over this many steps, then γ^n·Q' (1: the paper's)."""
    critic_warmup: int = 0
    """Updates at the start in which only the critics (and their targets) learn, so that the
    actors first follow a critic fitted to some data."""
    random_start: bool = False
    """Uniformly random exploratory actions in [-1, 1] until the actors' first update (TD3's
    start steps), instead of the untrained actors' plus noise."""
    critic_hops: int | str | None = None
    """Critic i reads its K-hop in-neighbourhood instead of the method's view: 0 is DDPG's
    self-only critic, 1 MAD3PG's, ``all`` MADDPG's. None: the method's own view."""
    share_params: bool = False
    """One actor and one critic for all agents, with set encoders that read any graph
    (``shared_ddpg.py``); a batch is then ``batch_size`` agent-transitions."""
    residual_law: bool = False
    """The shared actor learns a correction to the consensus law, starting at the law
    (``set_encoders.SharedActor``); needs ``share_params``."""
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
    neighbourhood_actor: bool = False
    """The actor step ascends mean_j Q_j with every viewed agent's action from the current
    policy, so a_i follows its own critic and every critic that reads it (under MAD3PG's view,
    those of the agents that observe i, whose rewards depend on p_i): the actor of networked
    MARL (Qu, Wierman and Li), instead of Q_i alone. The rewards stay private. Needs
    ``share_params``."""

    # what a config saved before an option existed did, so an old run resumes as it began
    LEGACY_DEFAULTS: ClassVar[dict] = {"grad_clip_scope": "network"}
    REPLACES: ClassVar[dict[str, tuple[str, ...]]] = RESIDUAL_LAW_REPLACES

    def __post_init__(self) -> None:
        require_field_types(self)
        require_choice(self, "other_actions", OTHER_ACTIONS)
        require_choice(self, "grad_clip_scope", CLIP_SCOPES)
        require_choice(self, "init", INITS)
        require_integers(self, ("batch_size", "buffer_size", "hidden", "update_every"))
        require_batch_fits(self)
        require_positive(self, ("lr_actor", "lr_critic", "grad_clip"))
        require_unit_interval(self, ("gamma",))
        require_rate(self, ("tau",))
        require_non_negative(self, ("actor_reg", "noise_std", "target_noise", "target_noise_clip"))
        require_integers(self, ("policy_delay", "n_step"))
        require_integers(self, ("critic_warmup",), minimum=0)
        if self.noise_std_final is not None and not self.noise_std_final >= 0:
            raise ValueError("option noise_std_final must be non-negative or None")
        require_positive_or_none(self, ("learning_starts",))
        require_shared(self, "residual_law")
        require_residual_gains(self)
        require_shared(self, "neighbourhood_actor")
        hops = self.critic_hops
        if isinstance(hops, str) and hops.isdigit():  # the flag's text
            object.__setattr__(self, "critic_hops", hops := int(hops))
        if hops is not None and hops != "all" and not (type(hops) is int and hops >= 0):
            raise ValueError(f"option critic_hops must be a count K >= 0 or 'all', got {hops!r}")

    @property
    def replay(self) -> ReplaySchedule:
        return ReplaySchedule(self.buffer_size, self.batch_size, self.update_every,
                              self.learning_starts, self.gamma, self.n_step,
                              agent_transitions=self.share_params)  # fmt: skip


def critic_slots(view: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The agents critic i reads, slot by slot: itself first, then the agents it views in
    increasing index order, padded to the largest view size V (a padded slot repeats i, and its
    weights are zero).  -> (index  # [N, V] long, valid  # [N, V] bool)"""
    n = view.shape[0]
    others = view & ~torch.eye(n, dtype=torch.bool, device=view.device)
    width = 1 + int(others.sum(dim=1).max())
    index = torch.arange(n, device=view.device)[:, None].repeat(1, width)  # [N, V]
    valid = torch.zeros(n, width, dtype=torch.bool, device=view.device)
    valid[:, 0] = True
    for i in range(n):  # once, at construction
        viewed = others[i].nonzero().flatten()
        index[i, 1 : 1 + len(viewed)] = viewed
        valid[i, 1 : 1 + len(viewed)] = True
    return index, valid


def critic_input_mask(
    index: torch.Tensor, valid: torch.Tensor, obs_sizes: list[int], obs_dim: int
) -> torch.Tensor:
    """Which entries of critic i's gathered input ``[o_j, a_j]`` (j over its slots) are real:
    the agent's unpadded observation entries and its action, in the valid slots.  # [N, V·F]"""
    used_obs = prefix_mask(obs_sizes, obs_dim)[index.cpu()]  # [N, V, D]
    used_action = torch.ones(*index.shape, ACTION_SIZE, dtype=torch.bool)  # [N, V, A]
    used = torch.cat([used_obs, used_action], dim=2) & valid.cpu()[:, :, None]
    return used.reshape(index.shape[0], -1)


def gathered_input(obs: torch.Tensor, actions: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """obs [B, N, D], actions [B, N, A] -> critic i's input ``[o_j, a_j]`` for j over its slots
    ``index  # [N, V]``, one gather for all critics.  # [N, B, V·F], F = D + A (a strided view)

    Critic i multiplies over its V slots only, so a critic costs what its view holds: N·V for
    MAD3PG and DDPG, N² only for MADDPG, whose view is everyone."""
    batch, n = obs.shape[0], index.shape[0]
    per_agent = torch.cat([obs, actions], dim=2)  # [B, N, F]
    gathered = per_agent.index_select(1, index.flatten())  # [B, N·V, F]
    return gathered.view(batch, n, -1).transpose(0, 1)


def linked_view(link_slots, num_agents: int) -> torch.Tensor:
    """MAD3PG's view when links vary: {i} ∪ every agent i could hear (the env's agent slots,
    the union of the graphs in use).  # [N, N] bool"""
    view = torch.eye(num_agents, dtype=torch.bool)
    for i, count in enumerate(link_slots.counts):
        for j in link_slots.index[i, :count].tolist():
            if j < num_agents:  # not the target
                view[i, j] = True
    return view


def critic_link_slots(critic_index: torch.Tensor, valid: torch.Tensor, link_slots) -> torch.Tensor:
    """For critic i's slot v, the position in the flattened env link state ``[N·K]`` of the
    link i ← critic_index[i, v]; N·K (an always-up column) for its own slot and padding."""
    n, width = link_slots.index.shape
    where = torch.full(critic_index.shape, n * width, dtype=torch.long)
    env_index = link_slots.index.cpu()
    for i in range(n):
        for v in range(1, critic_index.shape[1]):
            if valid[i, v]:
                (s,) = (env_index[i, : link_slots.counts[i]] == critic_index[i, v]).nonzero()[0]
                where[i, v] = i * width + int(s)
    return where


def masked_by_links(inputs: torch.Tensor, links: torch.Tensor, where: torch.Tensor) -> torch.Tensor:
    """``inputs  # [N, B, V·F]`` with ``[o_j, a_j]`` zeroed where the link i ← j was down in
    the transition (``links  # [B, N, K]`` bool, the env's link state)."""
    batch = links.shape[0]
    up = torch.cat([links.reshape(batch, -1), links.new_ones(batch, 1)], dim=1)  # [B, N·K+1]
    mask = up[:, where.flatten()].view(batch, *where.shape).permute(1, 0, 2)  # [N, B, V]
    n, _, width = inputs.shape
    per_slot = inputs.view(n, batch, where.shape[1], -1) * mask[..., None].to(inputs.dtype)
    return per_slot.view(n, batch, width)


def with_own_action(inputs: torch.Tensor, own: torch.Tensor, obs_dim: int) -> torch.Tensor:
    """``inputs  # [N, B, V·F]`` with a_i, in critic i's own (first) slot, replaced by
    ``own  # [N, B, A]``; gradients reach ``own`` through the critic."""
    return torch.cat([inputs[..., :obs_dim], own, inputs[..., obs_dim + ACTION_SIZE :]], dim=2)


def noise_schedule(config: DDPGConfig, progress: float) -> float:
    """σ of the exploration noise after ``progress`` (0..1) of the training episodes."""
    if config.noise_std_final is None:
        return config.noise_std
    return config.noise_std + (config.noise_std_final - config.noise_std) * progress


def exploring(actions: torch.Tensor, sigma: float, uniform: bool, generator) -> torch.Tensor:
    """The actions a collecting actor takes: with ``sigma`` > 0, uniformly random ones in
    [−1, 1] (``uniform``: TD3's start steps) or ``actions`` plus Gaussian noise of σ, clipped;
    else ``actions`` themselves."""
    if sigma > 0 and uniform:
        draw = torch.rand(actions.shape, generator=generator, device=actions.device,
                          dtype=actions.dtype)  # fmt: skip
        return draw * 2.0 - 1.0
    if sigma > 0:
        noise = torch.randn(
            actions.shape, generator=generator, device=actions.device, dtype=actions.dtype
        )
        actions = (actions + sigma * noise).clamp_(-1.0, 1.0)
    return actions


def view_of(topology: Topology, view: str, hops, link_slots) -> tuple[torch.Tensor, bool]:
    """Critic i's view ``[N, N]`` and whether it is masked by the links: the method's view, or
    the K-hop one (``critic_hops``). When links vary, MAD3PG's critic i reads the agents it
    could hear, each only in the transitions where the link was up; MADDPG (all), DDPG
    (self) and a K-hop view read as without links."""
    if hops is not None:
        return hop_view(topology, hops), False
    if link_slots is not None and get_critic_view(view).reads_links:
        return linked_view(link_slots, topology.num_agents), True
    return critic_view(topology, view), False


class DDPGFamily:
    """N actors ``μ_i(o_i)`` and N critics under one critic view, stacked (see networks.py)."""

    DIAGNOSTICS: ClassVar[tuple[str, ...]] = (
        "critic_loss", "actor_loss", "q", "critic_grad_norm", "actor_grad_norm",
    )  # fmt: skip

    def __init__(
        self,
        topology: Topology,
        obs_sizes: list[int],
        obs_dim: int,
        view: str,
        config: DDPGConfig | None = None,
        *,
        device: str | torch.device = "cpu",
        generator: torch.Generator | None = None,
        link_slots=None,
    ) -> None:
        self.config = config or DDPGConfig()
        self.device = torch.device(device)
        self.view_name = view
        self.view, masks_links = view_of(topology, view, self.config.critic_hops, link_slots)
        hidden = self.config.hidden
        # weights drawn on the CPU so a seed gives the same networks on every device
        self.actor = StackedMLP(
            prefix_mask(obs_sizes, obs_dim),
            ACTION_SIZE,
            hidden=hidden,
            tanh_output=True,
            init=self.config.init,
            generator=generator,
        ).to(self.device)
        self.critic_index, valid = critic_slots(self.view)  # [N, V]
        critic_mask = critic_input_mask(self.critic_index, valid, obs_sizes, obs_dim)

        def new_critic() -> StackedMLP:
            return StackedMLP(critic_mask, 1, hidden=hidden, init=self.config.init,
                              generator=generator,
                              layer_norm=self.config.critic_layer_norm).to(self.device)  # fmt: skip

        self.critic = new_critic()
        self.actor_target = self.actor.params.detach().clone()  # [N, P_actor]
        self.critic_target = self.critic.params.detach().clone()  # [N, P_critic]
        # TD3's options draw from the construction generator only when they are on, so the
        # defaults keep their initial weights
        self.critic2 = new_critic() if self.config.twin_critics else None
        self.noise_generator = None
        if self.config.target_noise > 0:
            seed = int(torch.randint(2**62, (1,), generator=generator))
            self.noise_generator = torch.Generator(self.device).manual_seed(seed)
        self.critic_updates = 0
        # what losses.csv reports of the actors before their first update
        unlearnt = torch.full((self.view.shape[0],), float("nan"), device=self.device)
        self._last_actor = {"actor_loss": unlearnt, "actor_grad_norm": unlearnt}
        self._make_optimizers()
        self.link_where = None
        if masks_links:
            where = critic_link_slots(self.critic_index, valid, link_slots)
            self.link_where = where.to(self.device)
        self.critic_index = self.critic_index.to(self.device)
        self.obs_dim = obs_dim

    def _make_optimizers(self) -> None:
        # one fused kernel per step (2× to 7× faster than the default at N = 3 to 100)
        lr_actor, lr_critic = self.config.lr_actor, self.config.lr_critic
        self.actor_optimizer = torch.optim.Adam([self.actor.params], lr=lr_actor, fused=True)
        self.critic_optimizer = torch.optim.Adam([self.critic.params], lr=lr_critic, fused=True)
        if self.critic2 is not None:
            self.critic2_target = self.critic2.params.detach().clone()
            self.critic2_optimizer = torch.optim.Adam(
                [self.critic2.params], lr=lr_critic, fused=True
            )

    @classmethod
    def from_spec(
        cls,
        spec: LearnerSpec,
        config: DDPGConfig,
        *,
        device: str | torch.device = "cpu",
        generator: torch.Generator | None = None,
    ) -> DDPGFamily:
        if spec.critic_view is None:
            raise ValueError("the DDPG family needs a critic view")
        return cls(spec.topology, list(spec.obs_sizes), spec.obs_dim, spec.critic_view, config,
                   device=device, generator=generator, link_slots=spec.link_slots)  # fmt: skip

    @property
    def updates(self) -> int:
        return self.critic_updates

    def minibatch_bytes(self, batch_size: int) -> int:
        """A minibatch through the critics: inputs [N, B, V·(D+A)] and hidden activations,
        kept for the backward pass of the current and the target networks (a few copies)."""
        n, view = self.critic_index.shape
        width = view * (self.obs_dim + ACTION_SIZE) + 2 * self.config.hidden
        return 4 * 4 * batch_size * n * width

    def exploration(self, progress: float) -> float:
        return noise_schedule(self.config, progress)

    @property
    def actor_has_learnt(self) -> bool:
        """Whether the actors have had their first update (after the critics' warm-up)."""
        return self.critic_updates > self.config.critic_warmup

    @property
    def counts_updates(self) -> bool:
        """Whether what the learner does next depends on its update count (then checkpointed)."""
        cfg = self.config
        return cfg.policy_delay > 1 or cfg.critic_warmup > 0 or cfg.random_start

    @torch.no_grad()
    def act(
        self,
        obs: torch.Tensor,
        exploration: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Decentralised actions ``a_i = μ_i(o_i)`` (+ Gaussian noise of σ = ``exploration``,
        clipped).  obs [E, N, D] -> [E, N, A]"""
        actions = self.actor(obs.transpose(0, 1)).transpose(0, 1)
        uniform = self.config.random_start and not self.actor_has_learnt
        return exploring(actions, exploration, uniform, generator)

    def update(self, batch: Transitions) -> Metrics:
        """One update of every agent: critic, then actor, then targets (Algorithm 1, lines 12-19;
        the targets move after every update, as in the MADDPG code)."""
        cfg = self.config
        obs = batch.obs.transpose(0, 1)  # [N, B, D]: actor i reads o_i and nothing else
        target = self.td_target(batch)  # [N, B]

        # line 15: L(θ_i) = mean_b (y_i − Q_i(o_{i∪N_i}, a_{i∪N_i}))², each critic its own
        replayed = self.critic_input(batch.obs, batch.actions, batch.links)  # [N, B, V·F]
        q = self.critic(replayed).squeeze(-1)  # [N, B]
        critic_loss = (target - q).square().mean(dim=1)  # [N]
        critic_grad_norm = self._descend(self.critic, self.critic_optimizer, critic_loss.sum())
        if self.critic2 is not None:
            q2 = self.critic2(replayed).squeeze(-1)
            loss2 = (target - q2).square().mean(dim=1).sum()
            self._descend(self.critic2, self.critic2_optimizer, loss2)
        self.critic_updates += 1
        # each [N], what losses.csv logs (DIAGNOSTICS); with a warm-up or a policy delay, the
        # updates without an actor step report the last one's values
        critic_step = {"critic_loss": critic_loss.detach(), "q": q.detach().mean(dim=1),
                       "critic_grad_norm": critic_grad_norm}  # fmt: skip
        if self.critic_updates <= cfg.critic_warmup:  # warm-up: the critics alone learn
            self._move_critic_targets()
            return {**critic_step, **self._last_actor}
        if (self.critic_updates - 1 - cfg.critic_warmup) % cfg.policy_delay:  # TD3: they wait
            return {**critic_step, **self._last_actor}

        # line 16: actor i ascends Q_i at a_i = μ_i(o_i), the other viewed agents' actions
        # from the buffer (or their current policies, detached); the 1e-3·pre² term keeps tanh
        # out of saturation (MADDPG code)
        actions, pre = self.actor.forward_with_preactivation(obs)  # [N, B, A]
        if cfg.other_actions == "current":
            replayed = self.critic_input(batch.obs, actions.detach().transpose(0, 1), batch.links)
        critic_input = with_own_action(replayed, actions, self.obs_dim)  # a_i ← μ_i(o_i)
        q_policy = self.critic(critic_input).squeeze(-1)  # [N, B]
        actor_loss = -q_policy.mean(dim=1) + cfg.actor_reg * pre.square().mean(dim=(1, 2))
        # gradients of the actor loss go to the actors only, never into the critics
        actor_grad_norm = self._descend(self.actor, self.actor_optimizer, actor_loss.sum())

        # θ' ← (1 − τ)·θ' + τ·θ, every agent at once
        self.actor_target.lerp_(self.actor.params.detach(), cfg.tau)
        self._move_critic_targets()
        self._last_actor = {"actor_loss": actor_loss.detach(), "actor_grad_norm": actor_grad_norm}
        return {**critic_step, **self._last_actor}

    def _move_critic_targets(self) -> None:
        self.critic_target.lerp_(self.critic.params.detach(), self.config.tau)
        if self.critic2 is not None:
            self.critic2_target.lerp_(self.critic2.params.detach(), self.config.tau)

    @torch.no_grad()
    def target_actions(self, next_obs: torch.Tensor) -> torch.Tensor:
        """μ'(o'), plus TD3's clipped noise when ``target_noise`` is set.  [B, N, D] -> [N, B, A]"""
        cfg = self.config
        actions = self.actor(next_obs.transpose(0, 1), self.actor_target)
        if self.noise_generator is not None:
            noise = torch.randn(actions.shape, generator=self.noise_generator,
                                device=actions.device, dtype=actions.dtype)  # fmt: skip
            noise = (cfg.target_noise * noise).clamp_(-cfg.target_noise_clip, cfg.target_noise_clip)
            actions = (actions + noise).clamp_(-1.0, 1.0)
        return actions

    @torch.no_grad()
    def td_target(self, batch: Transitions) -> torch.Tensor:
        """Algorithm 1, line 14: y_i = r_i + γ·(1 − terminal)·Q'_i(o'_{i∪N_i}, μ'(o'_{i∪N_i})),
        next actions from the *target* actors (a time-limit truncation still bootstraps); with
        TD3's options, those actions smoothed by clipped noise and Q' the smaller of two; with
        n-step returns, r the discounted sum and γ the transition's γ^m.  -> [N, B]"""
        cfg = self.config
        next_actions = self.target_actions(batch.next_obs)
        next_input = self.critic_input(batch.next_obs, next_actions.transpose(0, 1),
                                       batch.next_links)  # fmt: skip
        q_next = self.critic(next_input, self.critic_target).squeeze(-1)  # [N, B]
        if self.critic2 is not None:
            q2_next = self.critic2(next_input, self.critic2_target).squeeze(-1)
            q_next = torch.minimum(q_next, q2_next)
        gamma = cfg.gamma if batch.discount is None else batch.discount[None, :]  # n-step: γ^m
        return batch.rewards.T + gamma * (~batch.terminated).float() * q_next

    def critic_input(
        self, obs: torch.Tensor, actions: torch.Tensor, links: torch.Tensor | None = None
    ) -> torch.Tensor:
        """obs [B, N, D], actions [B, N, A] -> every critic's gathered input.  # [N, B, V·F]
        ``links  # [B, N, K]``: the env's link state of these transitions (MAD3PG masks the
        neighbours whose link was down)."""
        inputs = gathered_input(obs, actions, self.critic_index)
        if self.link_where is not None and links is not None:
            inputs = masked_by_links(inputs, links, self.link_where)
        return inputs

    def _descend(self, net: StackedMLP, optimizer: torch.optim.Optimizer, loss) -> torch.Tensor:
        """One clipped Adam step of ``net`` alone: the sum of the agents' losses has agent i's
        gradient in row i, clipped per agent (as one network's, or per weight and bias).
        Returns each agent's whole gradient norm before clipping.  # [N]"""
        (grad,) = torch.autograd.grad(loss, net.params)
        if self.config.grad_clip_scope == "tensor":
            index: torch.Tensor = net.tensor_index  # type: ignore[assignment]  # a buffer
            norms = per_tensor_clip_(grad, index, net.num_tensors, self.config.grad_clip)
            norms = norms.square().sum(dim=1).sqrt()  # [N, T] -> [N]
        else:
            norms = per_agent_clip_(grad, self.config.grad_clip)
        net.params.grad = grad
        optimizer.step()
        return norms

    def policy_state(self) -> dict:
        """What acting needs: the actors' weights (saved in ``policies/`` snapshots)."""
        return {"actor": self.actor.params.detach().cpu()}

    def load_policy_state(self, state: dict) -> None:
        with torch.no_grad():
            self.actor.params.copy_(state["actor"])

    def state_dict(self) -> dict:
        state = {
            "actor": self.actor.params.detach().clone(),
            "critic": self.critic.params.detach().clone(),
            "actor_target": self.actor_target.clone(),
            "critic_target": self.critic_target.clone(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
        }
        if self.critic2 is not None:
            state["critic2"] = self.critic2.params.detach().clone()
            state["critic2_target"] = self.critic2_target.clone()
            state["critic2_optimizer"] = self.critic2_optimizer.state_dict()
        if self.noise_generator is not None:
            state["noise_generator"] = self.noise_generator.get_state()
        state["critic_updates"] = self.critic_updates  # the contract's ``updates``
        if self.counts_updates:
            state["last_actor"] = self._last_actor
        return state

    def load_state_dict(self, state: dict) -> None:
        with torch.no_grad():
            self.actor.params.copy_(state["actor"])
            self.critic.params.copy_(state["critic"])
            self.actor_target.copy_(state["actor_target"])
            self.critic_target.copy_(state["critic_target"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        if self.critic2 is not None:
            with torch.no_grad():
                self.critic2.params.copy_(state["critic2"])
                self.critic2_target.copy_(state["critic2_target"])
            self.critic2_optimizer.load_state_dict(state["critic2_optimizer"])
        if self.noise_generator is not None:
            self.noise_generator.set_state(state["noise_generator"])
        self.critic_updates = state.get("critic_updates", 0)  # absent from older checkpoints
        if self.counts_updates:
            if state["last_actor"] is not None:  # None: saved before any update
                self._last_actor = state["last_actor"]


if TYPE_CHECKING:  # the type checker holds the learner to its kind's contract (learner.py)
    _contract: type[OffPolicyLearner] = DDPGFamily
