"""The replay buffer shared by the off-policy learners (SPEC §5, paper §3.3: FIFO, 10⁶)."""

from __future__ import annotations

from typing import NamedTuple

import torch


class Transitions(NamedTuple):
    """A batch of multi-agent transitions; B transitions, N agents, D observation size."""

    obs: torch.Tensor  # [B, N, D]
    actions: torch.Tensor  # [B, N, A] floats, or [B, N] ints in the discrete mode
    rewards: torch.Tensor  # [B, N]
    next_obs: torch.Tensor  # [B, N, D]
    terminated: torch.Tensor  # [B] bool: no bootstrapping past this step
    truncated: torch.Tensor  # [B] bool: time limit; learning targets still bootstrap


class ReplayBuffer:
    """Preallocated tensors on one device; the oldest transitions are overwritten first once
    ``capacity`` is reached; ``sample`` draws uniformly with a caller-given generator and uses
    the same indices for every field (and so for every agent)."""

    def __init__(
        self,
        capacity: int,
        num_agents: int,
        obs_dim: int,
        action_shape: tuple[int, ...] = (2,),
        action_dtype: torch.dtype = torch.float32,
        device: str | torch.device = "cpu",
    ) -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"capacity must be a positive integer, got {capacity!r}")
        self.capacity = capacity
        self.device = torch.device(device)

        def storage(*shape: int, dtype=torch.float32) -> torch.Tensor:
            return torch.zeros(capacity, *shape, dtype=dtype, device=self.device)

        self.storage = Transitions(
            obs=storage(num_agents, obs_dim),
            actions=storage(num_agents, *action_shape, dtype=action_dtype),
            rewards=storage(num_agents),
            next_obs=storage(num_agents, obs_dim),
            terminated=storage(dtype=torch.bool),
            truncated=storage(dtype=torch.bool),
        )
        self.position = 0  # where the next transition goes
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, batch: Transitions) -> None:
        """Append B transitions (B ≤ capacity), wrapping around at the end."""
        count = batch.obs.shape[0]
        if count > self.capacity:
            raise ValueError(f"cannot add {count} transitions to a buffer of {self.capacity}")
        for name, stored, new in zip(Transitions._fields, self.storage, batch):
            if tuple(new.shape) != (count, *stored.shape[1:]):
                raise ValueError(
                    f"{name} must have shape {(count, *stored.shape[1:])}, got {tuple(new.shape)}"
                )
        first = min(count, self.capacity - self.position)  # up to the end, the rest from 0
        for stored, new in zip(self.storage, batch):
            stored[self.position : self.position + first] = new[:first]
            if count > first:
                stored[: count - first] = new[first:]
        self.position = (self.position + count) % self.capacity
        self.size = min(self.size + count, self.capacity)

    def sample(self, batch_size: int, generator: torch.Generator) -> Transitions:
        """``batch_size`` transitions drawn uniformly with replacement."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        index = torch.randint(
            self.size, (batch_size,), generator=generator, device=generator.device
        ).to(self.device)
        return Transitions(*(stored[index] for stored in self.storage))

    def state_dict(self) -> dict:
        """Everything needed to resume: the filled part of the storage and the write position.
        A full buffer hands out its storage itself (no copy of what may be hundreds of MB)."""
        full = self.size == self.capacity
        return {
            "position": self.position,
            "size": self.size,
            **{
                name: stored if full else stored[: self.size].clone()
                for name, stored in self.storage._asdict().items()
            },
        }

    def load_state_dict(self, state: dict) -> None:
        size = state["size"]
        if size > self.capacity:
            raise ValueError(f"a saved buffer of {size} does not fit a capacity of {self.capacity}")
        for name, stored in self.storage._asdict().items():
            stored[:size] = state[name].to(self.device)
        self.position, self.size = state["position"], size
