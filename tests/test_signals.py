"""A grid stopped by SIGTERM (a scheduler's stop, kill) or Ctrl-C stops its worker processes
with it, says so, and keeps its record; a rerun resumes it."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    found.append(int(entry.name))
            except (OSError, IndexError, ValueError):
                pass
    return found


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_a_stopped_grid_stops_its_workers_and_keeps_its_record(tmp_path):
    """SIGTERM is turned into the KeyboardInterrupt that Ctrl-C (SIGINT) raises: one path."""
    stop = signal.SIGTERM
    out = tmp_path / "grid"
    command = [sys.executable, "-m", "mad3pg.cli", "reproduce", "table3", "--preset", "tiny",
               "--episodes", "400", "--num-envs", "10", "--jobs", "2",
               "--out", str(out)]  # fmt: skip
    driver = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and len(list(out.glob("runs/*/metrics.csv"))) < 2:
        time.sleep(0.2)  # both workers are training
    workers = _children(driver.pid)
    assert len(workers) >= 2
    driver.send_signal(stop)
    assert driver.wait(timeout=30) == 130
    assert "stopped; run it again to resume" in driver.stderr.read()
    deadline = time.time() + 15
    while time.time() < deadline and any(Path(f"/proc/{w}").exists() for w in workers):
        time.sleep(0.2)
    assert not [w for w in workers if Path(f"/proc/{w}").exists()], "a worker outlived its grid"
    (record,) = json.loads((out / "reproduction.json").read_text())["invocations"]
    assert record["status"] == "stopped"
