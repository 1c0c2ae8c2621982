"""Scripted target motions (SPEC §1: the paper does not give its target's motion, ours).

Each motion writes the target's position and velocity (``[2, E]`` each, copies last, see
``mad3pg.env.tracking``) in place, for all copies at once:
``reset`` draws the initial state (position uniform in ``[-1, 1]²`` as in MPE), ``step``
advances it by ``dt``. Random draws come from the env's per-copy ``StreamRNG``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from mad3pg.env.rng import StreamRNG


@dataclass(frozen=True)
class TargetParams:
    """The target-motion options of ``TrackingConfig``, gathered for the motions."""

    dt: float
    speed: float
    max_turn_rate: float
    turn_interval: int
    arena: float
    radius: float
    amplitude: float
    period: float


class TargetMotion:
    """Base class: a target that stays where it starts."""

    def __init__(self, params: TargetParams) -> None:
        self.params = params

    def reset(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor) -> None:
        """pos, vel  # [2, E], written in place"""
        pos.copy_(rng.uniform(2, low=-1.0, high=1.0).T)
        vel.zero_()

    def step(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor, t: int) -> None:
        """Advance from step ``t`` to ``t + 1``."""


class Static(TargetMotion):
    """The target does not move."""


def _unit(angle: torch.Tensor) -> torch.Tensor:
    """(cos θ, sin θ)  # [E] -> [2, E]"""
    return torch.stack((angle.cos(), angle.sin()))


def _heading_velocity(heading: torch.Tensor, speed: float, out: torch.Tensor) -> None:
    """out ← speed·(cos θ, sin θ), written row by row to stay contiguous.  out  # [2, E]"""
    torch.cos(heading, out=out[0])
    torch.sin(heading, out=out[1])
    out.mul_(speed)


class Linear(TargetMotion):
    """Constant velocity ``speed`` in a direction drawn at reset."""

    def reset(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor) -> None:
        super().reset(rng, pos, vel)
        heading = rng.uniform(low=-math.pi, high=math.pi)  # [E]
        _heading_velocity(heading, self.params.speed, vel)

    def step(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor, t: int) -> None:
        pos.add_(vel, alpha=self.params.dt)


class Circle(TargetMotion):
    """A circle of ``radius`` through the start point at ``speed``, direction drawn at reset."""

    def reset(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor) -> None:
        super().reset(rng, pos, vel)
        phase_and_turn = rng.uniform(2)  # [E, 2]
        self.phase = (2 * phase_and_turn[:, 0] - 1) * math.pi  # [E]
        self.turn = torch.where(phase_and_turn[:, 1] < 0.5, -1.0, 1.0)  # [E] ±1
        self.centre = pos - self.params.radius * _unit(self.phase)  # [2, E]
        self._write(pos, vel)

    def _write(self, pos: torch.Tensor, vel: torch.Tensor) -> None:
        radius, speed = self.params.radius, self.params.speed
        cos, sin = self.phase.cos(), self.phase.sin()
        pos.copy_(self.centre + radius * torch.stack((cos, sin)))
        vel.copy_(speed * self.turn * torch.stack((-sin, cos)))

    def step(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor, t: int) -> None:
        angular_speed = self.params.speed / self.params.radius
        self.phase = self.phase + self.turn * (angular_speed * self.params.dt)
        self._write(pos, vel)


class Sine(TargetMotion):
    """Forward at ``speed`` along a heading drawn at reset, swaying sideways as
    ``amplitude·sin(2π t / period)``."""

    def reset(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor) -> None:
        super().reset(rng, pos, vel)
        heading = rng.uniform(low=-math.pi, high=math.pi)  # [E]
        self.forward = _unit(heading)  # [2, E]
        self.side = torch.stack((-self.forward[1], self.forward[0]))  # [2, E]
        self.start = pos.clone()  # [2, E]
        self._write(pos, vel, 0)

    def _write(self, pos: torch.Tensor, vel: torch.Tensor, t: int) -> None:
        p = self.params
        time = t * p.dt
        omega = 2 * math.pi / p.period
        sway, sway_rate = (
            p.amplitude * math.sin(omega * time),
            p.amplitude * omega * math.cos(omega * time),
        )
        pos.copy_(self.start + (p.speed * time) * self.forward + sway * self.side)
        vel.copy_(p.speed * self.forward + sway_rate * self.side)

    def step(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor, t: int) -> None:
        self._write(pos, vel, t + 1)


class Maneuvering(TargetMotion):
    """The default: constant ``speed``; the heading turns at a piecewise-constant rate drawn
    uniformly from ``[-max_turn_rate, max_turn_rate]`` every ``turn_interval`` steps. While
    outside the arena ``[-arena, arena]²`` the target instead turns towards the origin, at
    most ``max_turn_rate``, so it always comes back."""

    def reset(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor) -> None:
        super().reset(rng, pos, vel)
        self.heading = rng.uniform(low=-math.pi, high=math.pi)  # [E]
        _heading_velocity(self.heading, self.params.speed, vel)

    def step(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor, t: int) -> None:
        p = self.params
        if t % p.turn_interval == 0:
            self.turn_rate = rng.uniform(low=-p.max_turn_rate, high=p.max_turn_rate)
        outside = torch.maximum(pos[0].abs(), pos[1].abs()) > p.arena  # [E]; any() is slower
        home = torch.atan2(-pos[1], -pos[0])  # [E] heading towards the origin
        error = torch.remainder(home - self.heading + math.pi, 2 * math.pi) - math.pi
        steer = (error / p.dt).clamp_(-p.max_turn_rate, p.max_turn_rate)
        rate = torch.lerp(self.turn_rate, steer, outside.to(steer.dtype))  # where(), 3× faster
        self.heading = self.heading + rate * p.dt
        _heading_velocity(self.heading, p.speed, vel)
        pos.add_(vel, alpha=p.dt)


TARGET_MOTIONS: dict[str, type[TargetMotion]] = {
    "maneuvering": Maneuvering,
    "static": Static,
    "linear": Linear,
    "circle": Circle,
    "sine": Sine,
}
