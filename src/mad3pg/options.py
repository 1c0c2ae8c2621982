"""Checks shared by the config dataclasses; each error names the option and the value refused."""

from __future__ import annotations

from collections.abc import Iterable


def require_choice(config: object, name: str, choices: Iterable[str]) -> None:
    choices = tuple(choices)
    value = getattr(config, name)
    if value not in choices:
        raise ValueError(f"option {name} must be one of {', '.join(choices)}; got {value!r}")


def require_integers(config: object, names: Iterable[str], minimum: int = 1) -> None:
    """Each option an int (not a bool) ≥ minimum: 1 for positive, 0 for non-negative."""
    kind = "positive" if minimum == 1 else "non-negative"
    for name in names:
        value = getattr(config, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise ValueError(f"option {name} must be a {kind} integer, got {value!r}")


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


def require_positive_or_none(config: object, names: Iterable[str]) -> None:
    for name in names:
        value = getattr(config, name)
        if value is not None and value < 1:
            raise ValueError(f"option {name} must be positive or None, got {value!r}")
