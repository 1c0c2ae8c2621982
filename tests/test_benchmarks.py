"""The benchmark scripts still run (a smoke run; speed itself is never asserted)."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[1]


def test_env_throughput_quick_run_writes_its_table(tmp_path):
    out = tmp_path / "table.md"
    subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "env_throughput.py"),
            "--quick",
            "--sizes",
            "1",
            "8",
            "--out",
            str(out),
        ],
        check=True,
        capture_output=True,
    )
    table = out.read_text()
    assert "| 3 | 8 |" in table and "| 5 | 1 |" in table
