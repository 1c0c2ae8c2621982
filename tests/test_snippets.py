"""Every fenced code block of the README and the docs runs as pasted: ``bash`` blocks with
``bash -e``, ``python`` blocks with this Python, each in a fresh folder that sees the clone's
``examples/`` and ``results/`` (as a reader at the repository root does), with the ``mad3pg``
command of this checkout on the PATH.

A block that must not run here carries ``<!-- no-run: why -->`` on the line before it (it
installs, starts a cluster, needs a package that is no dependency, or is the ``make`` job
itself); one that takes more than a few seconds carries ``<!-- slow: how long -->`` and runs
with ``make snippets`` (``MAD3PG_ALL_SNIPPETS=1``), not in ``make test``. Blocks
in other languages (``text``, ``yaml``, ``diff``) are not code to run; every block names its
language, so a snippet cannot hide from this test."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
RUNNERS = {"bash": ["bash", "-e"], "python": [sys.executable]}
MARKER = re.compile(r"<!--\s*(no-run|slow):\s*(.+?)\s*-->")
FENCE = re.compile(r"^```(\S*)\s*$")


@dataclass(frozen=True)
class Snippet:
    page: Path
    line: int
    language: str
    code: str
    marker: tuple[str, str] | None  # (no-run | slow, why)

    @property
    def name(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def snippets(page: Path) -> list[Snippet]:
    """The page's fenced blocks, each with the marker on the last non-blank line before it."""
    found, lines = [], page.read_text().splitlines()
    k = 0
    while k < len(lines):
        opening = FENCE.match(lines[k])
        if not opening:
            k += 1
            continue
        end = next(j for j in range(k + 1, len(lines)) if lines[j].startswith("```"))
        before = next((line for line in reversed(lines[:k]) if line.strip()), "")
        marker = MARKER.search(before)
        code = "\n".join(lines[k + 1 : end]) + "\n"
        found.append(Snippet(page, k + 1, opening.group(1), code,
                             marker.groups() if marker else None))  # fmt: skip
        k = end + 1
    return found


ALL = [snippet for page in PAGES for snippet in snippets(page)]


def _params() -> list:
    return list(_each_param())


def _each_param():
    for snippet in ALL:
        if snippet.language not in RUNNERS:
            continue
        marks = []
        if snippet.marker and snippet.marker[0] == "no-run":
            marks.append(pytest.mark.skip(reason=f"no-run: {snippet.marker[1]}"))
        elif snippet.marker and snippet.marker[0] == "slow":
            # the long examples (7 s to a minute each, about 6 min in all) run with
            # `make snippets`; `make test` keeps to its few minutes
            marks.append(pytest.mark.slow)
            if not os.environ.get("MAD3PG_ALL_SNIPPETS"):
                why = f"long ({snippet.marker[1]}): make snippets runs it"
                marks.append(pytest.mark.skip(reason=why))
        yield pytest.param(snippet, id=snippet.name, marks=marks)


@pytest.mark.parametrize("snippet", _params())
def test_snippet_runs_as_pasted(snippet: Snippet, tmp_path: Path) -> None:
    for shared in ("examples", "results"):  # read by the snippets, as from the clone's root
        (tmp_path / shared).symlink_to(ROOT / shared)
    env = {
        **os.environ,
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
        "PYTHONPATH": os.pathsep.join(
            filter(None, [str(ROOT / "src"), os.environ.get("PYTHONPATH")])
        ),  # fmt: skip
        "OMP_NUM_THREADS": "1",  # one thread per test, as tests/conftest.py sets in-process
        "MPLBACKEND": "Agg",
    }
    done = subprocess.run(
        [*RUNNERS[snippet.language]], input=snippet.code, cwd=tmp_path, env=env,
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert done.returncode == 0, (
        f"{snippet.name} ({snippet.language}) failed:\n{snippet.code}\n"
        f"stdout:\n{done.stdout[-3000:]}\nstderr:\n{done.stderr[-3000:]}"
    )


def test_every_block_names_its_language_and_every_marker_says_why():
    untagged = [s.name for s in ALL if not s.language]
    assert not untagged, f"name the language of these blocks (text if not code): {untagged}"
    for page in PAGES:
        for line in page.read_text().splitlines():
            if "<!--" in line and ("no-run" in line or "slow" in line):
                assert MARKER.search(line), f"{page.name}: a marker without its reason: {line}"


def test_the_skip_list_stays_short():
    skipped = [s.name for s in ALL if s.marker and s.marker[0] == "no-run"]
    assert len(skipped) <= 12, skipped
