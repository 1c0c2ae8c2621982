"""Command-line flags made from config dataclasses: one ``--flag`` per field, the docstring
under the field as its help, its annotation as its parser.

A flag is absent from the parsed namespace unless given (``argparse.SUPPRESS``), so a command
applies only what the user chose and the config keeps its own defaults, which may depend on
other options (an algorithm's learner defaults, its action mode).

Why not tyro or jsonargparse (both tried on ``train``'s configs): jsonargparse fills in every
default, so ``--algo ppo`` silently ran with the DDPG family's γ, and it names flags
``--lr_actor``; tyro cannot tell an explicit ``--max-speed None`` from an absent flag, reads
field docstrings through a private module, and has no ``--config FILE``. This generator is
about 80 lines longer than either and keeps every flag's name and meaning.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import types
import typing
from collections.abc import Callable, Iterable, Mapping

_NONE_WORDS = ("none", "null")
_BOOL_WORDS = {"true": True, "on": True, "false": False, "off": False, "none": None, "auto": None}


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass, inherited fields' included."""
    docs: dict[str, str] = {}
    for base in reversed([c for c in cls.__mro__ if dataclasses.is_dataclass(c)]):
        try:
            source = textwrap.dedent(inspect.getsource(base))
        except (OSError, TypeError):  # made at run time: no source, no docstrings
            continue
        body = ast.parse(source).body[0].body
        for node, following in zip(body, body[1:]):
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                text = getattr(following, "value", None)
                if isinstance(following, ast.Expr) and isinstance(text, ast.Constant):
                    docs[node.target.id] = " ".join(str(text.value).split())
    return docs


def _optional(parse: Callable[[str], object]) -> Callable[[str], object]:
    def parse_or_none(text: str) -> object:
        return None if text.lower() in _NONE_WORDS else parse(text)

    parse_or_none.__name__ = getattr(parse, "__name__", "value")  # argparse names it in errors
    return parse_or_none


def _bool_or_none(text: str) -> bool | None:
    if text.lower() not in _BOOL_WORDS:
        raise argparse.ArgumentTypeError(f"expected true, false or none, got {text!r}")
    return _BOOL_WORDS[text.lower()]


def _literal(values: tuple) -> Callable[[str], object]:
    by_text = {str(value): value for value in values}

    def parse(text: str) -> object:
        if text not in by_text:
            raise argparse.ArgumentTypeError(f"expected one of {', '.join(by_text)}, got {text!r}")
        return by_text[text]

    return parse


def _tuple_of(parse: Callable[[str], object]) -> Callable[[str], tuple]:
    def parse_all(text: str) -> tuple:
        return tuple(parse(part.strip()) for part in text.split(",") if part.strip())

    parse_all.__name__ = f"comma-separated {getattr(parse, '__name__', 'value')}s"
    return parse_all


def value_parser(hint: object) -> Callable[[str], object]:
    """The function turning a flag's text into a value of the annotated type: ``int``,
    ``float``, ``str``, ``bool | None``, ``X | None`` (``none``), ``Literal[...]``,
    ``tuple[X, ...]`` (comma-separated), or a union with ``str`` (a name the config
    resolves, as ``str | Topology``)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint in (int, float, str):
        return hint
    if origin is typing.Literal:
        return _literal(args)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return _tuple_of(value_parser(args[0]))
    if origin in (typing.Union, types.UnionType):
        rest = tuple(arg for arg in args if arg is not type(None))
        if rest == (bool,):
            return _bool_or_none
        parse = str if str in rest else value_parser(rest[0]) if len(rest) == 1 else None
        if parse is not None:
            return _optional(parse) if len(rest) < len(args) else parse
    raise TypeError(f"no command-line parser for the annotation {hint!r}")


def add_flag(group, name: str, hint: object, help_text: str) -> None:
    """``--name`` (dashes for underscores), absent unless given; a plain ``bool`` is a
    ``--name/--no-name`` pair."""
    flag = "--" + name.replace("_", "-")
    help_text = help_text.replace("``", "").replace("%", "%%")
    if hint is bool:
        group.add_argument(flag, action=argparse.BooleanOptionalAction,
                           default=argparse.SUPPRESS, help=help_text)  # fmt: skip
        return
    group.add_argument(flag, type=value_parser(hint), default=argparse.SUPPRESS,
                       help=help_text, metavar=name.upper())  # fmt: skip


def add_dataclass_flags(
    group, cls: type, skip: Iterable[str] = (), only: Iterable[str] | None = None
) -> None:
    """A flag per field of ``cls``, with its docstring and default as help."""
    hints, docs = typing.get_type_hints(cls), field_docs(cls)
    for field in dataclasses.fields(cls):
        if field.name in skip or (only is not None and field.name not in only):
            continue
        doc = docs.get(field.name, "")
        add_flag(group, field.name, hints[field.name], f"{doc} (default: {field.default})")


def add_shared_flags(group, owners: Mapping[str, type]) -> None:
    """A flag per field of any of the ``owners``' dataclasses (owner name -> class); the help
    names the owners that take it and their defaults. A name means the same thing wherever
    it appears, so the first owner's type and docstring serve all."""
    seen: dict[str, tuple[object, str, dict[str, list[str]]]] = {}
    for owner, cls in owners.items():
        hints, docs = typing.get_type_hints(cls), field_docs(cls)
        for field in dataclasses.fields(cls):
            hint, doc, defaults = seen.setdefault(
                field.name, (hints[field.name], docs.get(field.name, ""), {})
            )
            defaults.setdefault(repr(field.default), []).append(owner)
    for name, (hint, doc, defaults) in seen.items():
        text = "; ".join(f"{'/'.join(names)}: {value}" for value, names in defaults.items())
        add_flag(group, name, hint, f"{doc} (default: {text})")
