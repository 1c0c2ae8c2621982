"""mad3pg: multi-agent RL for distributed, partially observable target tracking."""

import os

from mad3pg.memory import keep_freed_memory
from mad3pg.threads import bound_spin_wait

bound_spin_wait()  # before torch loads its OpenMP runtime, which reads it once (threads.py)
if os.environ.get("MAD3PG_KEEP_FREED_MEMORY") != "0":
    keep_freed_memory()  # large temporaries reuse freed memory, not fresh pages (memory.py)

from mad3pg.env.tracking import TrackingConfig, TrackingEnv  # noqa: E402
from mad3pg.topology import Topology, TopologyError, resolve_topology  # noqa: E402

__all__ = [
    "Topology",
    "TopologyError",
    "TrackingConfig",
    "TrackingEnv",
    "aec_env",
    "parallel_env",
    "resolve_topology",
]


def parallel_env(topology="paper-n3", render_mode=None, **options):
    """A PettingZoo ``ParallelEnv`` over one copy of the tracking task."""
    from mad3pg.env.pettingzoo import TrackingParallelEnv

    return TrackingParallelEnv(topology=topology, render_mode=render_mode, **options)


def aec_env(topology="paper-n3", render_mode=None, **options):
    """A PettingZoo ``AECEnv`` (agents act in turn) over one copy: ``parallel_env`` through
    PettingZoo's ``parallel_to_aec``; the step happens once every agent has acted, and each
    action is checked as it is given."""
    from mad3pg.env.pettingzoo import checked_aec_env

    return checked_aec_env(parallel_env(topology, render_mode=render_mode, **options))
