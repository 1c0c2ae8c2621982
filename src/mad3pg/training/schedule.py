"""Collect, then learn: one schedule per training kind, so the step loop has no branch on it.

A round is E lock-step episodes. The loop calls ``start(obs)`` after the reset, then after
every env step ``collect(step, info)`` and ``due(transitions, updates)``, and ``finish()``
after the round's last step; ``due`` and ``finish`` yield the ``Metrics`` of each learning
step they take (the learner counts its gradient steps in ``updates``).

- ``OffPolicy``: every transition into the replay (as n-step returns if asked), and one
  ``update`` per ``update_every`` transitions from ``learning_starts`` on: the MADDPG code's
  schedule, independent of E;
- ``OnPolicy``: the round's transitions are one rollout, learnt at its end;
- ``Fixed``: nothing to learn.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Protocol

import torch

from mad3pg.algorithms.catalogue import FIXED, OFF_POLICY, ON_POLICY
from mad3pg.algorithms.learner import Learner, Metrics, OffPolicyLearner, OnPolicyLearner
from mad3pg.buffers import NStepReturns, ReplayBuffer, Transitions
from mad3pg.env.tracking import TrackingEnv
from mad3pg.training.config import TrainConfig


class Schedule(Protocol):
    def start(self, obs: torch.Tensor) -> None: ...

    def collect(self, step: Transitions, info: dict) -> None: ...

    def due(self, transitions: int, updates: int) -> Iterator[Metrics]: ...

    def finish(self) -> Iterator[Metrics]: ...

    def state_dict(self) -> dict | None: ...

    def load_state_dict(self, state: dict | None) -> None: ...


def updates_due(transitions: int, learning_starts: int, update_every: int) -> int:
    """Updates owed after ``transitions``: one per ``update_every`` from ``learning_starts``."""
    if transitions < learning_starts:
        return 0
    return transitions // update_every - (learning_starts - 1) // update_every


class OffPolicy:
    def __init__(
        self, config: TrainConfig, env: TrackingEnv, learner: OffPolicyLearner,
        generator: torch.Generator,
    ) -> None:  # fmt: skip
        self.learner, self.env, self.generator = learner, env, generator
        self.replay = config.learner.replay
        self.learning_starts = config.learning_starts
        layout = config.task.layout
        self.batch_size = self.replay.joint_batch(layout.num_agents)
        # the replay keeps states and rebuilds eq. (8) on sampling (buffers.py), unless links
        # vary: then eq. (8) depends on the link state too and is stored as it was
        self.buffer = ReplayBuffer(
            self.replay.buffer_size,
            layout.num_agents,
            layout.replay_obs_shape,
            layout.action_shape,
            layout.action_dtype,
            device=env.device,
            decode=None if env.links else env.observe_states,
            link_shape=layout.link_shape,
            discounts=self.replay.n_step > 1,
        )

    def _stored(self, obs: torch.Tensor) -> torch.Tensor:
        """What the replay keeps of a step: the physical state, or the observations."""
        return obs if self.env.links else self.env.physical_state()

    def start(self, obs: torch.Tensor) -> None:
        self.state = self._stored(obs)  # [E, N+1, 4] or, with links, [E, N, D]
        self.links = self.env.links.up if self.env.links else None  # [E, N, K] at obs
        n_step = self.replay.n_step
        self.returns = NStepReturns(n_step, self.replay.gamma) if n_step > 1 else None

    def collect(self, step: Transitions, info: dict) -> None:
        next_state, next_links = self._stored(step.next_obs), info.get("link_up")
        stored = step._replace(obs=self.state, next_obs=next_state, links=self.links,
                               next_links=next_links)  # fmt: skip
        for transition in self.returns.push(stored) if self.returns else [stored]:
            self.buffer.add(transition)
        self.state, self.links = next_state, next_links

    def due(self, transitions: int, updates: int) -> Iterator[Metrics]:
        owed = updates_due(transitions, self.learning_starts, self.replay.update_every)
        for _ in range(owed - updates):
            yield self.learner.update(self.buffer.sample(self.batch_size, self.generator))

    def finish(self) -> Iterator[Metrics]:
        for transition in self.returns.flush() if self.returns else []:  # the last steps
            self.buffer.add(transition)
        return iter(())

    def state_dict(self) -> dict | None:
        return self.buffer.state_dict()

    def load_state_dict(self, state: dict | None) -> None:
        if state is None:
            raise ValueError("the checkpoint holds no replay buffer for this off-policy run")
        self.buffer.load_state_dict(state)


class OnPolicy:
    def __init__(
        self, config: TrainConfig, env: TrackingEnv, learner: OnPolicyLearner,
        generator: torch.Generator,
    ) -> None:  # fmt: skip
        self.learner, self.generator = learner, generator
        self.rollout: list[Transitions] = []

    def start(self, obs: torch.Tensor) -> None:
        self.rollout = []

    def collect(self, step: Transitions, info: dict) -> None:
        self.rollout.append(step)  # fresh tensors every step; stacked at the end

    def due(self, transitions: int, updates: int) -> Iterator[Metrics]:
        return iter(())

    def finish(self) -> Iterator[Metrics]:
        fields = list(zip(*self.rollout))[:6]  # obs ... truncated, each [T, E, ...]
        yield self.learner.learn(Transitions(*(torch.stack(f) for f in fields)), self.generator)

    def state_dict(self) -> dict | None:
        return None

    def load_state_dict(self, state: dict | None) -> None:
        pass


class Fixed:
    def __init__(self, config: TrainConfig, env: TrackingEnv, learner: Learner, generator):
        pass

    def start(self, obs: torch.Tensor) -> None:
        pass

    def collect(self, step: Transitions, info: dict) -> None:
        pass

    def due(self, transitions: int, updates: int) -> Iterator[Metrics]:
        return iter(())

    def finish(self) -> Iterator[Metrics]:
        return iter(())

    def state_dict(self) -> dict | None:
        return None

    def load_state_dict(self, state: dict | None) -> None:
        pass


class Diagnostics:
    """Sums of what the updates of a round return (each ``[N]``), on the device; read once
    per round, so logging adds no host sync per update."""

    def __init__(self) -> None:
        self.sums: dict[str, torch.Tensor] = {}
        self.count = 0

    def add(self, values: dict[str, torch.Tensor]) -> None:
        for name, value in values.items():
            self.sums[name] = self.sums.get(name, 0) + value.detach().float()
        self.count += 1

    def means(self) -> dict[str, float]:
        """Each value's mean over the updates and the agents."""
        return {name: (total.mean() / self.count).item() for name, total in self.sums.items()}


SCHEDULES: dict[str, type] = {OFF_POLICY: OffPolicy, ON_POLICY: OnPolicy, FIXED: Fixed}


def make_schedule(
    config: TrainConfig, env: TrackingEnv, learner: Learner, generator: torch.Generator
) -> Schedule:
    """The schedule of the run's training kind (the catalogue's ``training``)."""
    return SCHEDULES[config.algorithm.training](config, env, learner, generator)
