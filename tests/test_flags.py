"""Flags from config dataclasses: every annotation a config may hold gets a parser."""

import argparse
from dataclasses import dataclass
from typing import Literal

import pytest

from mad3pg.flags import add_dataclass_flags, add_shared_flags, value_parser


@dataclass(frozen=True)
class Every:
    """One field of each kind (no ``from __future__ import annotations`` here: real types)."""

    name: str | None = None
    """A name, or none."""
    count: int | None = None
    """A count, or none."""
    rate: float | None = None
    """A rate, or none."""
    flag: bool = False
    """A switch."""
    maybe: bool | None = None
    """A switch, or none (automatic)."""
    sizes: tuple[int, ...] = (64, 64)
    """Layer widths."""
    mode: Literal["fast", "slow"] = "fast"
    """A choice."""
    steps: int = 1
    """An integer."""
    scale: float = 1.0
    """A number."""


def _parser(cls=Every) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="test")
    add_dataclass_flags(parser, cls)
    return parser


def test_every_annotation_parses_a_value():
    argv = ["--name", "ring", "--count", "3", "--rate", "0.5", "--flag", "--maybe", "false",
            "--sizes", "32,16", "--mode", "slow", "--steps", "7", "--scale", "2.5"]  # fmt: skip
    assert vars(_parser().parse_args(argv)) == {
        "name": "ring", "count": 3, "rate": 0.5, "flag": True, "maybe": False,
        "sizes": (32, 16), "mode": "slow", "steps": 7, "scale": 2.5,
    }  # fmt: skip
    none = ["--name", "none", "--count", "None", "--rate", "null", "--no-flag", "--maybe", "auto"]
    assert vars(_parser().parse_args(none)) == {
        "name": None,
        "count": None,
        "rate": None,
        "flag": False,
        "maybe": None,
    }


def test_flags_are_absent_unless_given_and_bad_values_are_refused(capsys):
    assert vars(_parser().parse_args([])) == {}
    for argv in (["--count", "many"], ["--mode", "medium"], ["--sizes", "1,x"]):
        with pytest.raises(SystemExit):
            _parser().parse_args(argv)
        assert f"argument {argv[0]}" in capsys.readouterr().err


def test_help_shows_docstrings_and_defaults():
    text = " ".join(_parser().format_help().split())
    assert "--sizes SIZES Layer widths. (default: (64, 64))" in text
    assert "--flag, --no-flag A switch. (default: False)" in text


def test_shared_flags_name_their_owners_and_defaults():
    @dataclass(frozen=True)
    class Other:
        steps: int = 5
        """An integer."""

    parser = argparse.ArgumentParser(prog="test")
    add_shared_flags(parser, {"every": Every, "other": Other})
    assert "(default: every: 1; other: 5)" in " ".join(parser.format_help().split())


def test_an_annotation_without_a_parser_is_named():
    with pytest.raises(TypeError, match="no command-line parser for the annotation"):
        value_parser(dict[str, int])
