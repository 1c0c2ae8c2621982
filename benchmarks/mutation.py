"""Summarise a mutmut run (``make mutation``) into benchmarks/results/mutation.md.

    python benchmarks/mutation.py [--mutants mutants] [--out benchmarks/results/mutation.md]
                                  [--wall-seconds S] [--notes FILE]

mutmut (``[tool.mutmut]`` in pyproject.toml) keeps each mutant's status under ``mutants/``.
This reads them as ``mutmut results --all true`` prints them, tabulates them per module and
lists every survivor with its diff (``mutmut show``); ``--notes`` is a Markdown file of what
was concluded about the survivors, appended as it is.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).parents[1]
OUT = ROOT / "benchmarks" / "results" / "mutation.md"
COLUMNS = ("killed", "timeout", "survived", "no tests", "not checked")


def statuses(mutants: Path) -> dict[str, dict[str, str]]:
    """module (relative to src/) -> {mutant name: status}, as ``mutmut results`` names them."""
    command = [sys.executable, "-m", "mutmut", "results", "--all", "true"]
    done = subprocess.run(command, cwd=mutants.parent, capture_output=True, text=True, check=True)
    found: dict[str, dict[str, str]] = {}
    for line in done.stdout.splitlines():
        name, _, status = line.strip().rpartition(": ")
        module = name.rsplit(".", 1)[0].replace(".", "/") + ".py"
        found.setdefault(module, {})[name] = status
    return dict(sorted(found.items()))


def table(found: dict[str, dict[str, str]]) -> tuple[str, Counter]:
    lines = ["| module | mutants | " + " | ".join(COLUMNS) + " | survived ÷ checked |",
             "| --- " * (len(COLUMNS) + 3) + "|"]  # fmt: skip
    total: Counter = Counter()
    for module, by_name in found.items():
        counts = Counter(by_name.values())
        total.update(counts)
        lines.append(_row(f"`{module}`", len(by_name), counts))
    lines.append(_row("**all**", sum(map(len, found.values())), total))
    return "\n".join(lines), total


def _row(label: str, size: int, counts: Counter) -> str:
    checked = size - counts["not checked"]
    share = f"{(counts['survived'] + counts['no tests']) / checked:.1%}" if checked else "-"
    return f"| {label} | {size} | " + " | ".join(str(counts[c]) for c in COLUMNS) + f" | {share} |"


def survivor_diffs(found: dict[str, dict[str, str]], mutants: Path) -> list[str]:
    lines = []
    for module, by_name in found.items():
        names = [name for name, status in by_name.items() if status in ("survived", "no tests")]
        if not names:
            continue
        lines.append(f"\n### `{module}` ({len(names)})\n")
        for name in names:
            command = [sys.executable, "-m", "mutmut", "show", name]
            done = subprocess.run(command, cwd=mutants.parent, capture_output=True, text=True)
            diff = [line for line in done.stdout.splitlines()
                    if line[:1] in "+-" and line[:3] not in ("+++", "---")]  # fmt: skip
            lines.append(f"- `{name}` ({by_name[name]}): `{' / '.join(d.strip() for d in diff)}`")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--mutants", type=Path, default=ROOT / "mutants")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--wall-seconds", type=float, default=None, help="the run's wall time")
    parser.add_argument("--notes", type=Path, default=None, help="what the survivors are")
    args = parser.parse_args()
    found = statuses(args.mutants)
    text, total = table(found)
    wall = "" if args.wall_seconds is None else f" It took {args.wall_seconds / 60:.0f} minutes."
    parts = [
        "# Mutation testing\n",
        "`make mutation`: mutmut 3 over the modules of `[tool.mutmut]` in `pyproject.toml`, "
        "each mutant tested by the fast tests of `pytest_add_cli_args_test_selection` that "
        "reach its function. A survivor is a change no test notices; 'no tests': no "
        f"test reaches the function.{wall}\n",
        text,
        "\nSurvivors' share counts 'no tests' with the survivors.",
    ]
    if args.notes is not None:
        parts += ["\n## What the survivors are\n", args.notes.read_text().strip()]
    parts += ["\n## Every survivor\n", *survivor_diffs(found, args.mutants)]
    args.out.write_text("\n".join(parts) + "\n")
    print(text)


if __name__ == "__main__":
    main()
