"""Threads on a shared machine (mad3pg.threads): the OpenMP setting made at import, the
governor that lowers torch's threads while other processes hold the cores, and the warning.
A run's speed beside a busy loop is measured, not asserted: benchmarks/contention.py and
benchmarks/results/contention.md."""

import csv
import json
import os
import subprocess
import sys
import time

import pytest
import torch

from mad3pg import threads
from mad3pg.training import train
from mad3pg.training.config import config_from_options


def _python(code: str, **env: str) -> str:
    clean = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    done = subprocess.run([sys.executable, "-c", code], env={**clean, **env}, text=True,
                          capture_output=True, check=True)  # fmt: skip
    return done.stdout.strip()


REPORT = (
    "import os, mad3pg.threads as t; print(os.environ.get('GOMP_SPINCOUNT'), t.spin_wait_bounded())"
)


def test_importing_mad3pg_first_bounds_openmp_spin_waiting():
    assert _python("import mad3pg; " + REPORT) == "10000 True"


def test_a_users_wait_policy_is_kept_and_torch_first_is_told_apart():
    assert _python("import mad3pg; " + REPORT, OMP_WAIT_POLICY="ACTIVE") == "None False"
    assert _python("import mad3pg; " + REPORT, OMP_WAIT_POLICY="passive") == "None True"
    assert _python("import mad3pg; " + REPORT, GOMP_SPINCOUNT="5000") == "5000 True"
    # torch loaded first: its OpenMP has read its settings already, so nothing is set
    assert _python("import torch, mad3pg; " + REPORT) == "None False"


def test_usable_cores_follow_the_affinity_mask():
    assert 1 <= threads.usable_cores() <= len(os.sched_getaffinity(0))


class BusyLoops:
    def __init__(self, count: int) -> None:
        self.count = count

    def __enter__(self):
        code = "while True: pass"
        self.loops = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(self.count)]
        time.sleep(0.5)
        return self

    def __exit__(self, *exc):
        for loop in self.loops:
            loop.kill()
            loop.wait()


@pytest.mark.slow
def test_the_core_reading_sees_another_process_busy():
    use = threads.CoreUse()
    with BusyLoops(1):
        use.others()  # start the window with the loop running
        time.sleep(0.5)
        busy = use.others()
    assert busy is not None and busy >= 0.6  # a busy loop holds most of a core


@pytest.mark.slow
def test_the_governor_lowers_the_threads_under_load_and_restores_them(monkeypatch):
    if threads.usable_cores() < 2:
        pytest.skip("needs two usable cores")
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        governor = threads.ThreadGovernor()
        with BusyLoops(threads.usable_cores()):
            governor.use.others()
            time.sleep(0.5)
            assert governor.adjust() == 1  # real load: every usable core held by a loop
        # the load gone (a reading of no other use), the threads come back, never above 2
        monkeypatch.setattr(governor.use, "others", lambda: 0.0)
        assert governor.adjust() == 2
        monkeypatch.setattr(governor.use, "others", lambda: 0.7)  # most of one core
        assert governor.adjust() == 1
    finally:
        torch.set_num_threads(before)


@pytest.mark.slow
def test_the_warning_names_the_setting_that_collapses(monkeypatch):
    if threads.usable_cores() < 2:
        pytest.skip("needs two usable cores")
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        monkeypatch.setitem(threads._state, "bounded", False)
        with BusyLoops(threads.usable_cores()):
            warning = threads.contention_warning()
        assert warning is not None and "GOMP_SPINCOUNT" in warning and "--threads 1" in warning
        monkeypatch.setitem(threads._state, "bounded", True)
        assert threads.contention_warning() is None  # bounded spin-waiting does not collapse
    finally:
        torch.set_num_threads(before)


def test_the_thread_count_leaves_a_run_unchanged(tmp_path):
    """The governor may change threads between rounds; on one machine that changes nothing."""
    options = {"episodes": 40, "num_envs": 10, "batch_size": 64, "learning_starts": 500,
               "update_every": 50, "eval_every": 0, "final_eval_episodes": 20}  # fmt: skip
    before, runs = torch.get_num_threads(), []
    try:
        for count in (1, 2):
            torch.set_num_threads(count)
            folder = train(config_from_options(options), tmp_path / str(count), adapt_threads=False)
            result = json.loads((folder / "eval.json").read_text())
            metrics = [row[:-1] for row in csv.reader((folder / "metrics.csv").open())]
            runs.append(((folder / "losses.csv").read_text(), metrics, result["episode_rewards"]))
    finally:
        torch.set_num_threads(before)
    assert runs[0] == runs[1]  # wall_seconds, metrics.csv's last column, left out
