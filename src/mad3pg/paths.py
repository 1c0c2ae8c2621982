"""Where the repository is, and paths shown relative to it: the committed records (a
reproduction's ``reproduction.json`` and report) name folders as a reader of the clone finds
them, not as they lay on the machine that ran them."""

from __future__ import annotations

from pathlib import Path


def repository_root() -> Path | None:
    """The clone this package runs from (``src/mad3pg`` beside ``pyproject.toml``); None for
    an installed copy, which has no repository around it."""
    root = Path(__file__).resolve().parents[2]
    if (root / "pyproject.toml").exists() and (root / "src" / "mad3pg").is_dir():
        return root
    return None


def repository_relative(path: str | Path) -> str | None:
    """``path`` relative to the repository (``.`` for its root), or None outside it."""
    root = repository_root()
    if root is None:
        return None
    try:
        return Path(path).resolve().relative_to(root).as_posix() or "."
    except ValueError:
        return None


def shown_path(path: str | Path) -> str:
    """``path`` relative to the repository when it lies inside it, else as given (a relative
    path stays relative to the cwd it was typed in)."""
    return repository_relative(path) or str(path)


def with_option_value(command: str, option: str, value: str) -> str:
    """``command`` (words joined by spaces, as ``mad3pg.cli`` records it) with the value of
    ``option`` (``--out VALUE`` or ``--out=VALUE``) replaced by ``value``."""
    words = command.split(" ")
    for k, word in enumerate(words):
        if word == option and k + 1 < len(words):
            words[k + 1] = value
        elif word.startswith(option + "="):
            words[k] = f"{option}={value}"
    return " ".join(words)
