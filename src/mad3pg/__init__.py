"""mad3pg: multi-agent RL for distributed, partially observable target tracking."""

from mad3pg.env.tracking import TrackingConfig, TrackingEnv
from mad3pg.topology import Topology, TopologyError, resolve_topology

__all__ = [
    "Topology",
    "TopologyError",
    "TrackingConfig",
    "TrackingEnv",
    "parallel_env",
    "resolve_topology",
]


def parallel_env(topology="paper-n3", render_mode=None, **options):
    """A PettingZoo ``ParallelEnv`` over one copy of the tracking task."""
    from mad3pg.env.pettingzoo import TrackingParallelEnv

    return TrackingParallelEnv(topology=topology, render_mode=render_mode, **options)
