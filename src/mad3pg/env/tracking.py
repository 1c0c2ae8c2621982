"""The batched tracking environment: N trackers chase one scripted target.

One ``TrackingEnv`` steps E independent copies at once as tensors. Shapes: E copies,
N trackers, entity N is the target, K observation slots per agent, D = 4 + 4K, L terms in
the sum of eq. (9) over all agents.

Inside, the state is stored copies-last, ``state  # [N+1, 4, E]``: every slice the physics
touches (tracker velocities, target position, ...) is then contiguous over E, and
element-wise ops on it run at full speed. On [E, N+1, 4] the same slices have inner sizes of
2 to 6 and each op is 10-30× slower on the CPU. Everything returned is copies-first.
"""

from __future__ import annotations

import dataclasses
import numbers
import secrets
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch

from mad3pg.env import physics
from mad3pg.env.links import LinkModel, uses_link_model
from mad3pg.env.rng import StreamRNG, as_seed, fold_in, seed_keys
from mad3pg.env.target import TARGET_MOTIONS, motion_options
from mad3pg.memory import available_memory
from mad3pg.options import (
    require_choice,
    require_comm_range,
    require_field_types,
    require_integer,
    require_integers,
    require_link_failure,
    require_non_negative,
    require_positive,
)
from mad3pg.topology import Topology, resolve_topology

REWARD_SCHEMES = ("private", "shared", "neighbourhood")
ACTION_MODES = ("continuous", "discrete")
# Discrete action k moves along DISCRETE_MOVES[k]: stay, +x, −x, +y, −y (MPE's order).
DISCRETE_MOVES = ((0.0, 0.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))


@dataclass(frozen=True)
class TrackingConfig:
    """Every option of the tracking task. Defaults are the paper's and MPE's."""

    reward: str = "private"
    """``private``: agent i is trained on r_i (POSG); ``shared``: on mean_i r_i (Dec-POMDP);
    ``neighbourhood`` (ours): on the mean of r_i and the r_j of the agents that observe i
    (α_ji > 0, on the run's graph), the rewards its position enters."""
    actions: str = "continuous"
    """``continuous``: u ∈ [-1, 1]² per agent; ``discrete``: one of 5 moves (stay, ±x, ±y)."""
    target: str = "maneuvering"
    """Target motion: ``maneuvering``, ``static``, ``linear``, ``circle``, ``sine`` or any other
    in ``mad3pg.env.target.TARGET_MOTIONS``."""
    episode_length: int = 100
    """Steps per episode (paper §4.2); the limit truncates, it does not terminate."""
    reward_k: float = 0.1
    """k in eq. (9): weight of the distances to the neighbours."""
    reward_m: float = 0.1
    """m in eq. (9): weight of the distance to the target."""
    dt: float = 0.1
    """Physics time step (MPE)."""
    damping: float = 0.25
    """Velocity damping per step (MPE)."""
    sensitivity: float = 5.0
    """Force per unit action, F = sensitivity·u (MPE's default accel)."""
    mass: float = 1.0
    """Tracker mass (MPE)."""
    max_speed: float | None = None
    """Cap on a tracker's speed; none by default, as in MPE."""
    contacts: bool = True
    """Soft contact forces between trackers (ours: on)."""
    contact_force: float = 100.0
    """Contact stiffness (MPE)."""
    contact_margin: float = 1e-3
    """Contact softness (MPE)."""
    tracker_size: float = 0.05
    """Tracker radius for contacts (ours)."""
    target_options: dict[str, object] = field(default_factory=dict, hash=False)
    """The options of every target motion by name (``target_speed``, ``target_radius``, ...,
    each motion's ``Params`` in ``mad3pg.env.target``), all of them whichever motion runs, so
    a config can switch motion; unset ones take the motions' defaults. Give them by name to
    ``from_options`` or ``TrackingEnv``, read them as attributes: ``config.target_radius``."""
    comm_range: float | None = None
    """Range-limited links: a link is up only while its two ends (agents, or agent and
    target) are at most this far apart; None: no limit (see ``mad3pg.env.links``)."""
    comm_base: str = "graph"
    """The links that range and failures act on: ``graph`` (the run's) or ``complete`` (every
    agent pair and every agent-target pair, weight 1)."""
    link_failure: float = 0.0
    """Probability that a link (A or B) is down, drawn per slot and copy."""
    failure_scope: str = "step"
    """When failures are drawn: every ``step``, or once per ``episode``."""
    delay: int = 0
    """Neighbour information arrives this many steps late (the target's does not)."""
    switch_graphs: str = ""
    """Comma-separated graphs (names or JSON files, all with N trackers) used in turn."""
    switch_every: int = 0
    """Steps between graph switches (with ``switch_graphs``)."""
    link_flags: bool | None = None
    """One 0/1 entry per observation slot: 1 when its link is up. None: on whenever links can
    change (range, failures, switches)."""

    def __post_init__(self) -> None:
        require_field_types(self)
        require_choice(self, "reward", REWARD_SCHEMES)
        require_choice(self, "actions", ACTION_MODES)
        require_choice(self, "target", TARGET_MOTIONS)
        require_integers(self, ("episode_length",))
        require_positive(self, ("dt", "mass", "sensitivity", "contact_margin"))
        require_non_negative(self, ("reward_k", "reward_m", "contact_force", "tracker_size"))
        if not 0 <= self.damping < 1:
            raise ValueError(f"option damping must be in [0, 1), got {self.damping!r}")
        if self.max_speed is not None and not self.max_speed > 0:
            raise ValueError(f"option max_speed must be positive or None, got {self.max_speed!r}")
        self._check_links()
        self._fill_target_options()

    def __getattr__(self, name: str):
        options = self.__dict__.get("target_options")  # absent while unpickling
        if options is not None and name in options:
            return options[name]
        known = motion_options()  # a motion registered after this config was made
        if options is not None and name in known:
            return known[name][0].default
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def _fill_target_options(self) -> None:
        """Every registered motion's options, defaults filled in, each motion's checks run."""
        known = motion_options()
        clash = sorted(known.keys() & {f.name for f in dataclasses.fields(self)})
        if clash:
            raise ValueError(f"motion option {clash[0]!r} is already an option of the task")
        unknown = sorted(set(self.target_options) - known.keys())
        if unknown:
            raise ValueError(f"unknown target option {unknown[0]!r}; they are: {', '.join(known)}")
        defaults = {name: field.default for name, (field, _) in known.items()}
        options = {**defaults, **self.target_options}  # in the motions' order, for config.json
        object.__setattr__(self, "target_options", options)
        for motion in TARGET_MOTIONS.values():
            _motion_params(motion, options)

    def _check_links(self) -> None:
        from mad3pg.env.links import COMM_BASES, FAILURE_SCOPES

        require_choice(self, "comm_base", COMM_BASES)
        require_choice(self, "failure_scope", FAILURE_SCOPES)
        require_non_negative(self, ("delay", "switch_every"))
        require_comm_range(self.comm_range)
        require_link_failure(self.link_failure)
        if bool(self.switch_graphs) != (self.switch_every > 0):
            raise ValueError("options switch_graphs and switch_every go together: a list of "
                             "graphs and the steps between switches")  # fmt: skip
        if self.switch_graphs and self.comm_base != "graph":
            raise ValueError("option comm_base=complete replaces the graph; it cannot be "
                             "combined with switch_graphs")  # fmt: skip

    @classmethod
    def option_names(cls) -> list[str]:
        """The flat option names, in ``to_dict``'s order: the motions' in place of
        ``target_options``."""
        names = []
        for f in dataclasses.fields(cls):
            names.extend(motion_options() if f.name == "target_options" else [f.name])
        return names

    @classmethod
    def from_options(cls, base: TrackingConfig | None = None, **options) -> TrackingConfig:
        """``base`` (or the defaults) with flat ``options`` replaced; unknown names are
        refused."""
        known = cls.option_names()
        unknown = sorted(set(options) - set(known))
        if unknown:
            raise ValueError(f"unknown option {unknown[0]!r}; the options are: "
                             f"{', '.join(sorted(known))}")  # fmt: skip
        motion = {name: options.pop(name) for name in list(options) if name in motion_options()}
        base = base or cls()
        target_options = {**base.target_options, **motion}
        return dataclasses.replace(base, **options, target_options=target_options)

    def to_dict(self) -> dict:
        """Flat options by name, the layout of ``config.json``'s ``env``."""
        return {name: getattr(self, name) for name in self.option_names()}

    @property
    def target_params(self):
        """The chosen motion's ``Params``."""
        return _motion_params(TARGET_MOTIONS[self.target], self.target_options)


def _motion_params(motion, options: dict):
    names = [f.name for f in dataclasses.fields(motion.Params)]
    return motion.Params(**{name: options[name] for name in names})


def observation_slots(topology: Topology) -> list[list[tuple[int, float]]]:
    """Eq. (8)'s slots of each agent as (entity, weight): its neighbours j ∈ N_i with α_ij in
    increasing order, then the target (entity N) with β_i if β_i > 0."""
    n = topology.num_agents
    slots = []
    for i in range(n):
        row = [(j, topology.A[i][j]) for j in topology.neighbours(i)]
        if topology.sees_target(i):
            row.append((n, topology.B[i]))
        slots.append(row)
    return slots


# Up to this many trackers eq. (8)/(9) are one matrix product with a dense map, above it a
# gather of each agent's slots: the map grows as N²·D, the gather as N·K, and the gather wins
# from about N = 15 on (benchmarks/results/scaling.md, "readouts").
DENSE_READOUT_MAX_AGENTS = 15


@dataclass(frozen=True)
class Readouts:
    """Eq. (8) and eq. (9) on the state, in one of two equivalent forms.

    Slots (every N): agent i's slot s holds entity ``slot_index[i, s]`` with weight
    ``slot_weight[i, s]`` (α_ij, or β_i for the target, entity N; a padded slot repeats i with
    weight 0), and eq. (9)'s term of that slot has weight ``reward_weight[i, s]`` (−k·α_ij or
    −m·β_i). Dense (small N, ``step_map`` set): observations and the relative positions in the
    rewards are linear in the state, so both come from one matrix product with the flat state
    ``state.view(4(N+1), E).T``, where entity k's component c (x, y, vx, vy) sits in column
    4k + c; on small tensors that is a few times faster than gathering the slots.
    """

    slot_index: torch.Tensor  # [N, K] long
    slot_weight: torch.Tensor  # [N, K]
    reward_weight: torch.Tensor  # [N, K]
    sizes: tuple[int, ...]  # true observation size of each agent, 4 + 4·(|N_i| + [β_i > 0])
    obs_dim: int  # D = 4 + 4K, K = max_i(|N_i| + [β_i > 0]); shorter observations are padded
    step_map: torch.Tensor | None = None  # [4(N+1), N·D + 2(L+N)]: first o_i = [X_i, α_ij·X̃_j,
    # β_i·X̃_T, 0-padding] per agent, then p_j − p_i per term of eq. (9) and p_T − p_i per
    # agent, so that one product gives observations and rewards (L terms in all)
    reward_sum: torch.Tensor | None = None  # [2(L+N), N]: squared differences -> r_i
    distance_sum: torch.Tensor | None = None  # [2(L+N), N]: squared differences -> ‖p_i − p_T‖²

    @classmethod
    def build(
        cls, topology: Topology, k: float, m: float, device: torch.device, dense: bool | None = None
    ) -> Readouts:
        """``dense``: None chooses by size (``DENSE_READOUT_MAX_AGENTS``)."""
        n = topology.num_agents
        slots = observation_slots(topology)
        width = max(len(row) for row in slots)
        slot_index = torch.arange(n)[:, None].repeat(1, width)
        slot_weight, reward_weight = torch.zeros(n, width), torch.zeros(n, width)
        for i, row in enumerate(slots):
            for s, (j, weight) in enumerate(row):
                slot_index[i, s], slot_weight[i, s] = j, weight
                reward_weight[i, s] = -(m if j == n else k) * weight
        gathered = dict(
            slot_index=slot_index.to(device),
            slot_weight=slot_weight.to(device),
            reward_weight=reward_weight.to(device),
            sizes=tuple(4 + 4 * len(row) for row in slots),
            obs_dim=4 + 4 * width,
        )
        if dense is None:
            dense = n <= DENSE_READOUT_MAX_AGENTS
        if not dense:
            return cls(**gathered)
        return cls(**gathered, **_dense_maps(slots, n, 4 + 4 * width, k, m, device))


def _dense_maps(slots, n: int, obs_dim: int, k: float, m: float, device) -> dict:
    """``step_map``, ``reward_sum`` and ``distance_sum`` of the dense form (see Readouts)."""
    observation = torch.zeros(4 * (n + 1), n * obs_dim)
    links = []  # (i, j, −k·α_ij or −m·β_i) for every term of eq. (9)
    for i, row in enumerate(slots):
        base = i * obs_dim
        for c in range(4):
            observation[4 * i + c, base + c] = 1.0
        for s, (j, weight) in enumerate(row):
            for c in range(4):
                observation[4 * j + c, base + 4 + 4 * s + c] += weight
                observation[4 * i + c, base + 4 + 4 * s + c] -= weight
            links.append((i, j, -(m if j == n else k) * weight))
    pairs = [(i, j) for i, j, _ in links] + [(i, n) for i in range(n)]
    relative_position = torch.zeros(4 * (n + 1), 2 * len(pairs))
    for p, (i, j) in enumerate(pairs):
        for c in range(2):
            relative_position[4 * j + c, 2 * p + c] = 1.0
            relative_position[4 * i + c, 2 * p + c] = -1.0
    reward_sum = torch.zeros(2 * len(pairs), n)
    for p, (i, _, weight) in enumerate(links):
        reward_sum[2 * p : 2 * p + 2, i] = weight
    distance_sum = torch.zeros(2 * len(pairs), n)
    for i in range(n):
        p = len(links) + i
        distance_sum[2 * p : 2 * p + 2, i] = 1.0
    return dict(
        step_map=torch.cat((observation, relative_position), dim=1).to(device),
        reward_sum=reward_sum.to(device),
        distance_sum=distance_sum.to(device),
    )


def _flat(state: torch.Tensor) -> torch.Tensor:
    """state  # [N+1, 4, E]  ->  [E, 4(N+1)], a transposed view (no copy)"""
    return state.view(-1, state.shape[-1]).T


def observers_mean(topology: Topology) -> torch.Tensor:
    """[N, N]: ``private @ it`` gives agent i the mean of r_i and of r_j for every j that
    observes i (α_ji > 0): the ``neighbourhood`` reward."""
    observes = torch.as_tensor(topology.A, dtype=torch.float32) > 0  # [j, i]: j listens to i
    members = observes | torch.eye(topology.num_agents, dtype=torch.bool)
    return members.float() / members.sum(dim=0, keepdim=True)


def observations_rewards_distances(state: torch.Tensor, readouts: Readouts):
    """Eq. (8) observations, eq. (9) private rewards
    r_i = −k Σ_j α_ij ‖p_i − p_j‖² − m β_i ‖p_i − p_T‖², and the distances ‖p_i − p_T‖.

    state  # [N+1, 4, E]  ->  obs  # [E, N, D] (a strided view), rewards, distances  # [E, N]
    """
    if readouts.step_map is None:
        return _gathered_readouts(state, readouts)
    n, num_envs = state.shape[0] - 1, state.shape[-1]
    width = n * readouts.obs_dim
    both = _flat(state) @ readouts.step_map  # [E, N·D + 2(L+N)]
    obs = both[:, :width].view(num_envs, n, readouts.obs_dim)
    squared = both[:, width:].square()  # [E, 2(L+N)]
    return obs, squared @ readouts.reward_sum, (squared @ readouts.distance_sum).sqrt_()


def observations(state: torch.Tensor, readouts: Readouts) -> torch.Tensor:
    """Eq. (8) alone, the same numbers as ``observations_rewards_distances`` gives.
    state  # [N+1, 4, E]  ->  obs  # [E, N, D] (a strided view)"""
    n, num_envs = state.shape[0] - 1, state.shape[-1]
    if readouts.step_map is None:
        return _gathered_observations(state, readouts)[0]
    both = _flat(state) @ readouts.step_map  # the whole product: same kernel, same rounding
    return both[:, : n * readouts.obs_dim].view(num_envs, n, readouts.obs_dim)


def _gathered_observations(state: torch.Tensor, readouts: Readouts):
    """Eq. (8) from gathered slots, and the unweighted squared distances of each slot.
    -> obs  # [E, N, D] (a strided view), squared  # [N, K, E]"""
    n, num_envs = state.shape[0] - 1, state.shape[-1]
    index = readouts.slot_index  # [N, K]
    own = state[:n]  # [N, 4, E]: X_i
    relative = state.index_select(0, index.flatten()).view(*index.shape, 4, num_envs)
    relative -= own[:, None]  # [N, K, 4, E]: X̃_j = X_j − X_i
    squared = relative[:, :, 0].square() + relative[:, :, 1].square()  # [N, K, E]
    relative *= readouts.slot_weight[:, :, None, None]  # α_ij·X̃_j, β_i·X̃_T; padding 0
    obs = torch.cat([own[:, None], relative], dim=1)  # [N, 1+K, 4, E]
    return obs.view(-1, num_envs).T.view(num_envs, n, readouts.obs_dim), squared


def _gathered_readouts(state: torch.Tensor, readouts: Readouts):
    """The slot form of ``observations_rewards_distances``: cost ∝ N·K, not N²·D."""
    n = state.shape[0] - 1
    obs, squared = _gathered_observations(state, readouts)
    rewards = (squared * readouts.reward_weight[:, :, None]).sum(dim=1).T  # [E, N]
    to_target = state[n, :2] - state[:n, :2]  # [N, 2, E]
    distance = (to_target[:, 0].square() + to_target[:, 1].square()).sqrt_().T  # [E, N]
    return obs, rewards, distance


def step_memory_bytes(num_agents: int, obs_dim: int, num_envs: int, contacts: bool) -> int:
    """Bytes a step of ``num_envs`` copies holds at its peak, the caller's last observations
    included: the contacts' pair tensors (about four ``[P, 2, E]`` at once), the slot tensors
    of eq. (8) (about four ``[E, N, D]``: the gathered slots, the observations, the squared
    distances) and the state, actions and forces. Measured peaks are 0.75-1.21× this, from N = 3
    to N = 1000 (``benchmarks/env_memory.py``)."""
    num_pairs = num_agents * (num_agents - 1) // 2 if contacts else 0
    return 4 * num_envs * (8 * num_pairs + 4 * num_agents * obs_dim + 16 * num_agents)


def _check_step_memory(num_agents: int, obs_dim: int, num_pairs: int, num_envs: int) -> None:
    """Refuse, with the numbers, a batch whose step would not fit in memory (instead of an
    allocator traceback mid-step)."""
    needed = step_memory_bytes(num_agents, obs_dim, num_envs, num_pairs > 0)
    available = available_memory()
    if available is not None and needed > available:
        raise MemoryError(
            f"a step of {num_envs} copies with {num_agents} trackers needs about "
            f"{needed / 2**30:.1f} GiB ({num_pairs} contact pairs), more than the "
            f"{available / 2**30:.1f} GiB available: use fewer copies (num_envs) or contacts=False"
        )


class TrackingEnv:
    """E copies of the tracking task, stepped together as tensors on one device.

    All copies start and end their episodes together: ``reset`` starts a new episode in every
    copy, and after ``episode_length`` steps ``truncated`` is true everywhere and ``step``
    refuses to go on until the next ``reset``.

    State: ``state  # [N+1, 4, E]`` holds (x, y, vx, vy) of the N trackers, then the target,
    copies last (see the module docstring); ``pos`` and ``vel`` are copies-first views of it.
    """

    def __init__(
        self,
        topology: str | Path | Topology = "paper-n3",
        num_envs: int = 1,
        device: str | torch.device = "cpu",
        config: TrackingConfig | None = None,
        **options,
    ) -> None:
        require_integer(num_envs, "num_envs")
        self.config = TrackingConfig.from_options(config, **options)
        self.topology = resolve_topology(topology)
        self.device = torch.device(device)
        self.num_envs = num_envs
        self.num_agents = self.topology.num_agents
        self.readouts = Readouts.build(
            self.topology, self.config.reward_k, self.config.reward_m, self.device
        )
        self.links: LinkModel | None = None  # None: the fixed, perfect graph of the paper
        if uses_link_model(self.config):
            self.links = LinkModel(self.topology, self.config, num_envs, self.device)
        source = self.links or self.readouts
        self.obs_sizes, self.obs_dim = source.sizes, source.obs_dim
        self._contacts = self.config.contacts and self.num_agents > 1
        if self._contacts:
            self._pairs = physics.ContactPairs.build(self.num_agents, self.device)
        num_pairs = len(self._pairs) if self._contacts else 0
        _check_step_memory(self.num_agents, self.obs_dim, num_pairs, num_envs)
        self.episode_length = self.config.episode_length
        self.discrete = self.config.actions == "discrete"
        if self.config.reward == "neighbourhood":
            self._observers_mean = observers_mean(self.topology).to(self.device)
        self._moves = torch.tensor(DISCRETE_MOVES, device=self.device)  # [5, 2]
        self._target = TARGET_MOTIONS[self.config.target](self.config.target_params, self.config.dt)
        self.state = torch.zeros(self.num_agents + 1, 4, num_envs, device=self.device)
        self._base_keys: torch.Tensor | None = None
        self._episode = 0
        self.t = 0
        self._needs_reset = True

    # -- views -------------------------------------------------------------------------
    @property
    def pos(self) -> torch.Tensor:
        """Positions of the trackers, then the target.  # [E, N+1, 2] (a view of ``state``)"""
        return self.state[:, :2].permute(2, 0, 1)

    @property
    def vel(self) -> torch.Tensor:
        """Velocities of the trackers, then the target.  # [E, N+1, 2] (a view of ``state``)"""
        return self.state[:, 2:].permute(2, 0, 1)

    @property
    def slot_width(self) -> int:
        """Entries per observation slot after the agent's own 4: the weighted relative state,
        and with link flags its 0/1 flag."""
        return 5 if self.links is not None and self.links.flags else 4

    @property
    def action_shape(self) -> tuple[int, ...]:
        """Expected shape of ``step``'s actions: ``(E, N, 2)`` floats or ``(E, N)`` ints."""
        if self.discrete:
            return (self.num_envs, self.num_agents)
        return (self.num_envs, self.num_agents, 2)

    @property
    def num_actions(self) -> int:
        return len(DISCRETE_MOVES)

    # -- API ---------------------------------------------------------------------------
    def reset(self, seed: int | Sequence[int] | None = None) -> torch.Tensor:
        """Start a new episode in every copy and return the observations.  # [E, N, D]

        ``seed`` an int: copy e is seeded from (seed, e), so copy 0 of any batch seeded with
        s replays a single-copy env seeded with s. ``seed`` a sequence of E ints: copy e is
        seeded with ``seed[e]`` alone, so the batch replays E single-copy envs. ``None``:
        continue the copies' streams with their next episode (a fresh random seed on the
        first reset).
        """
        if seed is not None:
            self._base_keys = self._keys_for(seed)
            self._episode = 0
        elif self._base_keys is None:
            self._base_keys = self._keys_for(secrets.randbits(32))
            self._episode = 0
        else:
            self._episode += 1
        self._rng = StreamRNG(fold_in(self._base_keys, self._episode))
        n = self.num_agents
        self.state.zero_()
        self.pos[:, :n] = self._rng.uniform(n, 2, low=-1.0, high=1.0)
        self._target.reset(self._rng, self.state[n, :2], self.state[n, 2:])
        self.t = 0
        self._needs_reset = False
        if self.links is not None:
            self.links.start(fold_in(self._base_keys, self._episode), self.state)
        return self.observe()

    def step(self, actions: torch.Tensor):
        """Advance every copy by one step.

        actions: ``[E, N, 2]`` floats in [-1, 1] (out-of-range values are clipped) or, in the
        discrete mode, ``[E, N]`` integers in 0..4.

        Returns ``(obs [E, N, D], rewards [E, N], terminated [E], truncated [E], info)``;
        ``info["private_reward"]`` is eq. (9)'s r_i whatever the scheme, and
        ``info["distance"]`` each tracker's distance to the target.  # [E, N]
        ``info["graph_reward"]`` is r_i over every link of the run's graph, what evaluations
        report; it is ``private_reward`` unless links vary (``mad3pg.env.links``), when r_i
        drops the terms of down links and ``info["link_up"]`` is the link state.  # [E, N, K]
        """
        if self._needs_reset:
            raise RuntimeError("the episode is over (or never began): call reset() first")
        control = self._control(actions)  # [E, N, 2]
        n, cfg = self.num_agents, self.config
        tracker_pos, tracker_vel = self.state[:n, :2], self.state[:n, 2:]  # [N, 2, E]
        force = control.permute(1, 2, 0).mul(cfg.sensitivity)  # [N, 2, E]
        if self._contacts:
            force += physics.contact_force(
                self.state, self._pairs, cfg.tracker_size, cfg.contact_force, cfg.contact_margin
            )
        physics.integrate(
            tracker_pos,
            tracker_vel,
            force,
            dt=cfg.dt,
            damping=cfg.damping,
            mass=cfg.mass,
            max_speed=cfg.max_speed,
        )
        self._target.step(self._rng, self.state[n, :2], self.state[n, 2:], self.t)
        self.t += 1

        obs, private, distance = observations_rewards_distances(self.state, self.readouts)
        graph_reward = private  # eq. (9) over every link of the run's graph: the objective
        if self.links is not None:
            self.links.advance(self.state)
            obs, private = self.links.readouts(self.state)  # through the links that are up
        if cfg.reward == "shared":
            rewards = private.mean(dim=1, keepdim=True).expand(-1, n)
        elif cfg.reward == "neighbourhood":
            rewards = private @ self._observers_mean
        else:
            rewards = private
        truncated = self.t >= self.episode_length
        self._needs_reset = truncated
        info = {"private_reward": private, "graph_reward": graph_reward, "distance": distance}
        if self.links is not None:
            info["link_up"] = self.links.up  # [E, N, K] bool
        terminated = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        return obs, rewards, terminated, torch.full_like(terminated, truncated), info

    def observe(self) -> torch.Tensor:
        """Eq. (8) observations of the current state.  # [E, N, D]"""
        if self.links is not None:
            return self.links.readouts(self.state)[0]
        return observations(self.state, self.readouts)

    def set_state(self, states: torch.Tensor) -> None:
        """Place the world by hand, mid-episode: ``states  # [E, N+1, 4]`` (x, y, vx, vy of the
        trackers, then the target). The link state is recomputed for it (range, and a fresh
        per-step failure draw); ``observe()`` and the next ``step`` start from it."""
        if self._needs_reset:
            raise RuntimeError("set_state needs a running episode: call reset() first")
        expected = (self.num_envs, self.num_agents + 1, 4)
        if tuple(states.shape) != expected:
            raise ValueError(f"states must have shape {expected}, got {tuple(states.shape)}")
        self.state.copy_(states.permute(1, 2, 0))
        if self.links is not None:
            self.links.refresh(self.state)

    def physical_state(self) -> torch.Tensor:
        """A copy of the state, copies first: what the replay stores.  # [E, N+1, 4]"""
        return self.state.permute(2, 0, 1).clone()

    def observe_states(self, states: torch.Tensor) -> torch.Tensor:
        """Eq. (8) observations of stored states, by the same readout as ``step``, so they are
        the numbers ``step`` returned for them.  states [B, N+1, 4] -> [B, N, D]"""
        if self.links is not None:
            raise RuntimeError(
                "with range, failures, delay or switches the observations depend on the link "
                "state, not on the physical state alone: store the observations"
            )
        return observations_rewards_distances(states.permute(1, 2, 0).contiguous(), self.readouts)[
            0
        ]

    # -- helpers -----------------------------------------------------------------------
    def _keys_for(self, seed: int | Sequence[int]) -> torch.Tensor:
        """Per-copy keys: (seed, e) for an int seed, (seed[e], 0) for a sequence."""
        if isinstance(seed, numbers.Integral):
            seeds, copies = [as_seed(seed)] * self.num_envs, range(self.num_envs)
        elif isinstance(seed, (str, bytes)) or not isinstance(seed, Iterable):
            raise ValueError(f"reset's seed must be an integer or one per copy, got {seed!r}")
        else:
            seeds, copies = list(seed), [0] * self.num_envs
            if len(seeds) != self.num_envs:
                raise ValueError(
                    f"reset needs one seed per copy: got {len(seeds)} for {self.num_envs}"
                )
        copy_index = torch.tensor(list(copies), device=self.device)
        return fold_in(seed_keys(seeds, self.device), copy_index)

    def _control(self, actions: torch.Tensor) -> torch.Tensor:
        """Validated actions as forces per unit sensitivity.  -> [E, N, 2]"""
        actions = self._as_dense_real(actions)
        mode = "discrete" if self.discrete else "continuous"
        if tuple(actions.shape) != self.action_shape:
            raise ValueError(
                f"{mode} actions must have shape {self.action_shape}, got {tuple(actions.shape)}"
            )
        if self.discrete:
            if actions.is_floating_point():
                raise ValueError(f"discrete actions must be integers, got {actions.dtype}")
            actions = actions.long()  # any integer type; an out-of-range one wraps and is caught
            if bool(((actions < 0) | (actions >= len(DISCRETE_MOVES))).any()):
                raise ValueError("discrete actions must lie in 0..4 (stay, +x, −x, +y, −y)")
            return self._moves[actions]
        actions = actions.to(torch.float32)
        # A NaN makes the sum NaN; summing first is 5× cheaper than isnan().any() per step.
        if bool(actions.sum().isnan()) and bool(actions.isnan().any()):
            raise ValueError("actions contain NaN")
        return actions.clamp(-1.0, 1.0)

    def _as_dense_real(self, actions) -> torch.Tensor:
        """Actions as a plain tensor of real numbers on the env's device, cut from autograd
        (a policy's output may still carry its graph); anything else is refused."""
        if isinstance(actions, torch.Tensor) and (
            actions.layout != torch.strided or actions.is_nested or actions.is_quantized
        ):
            raise ValueError(f"actions must be a dense tensor, got layout {actions.layout}")
        try:
            actions = torch.as_tensor(actions, device=self.device)
        except (RuntimeError, NotImplementedError, TypeError, ValueError) as error:
            raise TypeError(f"actions must be a tensor or an array of numbers: {error}") from None
        if actions.requires_grad:  # a new view per step only when there is a graph to cut
            actions = actions.detach()
        if actions.is_complex() or actions.dtype == torch.bool:
            raise ValueError(f"actions must be real numbers, got {actions.dtype}")
        return actions


@dataclass(frozen=True)
class SlotLayout:
    """Which of each agent's K observation slots holds a neighbour, the target or padding,
    and its weight α_ij or β_i (graph 0's when links vary), and which agent a neighbour
    slot holds (``source``; the agent itself elsewhere: a message actor's address book).
    Tensors [N, K]."""

    neighbour: torch.Tensor  # bool
    target: torch.Tensor  # bool
    weight: torch.Tensor  # float
    width: int  # w: 4, or 5 with link flags
    source: torch.Tensor | None = None  # long; None in a layout built by hand

    @classmethod
    def build(cls, topology: Topology, slot_width: int = 4, link_slots=None) -> SlotLayout:
        n = topology.num_agents
        if link_slots is not None:  # the union of the graphs in use
            index = link_slots.index.cpu()
            real = torch.arange(index.shape[1])[None, :] < torch.tensor(link_slots.counts)[:, None]
        else:
            rows = [[j for j, _ in row] for row in observation_slots(topology)]
            index = torch.full((n, max(1, max(map(len, rows)))), -1, dtype=torch.long)
            for i, row in enumerate(rows):
                index[i, : len(row)] = torch.tensor(row, dtype=torch.long)
            real = index >= 0
        target = real & (index == n)
        neighbour = real & ~target
        alpha, beta = topology.adjacency(), topology.target_links()
        agent = torch.arange(n)[:, None].expand_as(index)
        weight = torch.where(neighbour, alpha[agent, index.clamp(0, n - 1)], 0.0)
        weight = torch.where(target, beta[:, None].expand_as(index), weight)
        source = torch.where(neighbour, index, agent)
        return cls(neighbour, target, weight.float(), slot_width, source)

    def to(self, device: torch.device) -> SlotLayout:
        source = None if self.source is None else self.source.to(device)
        return SlotLayout(self.neighbour.to(device), self.target.to(device),
                          self.weight.to(device), self.width, source)  # fmt: skip
