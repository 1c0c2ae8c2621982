"""Counter-based random numbers with one independent stream per environment copy.

Why not ``torch.Generator``: a batched env must give copy ``e`` seeded with ``s`` exactly the
trajectory a single-copy env seeded with ``s`` gives, without a Python loop over copies, and
the same numbers on CPU and GPU. A generator shared by the batch interleaves the copies'
draws, and CPU and CUDA generators produce different streams. A stateless hash of
``(copy key, draw counter, element index)`` has none of these problems (the idea of JAX's
``fold_in`` and of Philox, with a cheaper 32-bit integer hash).

Values are kept below 2**32 inside int64 tensors, so every product stays below 2**63 and no
operation overflows on any device.
"""

from __future__ import annotations

import operator

import torch

MASK32 = 0xFFFFFFFF
SEED_LIMIT = 2**64
_MUL1 = 0x21F0AAAD  # the "lowbias32" constants of C. Wellons' hash-prospector
_MUL2 = 0x735A2D97
_GOLDEN = 0x9E3779B9


def mix32(x):
    """Bijective 32-bit integer hash, element-wise; on an int64 tensor of values < 2**32 or on
    a Python int below 2**32 (the operators are the same for both)."""
    x = x ^ (x >> 16)
    x = (x * _MUL1) & MASK32
    x = x ^ (x >> 15)
    x = (x * _MUL2) & MASK32
    return x ^ (x >> 15)


def mix32_int(x: int) -> int:
    """``mix32`` of a non-negative Python int of any size, folded to 32 bits first."""
    if x < 0:
        raise ValueError(f"expected a non-negative integer, got {x}")
    folded = 0
    while True:
        folded ^= x & MASK32
        x >>= 32
        if x == 0:
            return mix32(folded)


def hash32(x: int) -> int:
    """A 32-bit hash of a non-negative int below 2**64: ``mix32`` below 2**32, and above it
    a chain over both words, so that no seed is a shifted or folded copy of another (the
    fold of ``mix32_int`` maps 2**32 to 1)."""
    low, high = x & MASK32, x >> 32
    return mix32(low) if high == 0 else mix32(mix32(low) ^ mix32(high ^ _GOLDEN))


def as_seed(seed: object) -> int:
    """A seed as a Python int in [0, 2**64) (numpy and other integer types accepted)."""
    if isinstance(seed, bool):
        raise ValueError(f"seeds must be integers in [0, 2**64), got {seed!r}")
    try:
        value = operator.index(seed)
    except TypeError:
        raise ValueError(f"seeds must be integers in [0, 2**64), got {seed!r}") from None
    if not 0 <= value < SEED_LIMIT:
        raise ValueError(f"seeds must be integers in [0, 2**64), got {value}")
    return value


def seed_keys(seeds: list[int], device: torch.device | str = "cpu") -> torch.Tensor:
    """One 32-bit key per copy from integer seeds in [0, 2**64).  # [E] int64"""
    return torch.tensor([mix32_int(hash32(as_seed(s)) ^ _GOLDEN) for s in seeds], device=device)


def fold_in(keys: torch.Tensor, data: int | torch.Tensor) -> torch.Tensor:
    """New keys that depend on ``keys`` and ``data`` (an episode index, or a copy index per
    key).  # [E] int64"""
    mixed = mix32_int(data) if isinstance(data, int) else mix32(data & MASK32)
    return mix32(keys ^ mixed)


class StreamRNG:
    """Uniform draws from per-copy keys and a draw counter shared by all copies.

    All copies draw in lock-step (the env steps them together), so the counter is a Python
    int: a draw costs a handful of tensor ops whatever the number of copies.
    """

    def __init__(self, keys: torch.Tensor) -> None:
        self.keys = keys  # [E] int64
        self.counter = 0

    def uniform(self, *shape: int, low: float = 0.0, high: float = 1.0) -> torch.Tensor:
        """Uniform floats in ``[low, high)``.  # [E, *shape] float32"""
        numel = 1
        for size in shape:
            numel *= size
        draw_key = mix32(self.keys ^ mix32_int(self.counter))  # [E]
        self.counter += 1
        element = torch.arange(numel, device=self.keys.device) * _GOLDEN & MASK32
        bits = mix32(mix32(draw_key[:, None] ^ element))  # [E, numel]
        unit = (bits >> 8).to(torch.float32) * (1.0 / (1 << 24))  # 24 random bits, float32-exact
        return (low + (high - low) * unit).reshape(len(self.keys), *shape)
