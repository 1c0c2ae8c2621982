"""The tracking world: physics, target motions, the batched env and its PettingZoo view."""

from mad3pg.env.tracking import TrackingConfig, TrackingEnv

__all__ = ["TrackingConfig", "TrackingEnv"]
