"""Scripted target motions (the paper does not give its target's motion; these are ours).

Each motion writes the target's position and velocity (``[2, E]`` each, copies last, see
``mad3pg.env.tracking``) in place, for all copies at once:
``reset`` draws the initial state (position uniform in ``[-1, 1]²`` as in MPE), ``step``
advances it by ``dt``. Random draws come from the env's per-copy ``StreamRNG``.

A motion is one subclass, ``class Spiral(TargetMotion, name="spiral")``, with a frozen
``Params`` dataclass of its options: a docstring under each field and the field's checks in
``__post_init__``. Defining it registers it in ``TARGET_MOTIONS``; ``TrackingConfig`` then
takes its options by their field names and the command line gets a flag for each. Options
are flat names of the whole task, so name them ``target_...``; two motions that declare the
same name share that option and must agree on its type and default.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import torch

from mad3pg.env.rng import StreamRNG
from mad3pg.options import (
    require_field_types,
    require_integers,
    require_non_negative,
    require_positive,
)

TARGET_MOTIONS: dict[str, type[TargetMotion]] = {}
"""Motion name -> class, in the order the classes were defined."""


@dataclass(frozen=True)
class NoParams:
    """A motion without options."""


@dataclass(frozen=True)
class SpeedParams:
    target_speed: float = 0.5
    """Target speed in units/s; trackers reach about 2 units/s at full force."""

    def __post_init__(self) -> None:
        require_field_types(self)
        require_non_negative(self, ("target_speed",))


class TargetMotion:
    """Base class: a target that stays where it starts."""

    name: ClassVar[str]
    Params: ClassVar[type] = NoParams

    def __init_subclass__(cls, name: str | None = None, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        if name is not None:  # an abstract helper class passes no name
            _check_options(cls)
            cls.name = name
            TARGET_MOTIONS[name] = cls

    def __init__(self, params, dt: float) -> None:
        self.params = params
        self.dt = dt

    def reset(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor) -> None:
        """pos, vel  # [2, E], written in place"""
        pos.copy_(rng.uniform(2, low=-1.0, high=1.0).T)
        vel.zero_()

    def step(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor, t: int) -> None:
        """Advance from step ``t`` to ``t + 1``."""


def motion_options() -> dict[str, tuple[dataclasses.Field, list[str]]]:
    """Every registered motion's option: name -> (its field, the motions that take it)."""
    options: dict[str, tuple[dataclasses.Field, list[str]]] = {}
    for name, motion in TARGET_MOTIONS.items():
        for field in dataclasses.fields(motion.Params):
            options.setdefault(field.name, (field, []))[1].append(name)
    return options


def _check_options(motion: type[TargetMotion]) -> None:
    """The same option name must mean the same thing in every motion that declares it."""
    known = motion_options()
    for field in dataclasses.fields(motion.Params):
        if field.name in known:
            other, owners = known[field.name]
            if (other.type, other.default) != (field.type, field.default):
                raise ValueError(
                    f"motion option {field.name!r} differs from the one of {', '.join(owners)}"
                )


def _unit(angle: torch.Tensor) -> torch.Tensor:
    """(cos θ, sin θ)  # [E] -> [2, E]"""
    return torch.stack((angle.cos(), angle.sin()))


def _heading_velocity(heading: torch.Tensor, speed: float, out: torch.Tensor) -> None:
    """out ← speed·(cos θ, sin θ), written row by row to stay contiguous.  out  # [2, E]"""
    torch.cos(heading, out=out[0])
    torch.sin(heading, out=out[1])
    out.mul_(speed)


class Maneuvering(TargetMotion, name="maneuvering"):
    """The default: constant ``target_speed``; the heading turns at a piecewise-constant rate
    drawn uniformly from ``[-target_max_turn_rate, target_max_turn_rate]`` every
    ``target_turn_interval`` steps. While outside the arena ``[-arena, arena]²`` the target
    instead turns towards the origin, at most ``target_max_turn_rate``, so it always comes
    back."""

    @dataclass(frozen=True)
    class Params(SpeedParams):
        target_max_turn_rate: float = 1.0
        """Bound of the random turn rate, and of the turn home, in rad/s."""
        target_turn_interval: int = 10
        """Steps between draws of a new turn rate."""
        arena: float = 1.0
        """Half-width of the square the target is steered back into."""

        def __post_init__(self) -> None:
            super().__post_init__()
            require_integers(self, ("target_turn_interval",))
            require_positive(self, ("arena",))
            require_non_negative(self, ("target_max_turn_rate",))

    def reset(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor) -> None:
        super().reset(rng, pos, vel)
        self.heading = rng.uniform(low=-math.pi, high=math.pi)  # [E]
        _heading_velocity(self.heading, self.params.target_speed, vel)

    def step(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor, t: int) -> None:
        p, dt = self.params, self.dt
        max_rate = p.target_max_turn_rate
        if t % p.target_turn_interval == 0:
            self.turn_rate = rng.uniform(low=-max_rate, high=max_rate)
        outside = torch.maximum(pos[0].abs(), pos[1].abs()) > p.arena  # [E]; any() is slower
        home = torch.atan2(-pos[1], -pos[0])  # [E] heading towards the origin
        error = torch.remainder(home - self.heading + math.pi, 2 * math.pi) - math.pi
        steer = (error / dt).clamp_(-max_rate, max_rate)
        rate = torch.lerp(self.turn_rate, steer, outside.to(steer.dtype))  # where(), 3× faster
        self.heading = self.heading + rate * dt
        _heading_velocity(self.heading, p.target_speed, vel)
        pos.add_(vel, alpha=dt)


class Static(TargetMotion, name="static"):
    """The target does not move."""


class Linear(TargetMotion, name="linear"):
    """Constant velocity ``target_speed`` in a direction drawn at reset."""

    Params = SpeedParams

    def reset(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor) -> None:
        super().reset(rng, pos, vel)
        heading = rng.uniform(low=-math.pi, high=math.pi)  # [E]
        _heading_velocity(heading, self.params.target_speed, vel)

    def step(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor, t: int) -> None:
        pos.add_(vel, alpha=self.dt)


class Circle(TargetMotion, name="circle"):
    """A circle of ``target_radius`` through the start point at ``target_speed``, direction
    drawn at reset."""

    @dataclass(frozen=True)
    class Params(SpeedParams):
        target_radius: float = 0.5
        """Radius of the circle."""

        def __post_init__(self) -> None:
            super().__post_init__()
            require_positive(self, ("target_radius",))

    def reset(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor) -> None:
        super().reset(rng, pos, vel)
        phase_and_turn = rng.uniform(2)  # [E, 2]
        self.phase = (2 * phase_and_turn[:, 0] - 1) * math.pi  # [E]
        self.turn = torch.where(phase_and_turn[:, 1] < 0.5, -1.0, 1.0)  # [E] ±1
        self.centre = pos - self.params.target_radius * _unit(self.phase)  # [2, E]
        self._write(pos, vel)

    def _write(self, pos: torch.Tensor, vel: torch.Tensor) -> None:
        radius, speed = self.params.target_radius, self.params.target_speed
        cos, sin = self.phase.cos(), self.phase.sin()
        pos.copy_(self.centre + radius * torch.stack((cos, sin)))
        vel.copy_(speed * self.turn * torch.stack((-sin, cos)))

    def step(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor, t: int) -> None:
        angular_speed = self.params.target_speed / self.params.target_radius
        self.phase = self.phase + self.turn * (angular_speed * self.dt)
        self._write(pos, vel)


class Sine(TargetMotion, name="sine"):
    """Forward at ``target_speed`` along a heading drawn at reset, swaying sideways as
    ``target_amplitude·sin(2π t / target_period)``."""

    @dataclass(frozen=True)
    class Params(SpeedParams):
        target_amplitude: float = 0.3
        """Sideways amplitude."""
        target_period: float = 4.0
        """Sway period in seconds."""

        def __post_init__(self) -> None:
            super().__post_init__()
            require_positive(self, ("target_period",))
            require_non_negative(self, ("target_amplitude",))

    def reset(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor) -> None:
        super().reset(rng, pos, vel)
        heading = rng.uniform(low=-math.pi, high=math.pi)  # [E]
        self.forward = _unit(heading)  # [2, E]
        self.side = torch.stack((-self.forward[1], self.forward[0]))  # [2, E]
        self.start = pos.clone()  # [2, E]
        self._write(pos, vel, 0)

    def _write(self, pos: torch.Tensor, vel: torch.Tensor, t: int) -> None:
        p = self.params
        time = t * self.dt
        omega = 2 * math.pi / p.target_period
        sway, sway_rate = (
            p.target_amplitude * math.sin(omega * time),
            p.target_amplitude * omega * math.cos(omega * time),
        )
        pos.copy_(self.start + (p.target_speed * time) * self.forward + sway * self.side)
        vel.copy_(p.target_speed * self.forward + sway_rate * self.side)

    def step(self, rng: StreamRNG, pos: torch.Tensor, vel: torch.Tensor, t: int) -> None:
        self._write(pos, vel, t + 1)
