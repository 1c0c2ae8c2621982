"""Live progress: the episodes read from run folders, the time left from finished runs, the
status lines on a fake clock, and a short real grid that logs them."""

import re

import pytest

from mad3pg.training.config import config_from_options
from mad3pg.training.executor import execute_runs
from mad3pg.training.progress import (
    EpisodeCounter,
    Plan,
    Progress,
    RunProgress,
    duration,
    makespan,
)


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _metrics(folder, episodes, cut=False):
    folder.mkdir(parents=True, exist_ok=True)
    rows = "".join(f"{e},{e * 100},0,-0.1\n" for e in range(1, episodes + 1))
    text = "episode,transitions,updates,reward_mean\n" + rows + ("99" if cut else "")
    (folder / "metrics.csv").write_text(text)


def test_the_counter_reads_the_last_complete_row_and_rereads_a_rewritten_file(tmp_path):
    counter = EpisodeCounter(tmp_path / "metrics.csv")
    assert counter.read() is None
    _metrics(tmp_path, 0)
    assert counter.read() == 0
    _metrics(tmp_path, 40, cut=True)
    assert counter.read() == 40  # the cut row "99" is not counted
    with open(tmp_path / "metrics.csv", "a") as file:
        file.write("9,4100,0,-0.1\n41,4100,0,-0.1\n")  # the cut row completed, then one more
    assert counter.read() == 41
    _metrics(tmp_path, 10)  # a resume trims it back to its checkpoint
    assert counter.read() == 10


def test_makespan_fills_the_first_free_worker():
    assert makespan([10.0], [5.0, 5.0], workers=2) == 10.0  # both on the free worker
    assert makespan([10.0], [5.0, 5.0, 5.0], workers=2) == 15.0
    assert makespan([], [4.0, 4.0, 4.0], workers=2) == 8.0
    assert makespan([], [], workers=2) == 0.0
    assert duration(45) == "45 s" and duration(600) == "10 min" and duration(5400) == "1.5 h"


def test_status_lines_carry_the_episodes_the_runs_left_and_the_time_left(tmp_path):
    clock, lines = Clock(), []
    plans = [Plan(tmp_path / name, 1000, cost) for name, cost in
             (("a", 3000.0), ("b", 3000.0), ("c", 1000.0), ("d", 1000.0))]  # fmt: skip
    progress = Progress(4, 2, lines.append, plans, every=20, bar=False, clock=clock)
    progress.poll()
    assert lines == []  # nothing has started
    _metrics(tmp_path / "a", 100)
    _metrics(tmp_path / "b", 0)
    clock.now = 2
    progress.poll()  # a run started: a line at once
    assert lines[-1] == (
        "progress: 0 of 4 runs done, 2 running, 2 queued, 0 failed; a 100/1000 ep, "
        "b 0/1000 ep; elapsed 2 s; time left: no run finished yet"
    )
    clock.now = 10
    progress.poll()
    assert len(lines) == 1  # no news, and less than 20 s since the last line
    clock.now = 22
    progress.poll()
    assert len(lines) == 2  # 20 s passed
    clock.now = 300
    progress.report("a", {"tracking_reward": -0.01, "seconds": 300.0, "wall_seconds": 290.0})
    assert lines[-1].startswith("[1 done, 2 running, 0 failed of 4] a: tracking reward -0.0100")
    assert "about" in lines[-1] and "(from 1 finished run; no spread yet)" in lines[-1]
    _metrics(tmp_path / "b", 500)
    _metrics(tmp_path / "c", 0)
    clock.now = 301
    progress.poll()
    # 0.1 s per unit of cost: b needs 150 s more; c (100 s) starts now, d (100 s) after it
    assert lines[-1].endswith("b 500/1000 ep, c 0/1000 ep; elapsed 5 min; about 3 min left "
                              "(from 1 finished run; no spread yet)")  # fmt: skip
    progress.report("c", {"tracking_reward": -0.02, "seconds": 200.0})  # 0.2 s per unit
    spread = re.search(r"about (\d+) min left \(±(\d+) min, from 2 finished runs\)", lines[-1])
    assert spread, lines[-1]


def test_a_run_prints_plain_lines_when_not_on_a_terminal():
    clock, lines = Clock(), []
    bar = RunProgress(1000, 0, "mad3pg paper-n3", None, every=20, clock=clock, log=lines.append)
    with bar:
        for episode in range(50, 1001, 50):
            clock.now += 2
            bar.update(episode, reward="-0.1000", updates=0)
    assert bar.plain  # pytest's stderr is no terminal
    assert lines[0] == (
        "mad3pg paper-n3: episode 500/1000, reward -0.1000, updates 0; elapsed 20 s, "
        "about 20 s left"
    )
    assert len(lines) == 2 and lines[-1].startswith("mad3pg paper-n3: episode 1000/1000")
    silent, quiet = RunProgress(10, 0, "x", False, log=lines.append), len(lines)
    silent.update(10)
    assert len(lines) == quiet


def test_a_search_counts_its_own_units_and_no_empty_postfix():
    clock, lines = Clock(), []
    bar = RunProgress(6, 0, "tune-law grid-4x5", None, every=20, clock=clock, log=lines.append,
                      unit="law", noun="law")  # fmt: skip
    with bar:
        clock.now += 30
        bar.update(3)
    assert lines == ["tune-law grid-4x5: law 3/6; elapsed 30 s, about 30 s left"]


@pytest.mark.slow  # two short runs in worker processes, about 20 s (mostly their start)
def test_a_grid_logs_each_running_runs_episodes_while_it_runs(tmp_path):
    options = {"algo": "ppo", "episodes": 100, "num_envs": 10, "eval_every": 0,
               "eval_episodes": 10, "final_eval_episodes": 10}  # fmt: skip
    runs = {tmp_path / f"s{seed}": config_from_options({**options, "seed": seed})
            for seed in (0, 1)}  # fmt: skip
    lines = []
    execute_runs(runs, jobs=2, keep_checkpoints=True, log=lines.append, progress_every=0.5)
    status = [line for line in lines if line.startswith("progress: ")]
    assert status, lines
    assert any(re.search(r"s[01] \d+/100 ep", line) for line in status), status
    assert lines[-1].startswith("[2 done, 0 running, 0 failed of 2]")
