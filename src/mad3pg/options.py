"""Checks shared by the config dataclasses; each error names the option and the value refused."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable


def require_choice(config: object, name: str, choices: Iterable[str]) -> None:
    choices = tuple(choices)
    value = getattr(config, name)
    if value not in choices:
        raise ValueError(f"option {name} must be one of {', '.join(choices)}; got {value!r}")


def require_integer(value: object, what: str, minimum: int = 1) -> int:
    """``value`` if it is an int (not a bool) ≥ minimum (1: positive, 0: non-negative), else
    a ValueError that names ``what``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        kind = "positive" if minimum == 1 else "non-negative"
        raise ValueError(f"{what} must be a {kind} integer, got {value!r}")
    return value


def require_integers(config: object, names: Iterable[str], minimum: int = 1) -> None:
    """Each option of ``config`` an int (not a bool) ≥ minimum."""
    for name in names:
        require_integer(getattr(config, name), f"option {name}", minimum)


def require_link_failure(value: float, what: str = "option link_failure") -> None:
    """A link-failure probability p: 0 ≤ p ≤ 1."""
    if not 0 <= value <= 1:
        raise ValueError(f"{what} must lie in [0, 1], got {value!r}")


def require_comm_range(value: float | None, what: str = "option comm_range") -> None:
    """A communication range r: positive, or None for no limit."""
    if value is not None and not value > 0:
        raise ValueError(f"{what} must be positive, got {value!r}")


def require_batch_fits(config: object) -> None:
    """Off-policy learners: a minibatch is drawn from the replay, so it cannot be larger."""
    if config.batch_size > config.buffer_size:
        raise ValueError(
            f"option batch_size ({config.batch_size}) must not exceed buffer_size "
            f"({config.buffer_size}): minibatches are drawn from the replay buffer"
        )


def require_positive(config: object, names: Iterable[str]) -> None:
    for name in names:
        if not getattr(config, name) > 0:
            raise ValueError(f"option {name} must be positive, got {getattr(config, name)!r}")


def require_non_negative(config: object, names: Iterable[str]) -> None:
    for name in names:
        if not getattr(config, name) >= 0:
            raise ValueError(f"option {name} must be non-negative, got {getattr(config, name)!r}")


def require_unit_interval(config: object, names: Iterable[str]) -> None:
    """Each option in [0, 1] (discounts, λ, probabilities)."""
    for name in names:
        if not 0 <= getattr(config, name) <= 1:
            raise ValueError(f"option {name} must be in [0, 1], got {getattr(config, name)!r}")


def require_rate(config: object, names: Iterable[str]) -> None:
    """Each option in (0, 1] (Polyak rates)."""
    for name in names:
        if not 0 < getattr(config, name) <= 1:
            raise ValueError(f"option {name} must be in (0, 1], got {getattr(config, name)!r}")


def require_shared(config: object, name: str) -> None:
    """An option of the shared-parameter learners alone is refused without ``share_params``."""
    if getattr(config, name) and not config.share_params:
        raise ValueError(f"option {name} needs share_params (--share-params)")


# what a residual actor's linear law replaces (a learner config's ``REPLACES``)
RESIDUAL_LAW_REPLACES: dict[str, tuple[str, ...]] = {
    "law_linear_gains": ("law_gain_p", "law_gain_d", "law_contact_compensation")
}


def require_residual_gains(config: object) -> None:
    """The residual actor's law gains: non-negative, and only with ``residual_law``; a linear
    law's 7 or 8 finite gains instead of the consensus law's."""
    if config.law_contact_compensation and not config.residual_law:
        raise ValueError("option law_contact_compensation needs residual_law (--residual-law)")
    require_non_negative(config, ("law_contact_compensation",))
    for name in ("law_gain_p", "law_gain_d"):
        value = getattr(config, name)
        if value is not None and not config.residual_law:
            raise ValueError(f"option {name} needs residual_law (--residual-law)")
        if value is not None and not value >= 0:
            raise ValueError(f"option {name} must be non-negative or None, got {value!r}")
    if config.law_linear_gains is None:
        return
    if not config.residual_law:
        raise ValueError("option law_linear_gains needs residual_law (--residual-law)")
    require_linear_gains(config, "law_linear_gains")
    given = [name for name in ("law_gain_p", "law_gain_d") if getattr(config, name) is not None]
    given += ["law_contact_compensation"] * bool(config.law_contact_compensation)
    if given:
        raise ValueError(f"option law_linear_gains replaces {', '.join(given)}: give one law")


def require_linear_gains(config: object, name: str) -> None:
    """A linear local law's gains (``consensus.linear_local_action``): 7 finite values, or 8
    with the weight c of the contact answer."""
    gains = getattr(config, name)
    if not all(isinstance(g, (int, float)) and not isinstance(g, bool) for g in gains):
        raise ValueError(f"option {name} takes numbers, got {gains!r}")
    if len(gains) not in (7, 8):
        raise ValueError(f"option {name} takes 7 gains, or 8 with c, got {len(gains)}")
    if not all(math.isfinite(g) for g in gains):
        raise ValueError(f"option {name} must be finite, got {gains!r}")


def require_positive_or_none(config: object, names: Iterable[str]) -> None:
    for name in names:
        value = getattr(config, name)
        if value is not None and value < 1:
            raise ValueError(f"option {name} must be positive or None, got {value!r}")


# Bound on every float option: far above any sensible value, far below float32's overflow, so
# that an option like 1e300 is refused here rather than turning into inf or NaN mid-run.
FLOAT_OPTION_BOUND = 1e12
_KINDS = {
    "int": (int,),
    "float": (int, float),
    "str": (str,),
    "bool": (bool,),
}


def type_text(annotation: object) -> str:
    """A field's annotation as written: a string under ``from __future__ import annotations``,
    else the type itself (``float``, ``int | None``)."""
    if isinstance(annotation, str):
        return annotation
    return getattr(annotation, "__name__", str(annotation))


def require_field_types(config: object) -> None:
    """Each field of a config dataclass holds its annotated type (``int``, ``float``, ``str``,
    ``bool``, or one of them ``| None``), and each float is finite and within
    ``FLOAT_OPTION_BOUND``: configs also come from JSON files and command lines."""
    for field in dataclasses.fields(config):
        kinds = [kind.strip() for kind in type_text(field.type).split("|")]
        if not set(kinds) <= {*_KINDS, "None"}:
            continue  # nested configs and graphs are checked by their own classes
        value = getattr(config, field.name)
        if value is None and "None" in kinds:
            continue
        allowed = tuple(t for kind in kinds if kind != "None" for t in _KINDS[kind])
        if isinstance(value, bool) != (bool in allowed) or not isinstance(value, allowed):
            raise ValueError(f"option {field.name} must be {' or '.join(kinds)}, got {value!r}")
        if isinstance(value, float) and not abs(value) <= FLOAT_OPTION_BOUND:
            raise ValueError(
                f"option {field.name} must be a finite number of magnitude at most "
                f"{FLOAT_OPTION_BOUND:g}, got {value!r}"
            )


def check_device(name: str) -> None:
    """Refuse a torch device that this machine does not have, before anything is written."""
    import torch

    try:
        device = torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        raise ValueError(f"unknown device {name!r}; use cpu, cuda or cuda:K") from None
    if device.type == "cpu":
        return
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise ValueError(f"device {name!r}: no CUDA GPU is available on this machine")
        if device.index is not None and device.index >= count:
            raise ValueError(f"device {name!r}: this machine has {count} CUDA GPU(s)")
        return
    if device.type == "mps" and torch.backends.mps.is_available():
        return
    raise ValueError(f"device {name!r} is not available on this machine")
