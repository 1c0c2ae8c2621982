"""The seeds a run derives from its one seed: each round's episode starts, and the
generator of exploration noise and replay sampling (the weights' is the seed itself)."""

from __future__ import annotations

from mad3pg.env.rng import MASK32, hash32, mix32, mix32_int

# Below these the first scheme, mix32 of the fold of (seed << 40) | (round << 1) | 1, never
# repeats a value: (seed << 8) ^ (2·round + 1) before the mix. Past them it did (seed s,
# round r + 128 = seed s + 1, round r), so seeds shared episode starts at E = 50.
_FIRST_SCHEME_SEEDS, _FIRST_SCHEME_ROUNDS = 2**24, 128


def round_seed(seed: int, round_index: int) -> int:
    """The env seed of the ``round_index``-th batch of E training episodes: a hash of both,
    so no two (seed, round) pairs share starts but by a 32-bit hash's chance. Within the
    first scheme's collision-free range its values are kept, so that runs trained before
    this change (every DDPG-family run at E = 250 and 25,000 episodes) reproduce."""
    if seed < _FIRST_SCHEME_SEEDS and round_index < _FIRST_SCHEME_ROUNDS:
        return mix32_int((seed << 40) | (round_index << 1) | 1)
    return mix32(hash32(seed) ^ mix32((round_index ^ 0x85EBCA6B) & MASK32))


def exploration_seed(seed: int) -> int:
    """The seed of the exploration-noise and replay-sampling generator (not the weights')."""
    return hash32(seed)
