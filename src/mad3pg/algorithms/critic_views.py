"""Critic views: which agents critic i sees, as data (a boolean ``view  # [N, N]``,
``view[i, j]``: critic i reads agent j's observation and action).

The DDPG family's methods differ only here: MAD3PG's critic sees self + graph neighbours,
MADDPG's everyone, DDPG's itself. A new view is one function registered by name; a method
in the catalogue (``mad3pg.algorithms.catalogue``) then names it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from mad3pg.topology import Topology


@dataclass(frozen=True)
class CriticView:
    build: Callable[[Topology], torch.Tensor]
    """topology -> ``view  # [N, N]`` bool, the diagonal set."""
    reads_links: bool = False
    """Whether the view is what agent i hears: when links vary, it is then every agent i
    could hear, each read only in the transitions where its link was up."""


def neighbours(topology: Topology) -> torch.Tensor:
    """MAD3PG: {i} ∪ N_i, N_i = {j : α_ij > 0}."""
    n = topology.num_agents
    return (topology.adjacency() > 0) | torch.eye(n, dtype=torch.bool)


def everyone(topology: Topology) -> torch.Tensor:
    """MADDPG: the centralised critic."""
    n = topology.num_agents
    return torch.ones(n, n, dtype=torch.bool)


def itself(topology: Topology) -> torch.Tensor:
    """DDPG: the independent learner."""
    return torch.eye(topology.num_agents, dtype=torch.bool)


CRITIC_VIEWS: dict[str, CriticView] = {
    "neighbours": CriticView(neighbours, reads_links=True),
    "all": CriticView(everyone),
    "self": CriticView(itself),
}


def register_critic_view(
    name: str, build: Callable[[Topology], torch.Tensor], reads_links: bool = False
) -> None:
    """Add a critic view by name (a name already taken is refused)."""
    if name in CRITIC_VIEWS:
        raise ValueError(f"a critic view named {name!r} is already registered")
    CRITIC_VIEWS[name] = CriticView(build, reads_links)


def get_critic_view(name: str) -> CriticView:
    if name not in CRITIC_VIEWS:
        raise ValueError(f"critic view must be one of {', '.join(CRITIC_VIEWS)}, got {name!r}")
    return CRITIC_VIEWS[name]


def hop_view(topology: Topology, hops: int | str) -> torch.Tensor:
    """The K-hop in-neighbourhood: critic i sees every agent from which a path of at most K
    links leads to i (K = 0: itself, DDPG; 1: MAD3PG; ``all``: MADDPG). The truncated critic
    of networked MARL (Qu, Wierman and Li, 2020).  # [N, N] bool"""
    if hops == "all":
        return everyone(topology)
    step = neighbours(topology).to(torch.float32)  # {i} ∪ N_i: one hop, or staying
    view = torch.eye(topology.num_agents)
    for _ in range(int(hops)):
        view = ((view @ step) > 0).to(torch.float32)
    return view > 0


def critic_view(topology: Topology, name: str) -> torch.Tensor:
    """``view[i, j]``: critic i sees agent j's observation and action.  # [N, N] bool"""
    return get_critic_view(name).build(topology)
