"""Building a learner by name: the catalogue's row (``mad3pg.algorithms.catalogue``) gives its
class, config class and critic view; the class's ``from_spec`` builds it
(``mad3pg.algorithms.learner`` holds the contract every learner keeps).
"""

from __future__ import annotations

import dataclasses

import torch

from mad3pg.algorithms.catalogue import (
    FIXED,
    METHODS,
    OFF_POLICY,
    ON_POLICY,
    Method,
    get_method,
)
from mad3pg.algorithms.learner import Learner, LearnerSpec

__all__ = ["ALGORITHMS", "FIXED", "OFF_POLICY", "ON_POLICY", "PAPER_HPARAMS", "build"]

ALGORITHMS: dict[str, Method] = METHODS  # the catalogue itself: a registered method is here too
Algorithm = Method
get_algorithm = get_method
# the paper's Table 2 values, applied by --paper-hparams where a learner has the option
PAPER_HPARAMS = {"lr": 0.01, "gamma": 0.95, "hidden": 64}


def build(
    name: str,
    spec: LearnerSpec,
    config: object = None,
    *,
    device: str | torch.device = "cpu",
    generator: torch.Generator | None = None,
) -> Learner:
    """The learner ``name`` for ``spec``'s task, its initial weights drawn from
    ``generator``; ``spec.critic_view`` is filled in from the catalogue."""
    method = get_method(name)
    config = config if config is not None else method.config_class()
    if not isinstance(config, method.config_class):
        raise ValueError(
            f"{name} takes a {method.config_class.__name__}, got {type(config).__name__}"
        )
    spec = dataclasses.replace(spec, obs_sizes=tuple(spec.obs_sizes),
                               critic_view=method.critic_view)  # fmt: skip
    shared = getattr(config, "share_params", False)  # a config option, not every learner's
    learner = method.shared_learner_class if shared else method.learner_class
    return learner.from_spec(spec, config, device=device, generator=generator)
