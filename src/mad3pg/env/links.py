"""Real communication: links that depend on range, fail at random, arrive late, or
follow a schedule of graphs; each env copy has its own link state.

Every link a copy could ever use is a fixed slot, so observation sizes never change: agent i's
slots are the union over the graphs in use of its in-neighbours (increasing order), then the
target if any graph links i to it. At each step a slot is *up* when

- its link is in the current graph (``switch_graphs``: graph ``(t // switch_every) mod G``),
- and, with ``comm_range`` r, the two ends are at most r apart (the target slot: agent and
  target; with ``comm_base="complete"`` every pair of agents and every agent-target pair is a
  potential link, so range alone decides),
- and it has not failed: with ``link_failure`` p each slot of each copy is down with
  probability p, drawn anew every step or once per episode (``failure_scope``), from a stream
  of its own, so a failure rate leaves the target's motion and the starts unchanged.

A down slot reads zero in eq. (8) and drops its term from eq. (9); with ``link_flags`` (on by
default whenever links can change) each slot carries one more entry, 1 when up and 0 when
down, which tells "link down" from "at the same place". With ``delay`` k an agent slot holds
the neighbour's state of k steps before (its first state, early in an episode); the target
slots and the agent's own state are current. Shapes: E copies, N agents, K slots, G graphs.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import torch

from mad3pg.env.rng import StreamRNG, fold_in
from mad3pg.topology import Topology, family, resolve_topology

COMM_BASES = ("graph", "complete")
FAILURE_SCOPES = ("step", "episode")
_LINK_STREAM = 0x51ED27  # salt of the failure stream, apart from the starts' and the target's


# the TrackingConfig options of this module: ``evaluate`` may set them apart from training
COMM_OPTIONS = ("comm_range", "comm_base", "link_failure", "failure_scope", "delay",
                "switch_graphs", "switch_every", "link_flags")  # fmt: skip


def links_can_change(config) -> bool:
    return config.comm_range is not None or config.link_failure > 0 or bool(config.switch_graphs)


def uses_link_model(config) -> bool:
    """Whether a ``TrackingConfig`` asks for anything beyond today's fixed, perfect graph."""
    return (links_can_change(config) or config.delay > 0 or config.comm_base != "graph"
            or config.link_flags is True)  # fmt: skip


def flags_on(config) -> bool:
    return links_can_change(config) if config.link_flags is None else config.link_flags


def evaluation_task(trained, overrides: dict):
    """The training task (a ``TrackingConfig``) under other communication ``overrides``,
    observed as the trained policy reads it: the slot flags stay as in training unless
    ``link_flags`` is given."""
    unknown = sorted(set(overrides) - set(COMM_OPTIONS))
    if unknown:
        raise ValueError(f"not a communication option: {unknown[0]!r}; "
                         f"choose from {', '.join(COMM_OPTIONS)}")  # fmt: skip
    if "link_flags" not in overrides:
        overrides = {**overrides, "link_flags": flags_on(trained)}
    return type(trained).from_options(trained, **overrides)


def link_graphs(topology: Topology, config) -> list[Topology]:
    """The graphs whose links make the slots: the switch list, the complete base, or the graph."""
    n = topology.num_agents
    if config.switch_graphs:
        graphs = [resolve_topology(spec.strip()) for spec in config.switch_graphs.split(",")]
        wrong = [g.name for g in graphs if g.num_agents != n]
        if wrong:
            raise ValueError(f"switch_graphs must all have {n} trackers like the run's graph; "
                             f"{', '.join(wrong)} do not")  # fmt: skip
        return graphs
    if config.comm_base == "complete":
        complete = family("complete", n)
        return [Topology(A=complete.A, B=(1.0,) * n, name=f"complete-{n}+target")]
    return [topology]


@dataclass(frozen=True)
class LinkSlots:
    """The fixed slots of the union of ``graphs`` (see the module doc)."""

    index: torch.Tensor  # [N, K] long: the slot's entity (N: the target; padding: i itself)
    weight: torch.Tensor  # [G, N, K]: α_ij or β_i in graph g; 0 where g lacks the link
    reward_weight: torch.Tensor  # [G, N, K]: −k·α_ij or −m·β_i
    counts: tuple[int, ...]  # real slots of each agent

    @classmethod
    def build(cls, graphs: list[Topology], k: float, m: float, device) -> LinkSlots:
        n = graphs[0].num_agents
        rows = []
        for i in range(n):
            row = sorted({j for g in graphs for j in g.neighbours(i)})
            if any(g.sees_target(i) for g in graphs):
                row.append(n)
            rows.append(row)
        width = max(1, max(len(row) for row in rows))
        index = torch.arange(n)[:, None].repeat(1, width)
        weight = torch.zeros(len(graphs), n, width)
        for i, row in enumerate(rows):
            for s, j in enumerate(row):
                index[i, s] = j
                for g, graph in enumerate(graphs):
                    weight[g, i, s] = graph.B[i] if j == n else graph.A[i][j]
        is_target = (index == n).to(weight.dtype)
        reward_weight = -(m * is_target + k * (1 - is_target)) * weight
        return cls(index.to(device), weight.to(device), reward_weight.to(device),
                   tuple(len(row) for row in rows))  # fmt: skip


class LinkModel:
    """The link state of E copies and the readouts of eq. (8)/(9) through it."""

    def __init__(self, topology: Topology, config, num_envs: int, device) -> None:
        self.config = config
        self.graphs = link_graphs(topology, config)
        self.slots = LinkSlots.build(self.graphs, config.reward_k, config.reward_m, device)
        self.n, self.num_envs = topology.num_agents, num_envs
        self.flags = flags_on(config)
        per_slot = 5 if self.flags else 4
        self.obs_dim = 4 + per_slot * self.slots.index.shape[1]
        self.sizes = tuple(4 + per_slot * count for count in self.slots.counts)
        self.up = torch.zeros(num_envs, self.n, self.slots.index.shape[1], dtype=torch.bool,
                              device=device)  # fmt: skip
        self._history: deque[torch.Tensor] = deque(maxlen=config.delay + 1)
        self._rng: StreamRNG | None = None
        self._episode_failed: torch.Tensor | None = None
        self.t = 0

    def graph_at(self, t: int) -> int:
        """Index of the graph in use at step t."""
        if len(self.graphs) == 1:
            return 0
        return (t // self.config.switch_every) % len(self.graphs)

    def start(self, keys: torch.Tensor, state: torch.Tensor) -> None:
        """A new episode from ``state``  # [N+1, 4, E]; ``keys`` the copies' episode keys."""
        self._rng = StreamRNG(fold_in(keys, _LINK_STREAM))
        self._history.clear()
        if self.config.delay:
            self._history.append(state.clone())
        self._episode_failed = None
        if self.config.link_failure > 0 and self.config.failure_scope == "episode":
            self._episode_failed = self._draw_failures()
        self.t = 0
        self._update_links(state)

    def advance(self, state: torch.Tensor) -> None:
        """One step on: ``state`` is the new state; links are redrawn for it."""
        self.t += 1
        if self.config.delay:
            self._history.append(state.clone())
        self._update_links(state)

    def refresh(self, state: torch.Tensor) -> None:
        """The links of the current step for a state placed by hand (``set_state``)."""
        if self.config.delay:
            self._history[-1] = state.clone()
        self._update_links(state)

    def _draw_failures(self) -> torch.Tensor:
        draws = self._rng.uniform(self.n, self.slots.index.shape[1])  # [E, N, K]
        return draws < self.config.link_failure

    def _update_links(self, state: torch.Tensor) -> None:
        present = self.slots.weight[self.graph_at(self.t)] > 0  # [N, K]
        up = present.expand(self.num_envs, -1, -1).clone()
        if self.config.comm_range is not None:
            up &= within_range(state, self.slots.index, self.config.comm_range)
        if self.config.link_failure > 0:
            failed = self._episode_failed
            if failed is None:
                failed = self._draw_failures()
            up &= ~failed
        self.up = up

    def readouts(self, state: torch.Tensor):
        """Eq. (8) through the links, and eq. (9)'s r_i over the up links.
        state  # [N+1, 4, E]  ->  obs [E, N, D], rewards [E, N]"""
        n, num_envs = self.n, state.shape[-1]
        graph, index = self.graph_at(self.t), self.slots.index
        own = state[:n]  # [N, 4, E]
        ends = state.index_select(0, index.flatten()).view(*index.shape, 4, num_envs)
        seen = ends  # what each slot holds: now, or with a delay k steps ago
        if self.config.delay:
            seen = self._history[0].index_select(0, index.flatten()).view_as(ends)
            is_target = (index == n)[:, :, None, None]
            seen = torch.where(is_target, ends, seen)  # the target is sensed now, not relayed
        up = self.up.permute(1, 2, 0).to(state.dtype)  # [N, K, E]
        weight = self.slots.weight[graph][:, :, None, None]
        relative = (seen - own[:, None]) * (weight * up[:, :, None])
        if self.flags:
            relative = torch.cat([relative, up[:, :, None]], dim=2)  # [N, K, 5, E]
        obs = torch.cat([own, relative.reshape(n, -1, num_envs)], dim=1)  # [N, D, E]
        squared = (ends[:, :, :2] - own[:, None, :2]).square().sum(dim=2)  # [N, K, E]
        rewards = (squared * self.slots.reward_weight[graph][:, :, None] * up).sum(dim=1)
        return obs.permute(2, 0, 1), rewards.T


def within_range(state: torch.Tensor, index: torch.Tensor, radius: float) -> torch.Tensor:
    """Whether each slot's two ends are at most ``radius`` apart (the boundary counts as in
    range).  state [N+1, 4, E], index [N, K]  ->  [E, N, K] bool"""
    n, num_envs = index.shape[0], state.shape[-1]
    ends = state.index_select(0, index.flatten())[:, :2].view(*index.shape, 2, num_envs)
    squared = (ends - state[:n, None, :2]).square().sum(dim=2)  # [N, K, E]
    return (squared <= radius * radius).permute(2, 0, 1)
