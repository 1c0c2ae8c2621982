"""Torch's CPU threads on a machine that others share.

With OpenMP's default spin-waiting, every multi-threaded op waits at a barrier for threads
the OS has descheduled; when another process holds the cores, an env step then runs about
100× slower (benchmarks/results/contention.md). Two remedies, both on by default:

- ``GOMP_SPINCOUNT`` (how long an idle OpenMP thread spins before it sleeps) is bounded when
  ``mad3pg`` is imported, unless the user chose an OpenMP wait policy. OpenMP reads it when
  torch loads its runtime, so it acts only when ``mad3pg`` is imported before ``torch``; a
  script that imports torch first sets ``GOMP_SPINCOUNT=10000`` (or ``OMP_WAIT_POLICY``)
  in its environment itself.
- ``ThreadGovernor``: a run lowers its torch threads while other processes keep the cores it
  may use busy, and raises them back (never above the count it started with) when they stop.
  On one machine the thread count does not change a run's numbers (measured, and tested).

No torch import at module level: ``mad3pg/__init__`` calls ``bound_spin_wait`` first.
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

SPIN_COUNT = "10000"  # spins before an idle OpenMP thread sleeps: as fast as spinning when idle
_WAIT_SETTINGS = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")
_state = {"bounded": False}


def bound_spin_wait() -> None:
    """Bound OpenMP's spin-waiting, unless the user set a policy or torch is already loaded
    (then it would not act, and ``spin_wait_bounded`` says so)."""
    if any(name in os.environ for name in _WAIT_SETTINGS):
        _state["bounded"] = _user_bounded()
    elif "torch" not in sys.modules:
        os.environ["GOMP_SPINCOUNT"] = SPIN_COUNT
        _state["bounded"] = True


def _user_bounded() -> bool:
    policy = os.environ.get("OMP_WAIT_POLICY", "").strip().upper()
    spin = os.environ.get("GOMP_SPINCOUNT", "").strip()
    return policy == "PASSIVE" or (spin.isdigit() and int(spin) <= 100_000)


def spin_wait_bounded() -> bool:
    """Whether torch's OpenMP threads sleep soon after their work (not spin at length)."""
    return _state["bounded"]


def usable_cores() -> int:
    """Cores this process may run on: its affinity mask, capped by a cgroup CPU quota."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    quota = _cgroup_quota()
    return max(1, min(cores or 1, math.ceil(quota) if quota else cores or 1))


def _cgroup_quota() -> float | None:
    """The cgroup's CPU limit in cores (v2 ``cpu.max``, v1 ``cfs_quota_us``), or None."""
    try:
        text = Path("/sys/fs/cgroup/cpu.max").read_text().split()
        if text and text[0] != "max":
            return int(text[0]) / int(text[1])
    except (OSError, ValueError, IndexError):
        pass
    try:
        quota = int(Path("/sys/fs/cgroup/cpu/cpu.cfs_quota_us").read_text())
        period = int(Path("/sys/fs/cgroup/cpu/cpu.cfs_period_us").read_text())
        return quota / period if quota > 0 else None
    except (OSError, ValueError):
        return None


class CoreUse:
    """How many of this process's usable cores other processes kept busy since the last
    reading, from ``/proc/stat`` (those cores only) less this process's own CPU time."""

    def __init__(self) -> None:
        cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
        self.cpus = {f"cpu{i}" for i in cpus}
        self.tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        self.last = self._read()

    def _read(self) -> tuple[float, float, float] | None:
        try:
            lines = Path("/proc/stat").read_text().splitlines()
        except OSError:
            return None
        busy = 0
        for line in lines:
            name, *fields = line.split()
            if name in self.cpus:
                values = [int(v) for v in fields]
                busy += sum(values) - values[3] - values[4]  # all but idle and iowait
        own = os.times()
        return time.monotonic(), busy / self.tick, own.user + own.system

    def others(self) -> float | None:
        """Cores kept busy by other processes since the last call (None: unknown)."""
        now = self._read()
        if now is None or self.last is None or now[0] - self.last[0] < 0.05:
            return None
        (t0, busy0, own0), (t1, busy1, own1) = self.last, now
        self.last = now
        return max(0.0, (busy1 - busy0) - (own1 - own0)) / (t1 - t0)


class ThreadGovernor:
    """Torch's threads for a run: as many as it started with, fewer while others keep the
    usable cores busy (``adjust`` once per training round: a reading costs microseconds)."""

    def __init__(self) -> None:
        import torch

        self.torch = torch
        self.most = min(torch.get_num_threads(), usable_cores())
        self.use = CoreUse()

    def adjust(self) -> int:
        others = self.use.others()
        if others is not None:
            wanted = max(1, min(self.most, round(usable_cores() - others)))
            if wanted != self.torch.get_num_threads():
                self.torch.set_num_threads(wanted)
        return self.torch.get_num_threads()


def contention_warning(seconds: float = 0.2) -> str | None:
    """A warning when other processes already keep the usable cores busy and torch's
    threads would spin-wait for them (the setting that collapses), else None."""
    import torch

    threads = torch.get_num_threads()
    if threads == 1 or spin_wait_bounded():
        return None
    use = CoreUse()
    time.sleep(seconds)
    others = use.others()
    if others is None or others < usable_cores() - threads + 0.5:
        return None
    return (
        f"warning: other processes keep {others:.1f} of the {usable_cores()} usable cores "
        f"busy, and torch's {threads} threads spin-wait for each other (OpenMP's default): "
        "this can run 100x slower. Import mad3pg before torch, or set GOMP_SPINCOUNT=10000 "
        "(or OMP_WAIT_POLICY=PASSIVE) before starting Python, or pass --threads 1."
    )
