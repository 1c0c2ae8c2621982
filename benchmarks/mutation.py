"""Summarise a mutmut run (``make mutation``) into benchmarks/results/mutation.md.

    python benchmarks/mutation.py [--mutants mutants] [--out benchmarks/results/mutation.md]
                                  [--wall-seconds S] [--notes FILE]

mutmut (``[tool.mutmut]`` in pyproject.toml) writes one ``*.py.meta`` file per mutated module
under ``mutants/``, each mapping a mutant's name to the exit code of its tests (mutmut's own
codes: 1 killed, 0 survived, 33 no test reaches it, 36 timeout, None not yet checked). This
tabulates them per module and lists every survivor with its diff (``mutmut show``); ``--notes``
is a Markdown file of what was concluded about the survivors, appended as it is.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).parents[1]
OUT = ROOT / "benchmarks" / "results" / "mutation.md"
STATUS = {1: "killed", 3: "killed", 0: "survived", 5: "no tests", 33: "no tests", 34: "skipped",
          36: "timeout", 24: "timeout", -24: "timeout", 152: "timeout", 255: "timeout",
          -9: "killed", -11: "killed", None: "not checked"}  # fmt: skip
COLUMNS = ("killed", "timeout", "survived", "no tests", "not checked")


def statuses(mutants: Path) -> dict[str, dict[str, str]]:
    """module (relative to src/) -> {mutant name: status}."""
    found = {}
    for meta in sorted((mutants / "src").rglob("*.py.meta")):
        codes = json.loads(meta.read_text())["exit_code_by_key"]
        module = str(meta.relative_to(mutants / "src")).removesuffix(".meta")
        found[module] = {name: STATUS.get(code, "suspicious") for name, code in codes.items()}
    return found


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
