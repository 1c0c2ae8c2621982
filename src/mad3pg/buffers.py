"""The replay buffer shared by the off-policy learners (paper §3.3: FIFO, 10⁶).

What it stores for ``obs`` and ``next_obs`` need not be the observations themselves: the
training loop stores the env's physical state, ``[N+1, 4]`` per transition, and the buffer
rebuilds eq. (8) with the env's own readout when it samples (``decode``). At N = 100 on a
grid that is 4.4 kB a transition instead of 17.2 kB, so 10⁶ transitions take 4.4 GB, not
17 GB; the rebuilt observations are the very numbers the env returned.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import torch

from mad3pg.memory import available_memory
from mad3pg.options import require_integer


class Transitions(NamedTuple):
    """A batch of multi-agent transitions; B transitions, N agents, D observation size."""

    obs: torch.Tensor  # [B, N, D]
    actions: torch.Tensor  # [B, N, A] floats, or [B, N] ints in the discrete mode
    rewards: torch.Tensor  # [B, N]
    next_obs: torch.Tensor  # [B, N, D]
    terminated: torch.Tensor  # [B] bool: no bootstrapping past this step
    truncated: torch.Tensor  # [B] bool: time limit; learning targets still bootstrap
    links: torch.Tensor | None = None  # [B, N, K] bool: link state at obs (varying links only)
    next_links: torch.Tensor | None = None  # [B, N, K] bool: at next_obs
    discount: torch.Tensor | None = None  # [B]: γ^m of an m-step transition (n-step returns)


Decode = Callable[[torch.Tensor], torch.Tensor]  # stored [B, *obs_shape] -> obs [B, N, D]


class ReplayBuffer:
    """Preallocated tensors on one device; the oldest transitions are overwritten first once
    ``capacity`` is reached; ``sample`` draws uniformly with a caller-given generator and uses
    the same indices for every field (and so for every agent).

    ``obs_shape``: what one transition stores for ``obs`` (and ``next_obs``), ``[N, D]``
    observations or, with ``decode``, anything ``decode`` turns into them (an env state)."""

    def __init__(
        self,
        capacity: int,
        num_agents: int,
        obs_shape: tuple[int, ...],
        action_shape: tuple[int, ...] = (2,),
        action_dtype: torch.dtype = torch.float32,
        device: str | torch.device = "cpu",
        decode: Decode | None = None,
        link_shape: tuple[int, int] | None = None,
        discounts: bool = False,
    ) -> None:
        require_integer(capacity, "capacity")
        self.capacity = capacity
        self.device = torch.device(device)
        self.decode = decode
        self.bytes_per_transition = self.transition_bytes(
            num_agents, obs_shape, action_shape, action_dtype, link_shape, discounts
        )
        _check_fits(capacity, self.bytes_per_transition, self.device)

        def storage(*shape: int, dtype=torch.float32) -> torch.Tensor:
            return torch.zeros(capacity, *shape, dtype=dtype, device=self.device)

        self.storage = Transitions(
            obs=storage(*obs_shape),
            actions=storage(num_agents, *action_shape, dtype=action_dtype),
            rewards=storage(num_agents),
            next_obs=storage(*obs_shape),
            terminated=storage(dtype=torch.bool),
            truncated=storage(dtype=torch.bool),
            links=None if link_shape is None else storage(*link_shape, dtype=torch.bool),
            next_links=None if link_shape is None else storage(*link_shape, dtype=torch.bool),
            discount=storage() if discounts else None,
        )
        self.position = 0  # where the next transition goes
        self.size = 0

    def __len__(self) -> int:
        return self.size

    @staticmethod
    def transition_bytes(
        num_agents: int,
        obs_shape: tuple[int, ...],
        action_shape: tuple[int, ...],
        action_dtype: torch.dtype,
        link_shape: tuple[int, int] | None = None,
        discounts: bool = False,
    ) -> int:
        """Bytes one stored transition takes: obs and next obs, actions, rewards, two flags,
        the two link states when links vary, and γ^m with n-step returns."""
        action_bytes = torch.empty(0, dtype=action_dtype).element_size()
        link_bytes = 0 if link_shape is None else 2 * math.prod(link_shape)
        return (
            4 * 2 * math.prod(obs_shape) + action_bytes * num_agents * math.prod(action_shape)
            + 4 * num_agents + 2 + link_bytes + (4 if discounts else 0)
        )  # fmt: skip

    def add(self, batch: Transitions) -> None:
        """Append B transitions (B ≤ capacity), wrapping around at the end."""
        count = batch.obs.shape[0]
        if count > self.capacity:
            raise ValueError(f"cannot add {count} transitions to a buffer of {self.capacity}")
        for name, stored, new in zip(Transitions._fields, self.storage, batch):
            if (stored is None) != (new is None):
                held = "holds" if stored is not None else "holds no"
                raise ValueError(f"this buffer {held} {name}; the transitions do not match")
            if stored is not None and tuple(new.shape) != (count, *stored.shape[1:]):
                raise ValueError(
                    f"{name} must have shape {(count, *stored.shape[1:])}, got {tuple(new.shape)}"
                )
        first = min(count, self.capacity - self.position)  # up to the end, the rest from 0
        for stored, new in zip(self.storage, batch):
            if stored is None:
                continue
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
        sample = Transitions(*(None if s is None else s[index] for s in self.storage))
        if self.decode is None:
            return sample
        both = self.decode(torch.cat([sample.obs, sample.next_obs]))  # one call for the two
        return sample._replace(obs=both[:batch_size], next_obs=both[batch_size:])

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
                if stored is not None
            },
        }

    def load_state_dict(self, state: dict) -> None:
        size = state["size"]
        if size > self.capacity:
            raise ValueError(f"a saved buffer of {size} does not fit a capacity of {self.capacity}")
        for name, stored in self.storage._asdict().items():
            if stored is None:
                continue
            saved = state[name]
            if tuple(saved.shape[1:]) != tuple(stored.shape[1:]):
                raise ValueError(
                    f"the saved buffer's {name} has entries of shape {tuple(saved.shape[1:])}, "
                    f"this buffer's {tuple(stored.shape[1:])}: the checkpoint was written by "
                    "another layout (before the replay stored env states, issue 11, it stored "
                    "observations) and cannot be resumed by this version"
                )
            stored[:size] = saved.to(self.device)
        self.position, self.size = state["position"], size


def _check_fits(capacity: int, bytes_per_transition: int, device: torch.device) -> None:
    """Refuse a CPU buffer larger than the memory available, naming the sizes, instead of
    letting the allocator (or, with overcommit, the out-of-memory killer) fail later."""
    needed = capacity * bytes_per_transition
    available = available_memory() if device.type == "cpu" else None
    if available is not None and needed > available:
        raise MemoryError(
            f"a replay buffer of {capacity:,} transitions × {bytes_per_transition:,} bytes "
            f"needs {needed / 2**30:.1f} GiB, more than the {available / 2**30:.1f} GiB "
            "available: lower buffer_size"
        )


class NStepReturns:
    """Turns one-step transitions of E lock-step copies into n-step ones: from step t,
    ``R = Σ_{k<m} γ^k r_{t+k}`` over m = n steps (fewer at the episode's end, or up to a
    termination), the observation m steps on, and ``discount = γ^m``; a termination inside
    the window makes the transition terminal. ``push`` returns what is complete after a step,
    ``flush`` the rest at the episode's end."""

    def __init__(self, n: int, gamma: float) -> None:
        self.n, self.gamma = n, gamma
        self.window: list[Transitions] = []

    def push(self, step: Transitions) -> list[Transitions]:
        self.window.append(step)
        if len(self.window) < self.n:
            return []
        ready = self._first()
        self.window.pop(0)
        return [ready]

    def flush(self) -> list[Transitions]:
        ready = []
        while self.window:
            ready.append(self._first())
            self.window.pop(0)
        return ready

    def _first(self) -> Transitions:
        """The n-step transition of the window's first step (the window's length m ≤ n)."""
        first = self.window[0]
        reward = torch.zeros_like(first.rewards)  # [E, N]
        alive = torch.ones_like(first.terminated, dtype=first.rewards.dtype)  # [E]
        discount = torch.ones_like(alive)
        last = first
        for step in self.window:
            reward += (discount * alive)[:, None] * step.rewards
            discount = discount * self.gamma
            last = step
            alive = alive * (~step.terminated).to(alive.dtype)
        terminated = alive == 0
        return first._replace(rewards=reward, next_obs=last.next_obs, terminated=terminated,
                              truncated=last.truncated, next_links=last.next_links,
                              discount=discount)  # fmt: skip
