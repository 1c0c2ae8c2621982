"""How much memory a new allocation may take, so that oversized requests are refused with
their sizes before anything is allocated.

Three limits can bind, and the tightest one counts: the machine's free memory (Linux's
MemAvailable), the process's address-space limit (``ulimit -v``, RLIMIT_AS) less what it has
mapped already, and its cgroup's memory limit (a container's or a cluster job's: cgroup v2
``memory.max``, v1 ``memory.limit_in_bytes``) less the cgroup's usage.

``keep_freed_memory``: ``import mad3pg`` has glibc's malloc recycle freed memory (unless
``MAD3PG_KEEP_FREED_MEMORY=0``).
"""

from __future__ import annotations

import ctypes
import resource
from pathlib import Path

PROC = Path("/proc")
CGROUP = Path("/sys/fs/cgroup")
UNLIMITED = 1 << 60  # cgroup v1 writes "no limit" as a number near 2**63


def available_memory() -> int | None:
    """Bytes a new allocation may take: the tightest of the limits above; None if none is
    known (not Linux)."""
    bounds = [b for b in (_mem_available(), _address_space_left(), _cgroup_left()) if b is not None]
    return max(0, min(bounds)) if bounds else None


def _mem_available() -> int | None:
    try:
        for line in (PROC / "meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _address_space_left() -> int | None:
    """RLIMIT_AS less this process's mapped size (VmSize), or None without a limit."""
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft == resource.RLIM_INFINITY:
        return None
    try:
        for line in (PROC / "self" / "status").read_text().splitlines():
            if line.startswith("VmSize:"):
                return soft - int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return soft


def _cgroup_left() -> int | None:
    """The cgroup's limit less its usage, or None without a limit (or a cgroup to read)."""
    try:
        lines = (PROC / "self" / "cgroup").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        hierarchy, controllers, path = (line.split(":", 2) + ["", ""])[:3]
        if hierarchy == "0" and controllers == "":  # v2: one unified hierarchy
            left = _limit_left(CGROUP, path, "memory.max", "memory.current")
        elif "memory" in controllers.split(","):  # v1: the memory controller's own
            left = _limit_left(CGROUP / "memory", path, "memory.limit_in_bytes",
                               "memory.usage_in_bytes")  # fmt: skip
        else:
            continue
        if left is not None:
            return left
    return None


def _limit_left(root: Path, path: str, limit_file: str, usage_file: str) -> int | None:
    """In the process's own cgroup folder, or at the root when a container shows only its
    own (the path then does not exist inside it)."""
    for folder in (root / path.lstrip("/"), root):
        try:
            limit = (folder / limit_file).read_text().strip()
            usage = int((folder / usage_file).read_text().strip())
        except (OSError, ValueError):
            continue
        if limit == "max" or int(limit) >= UNLIMITED:
            return None
        return int(limit) - usage
    return None


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
KEEP_FREED_BYTES = 1 << 30


def keep_freed_memory(limit: int = KEEP_FREED_BYTES) -> bool:
    """Have glibc's malloc keep freed blocks of up to ``limit`` bytes for reuse instead of
    handing them back to the kernel. By default a block above its mmap threshold (at least
    128 KiB) is unmapped when freed, so the next op's output of that size is fresh pages
    the kernel must fault in and zero, one fault per 4 KiB, on every step. At N = 100 the
    set encoder's [E, N, K, 64] temporaries are 51 MB each and the env's all-pairs contacts
    are as large: most of an act went in faults (``benchmarks/freed_memory.py``). The numbers
    a run computes do not change; its peak memory can grow (the freed blocks stay with the
    process). Returns whether both settings took: False, with nothing done, off glibc."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError, TypeError):  # no mallopt (macOS), or no CDLL(None)
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    return mallopt(_M_MMAP_THRESHOLD, limit) == 1 and mallopt(_M_TRIM_THRESHOLD, limit) == 1
