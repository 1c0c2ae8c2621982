"""training/studies.py: what the experiment scripts' long studies share."""

import subprocess
import threading
import time
from pathlib import Path

import pytest

from mad3pg.training import studies


def finished_run(folder: Path) -> Path:
    """A run folder as train leaves it, by hand: two snapshots, four episodes of metrics."""
    (folder / "policies").mkdir(parents=True)
    (folder / "config.json").write_text('{"algo": "mad3pg"}\n')
    (folder / "evaluations.csv").write_text("episode,tracking_reward\n2,-0.5\n")
    for episode, weights in ((1, b"first"), (2, b"early"), (4, b"final")):
        (folder / "policies" / f"episode_{episode:06d}.pt").write_bytes(weights)
    rows = [f"{e},{-e / 10},{e},{e * 1.5}" for e in range(1, 5)]
    (folder / "metrics.csv").write_text(
        "episode,reward_mean,distance_mean,wall_seconds\n" + "\n".join(rows) + "\n"
    )
    (folder / "eval.json").write_text('{"tracking_reward": -0.25}\n')
    return folder


def test_a_record_keeps_the_last_snapshot_the_binned_curve_and_its_extras(tmp_path):
    folder = finished_run(tmp_path / "run")
    (folder / "gains.json").write_text("{}\n")
    record = tmp_path / "records" / "study" / "run"  # its folders made as needed
    studies.write_record(folder, record, curve_rows=2, extra=("gains.json", "absent.json"))
    studies.write_record(folder, record, curve_rows=2, extra=("gains.json",))  # written again
    assert sorted(p.name for p in record.iterdir()) == [
        "actor.pt", "config.json", "curve.csv", "eval.json", "evaluations.csv", "gains.json"
    ]  # fmt: skip
    assert (record / "actor.pt").read_bytes() == b"final"
    # bins of two episodes: means of rewards -0.1, -0.2 and -0.3, -0.4; the last wall time
    assert (record / "curve.csv").read_text().splitlines()[1:] == [
        "2,-0.15,1.5,3.0",
        "4,-0.35,3.5,6.0",
    ]


def test_a_run_without_its_eval_json_leaves_no_eval_json_in_its_record(tmp_path):
    """eval.json is copied last, so a record that has one is whole."""
    folder = finished_run(tmp_path / "run")
    (folder / "eval.json").unlink()
    with pytest.raises(FileNotFoundError):
        studies.write_record(folder, tmp_path / "record", curve_rows=2)
    assert not (tmp_path / "record" / "eval.json").exists()


@pytest.fixture
def commands(monkeypatch):
    """Records the commands train_to_end would run; each 'succeeds' unless told."""
    seen: list[list[str]] = []
    outcome = {"returncode": 0, "stderr": ""}

    def run(command, **kwargs):
        assert kwargs == {"capture_output": True, "text": True}  # stderr comes back as text
        seen.append(command)
        return subprocess.CompletedProcess(command, outcome["returncode"], "", outcome["stderr"])

    monkeypatch.setattr(studies.subprocess, "run", run)
    return seen, outcome


def test_train_to_end_starts_resumes_overwrites_or_leaves_a_run(tmp_path, commands):
    seen, _ = commands
    folder = tmp_path / "run"

    def fresh():
        return ["mad3pg", "train", "--out", str(folder)]

    studies.train_to_end(folder, fresh)  # no folder yet: the fresh command as it is
    folder.mkdir()
    studies.train_to_end(folder, fresh)  # a start that died before its first checkpoint
    (folder / "checkpoint.pt").write_bytes(b"")
    studies.train_to_end(folder, fresh)
    tail = ["--threads", "1", "--no-progress"]
    assert seen == [
        ["mad3pg", "train", "--out", str(folder), *tail],
        ["mad3pg", "train", "--out", str(folder), "--overwrite", *tail],
        [studies.cli(), "train", "--resume", "--out", str(folder), *tail],
    ]
    (folder / "eval.json").write_text("{}")
    studies.train_to_end(folder, lambda: pytest.fail("a finished run is not started again"))
    assert len(seen) == 3


def test_a_failed_train_names_its_run_and_the_end_of_its_stderr(tmp_path, commands):
    _, outcome = commands
    outcome.update(returncode=1, stderr="x" * 5000 + "the real error")
    with pytest.raises(RuntimeError) as error:
        studies.train_to_end(tmp_path / "seed7", lambda: ["mad3pg", "train"])
    assert str(error.value) == "seed7 failed:\n" + "x" * 1986 + "the real error"  # its last 2000


def test_the_cli_is_the_one_installed_beside_this_python():
    assert Path(studies.cli()).is_file() and Path(studies.cli()).name == "mad3pg"


@pytest.mark.parametrize("jobs", [1, 2])
def test_run_all_runs_jobs_at_a_time(jobs):
    """Each run waits until it has company or a short time has passed: with one job no run
    ever has company, with two every run does."""
    lock, running, company = threading.Lock(), [0], []

    def execute(run: int) -> None:
        with lock:
            running[0] += 1
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and running[0] < 2:
            time.sleep(0.01)
        company.append(running[0] >= 2)
        time.sleep(0.5)  # so the other run sees this one before it ends
        with lock:
            running[0] -= 1

    assert studies.run_all([1, 2], execute, jobs=jobs) == []
    assert company == [jobs == 2] * 2


def test_run_all_redraws_after_a_short_run_while_a_long_one_goes_on():
    """The long run, submitted first, ends only once the short one's redraw has happened (or
    after a timeout, when the redraws wait for the runs' submission order)."""
    redrawn = threading.Event()
    seen = []

    def execute(run: str) -> None:
        if run == "long":
            seen.append(redrawn.wait(timeout=5.0))

    studies.run_all(["long", "short"], execute, jobs=2, after_each=redrawn.set)
    assert seen == [True]


def test_run_all_goes_on_past_a_failure_and_redraws_after_each_run(capsys):
    done, redraws = [], []

    def execute(run: int) -> None:
        if run == 2:
            raise RuntimeError(f"run {run} failed")
        done.append(run)

    failed = studies.run_all(
        [1, 2, 3], execute, jobs=1, after_each=lambda: redraws.append(len(done))
    )
    assert failed == ["run 2 failed"] and done == [1, 3]
    assert len(redraws) == 3 and redraws[-1] == 2  # once per run, the last after them all
    assert "run 2 failed" in capsys.readouterr().out  # said as it happens, not only at the end


PARK_OPTIONS = dict(
    episodes=8, num_envs=4, eval_every=4, eval_episodes=4, final_eval_episodes=4,
    batch_size=32, learning_starts=300, update_every=50, checkpoint_every=4, snapshot_every=4,
)  # fmt: skip


def test_a_parked_run_unpacked_elsewhere_resumes_to_the_uninterrupted_result(tmp_path):
    """A run longer than a session: packed on one machine, unpacked into a fresh folder on
    the next, it ends where one run without a stop does."""
    from mad3pg.training import run, train
    from mad3pg.training.config import config_from_options

    config = config_from_options(PARK_OPTIONS)
    whole = run(config, tmp_path / "whole")
    train(config, tmp_path / "part", progress=False, stop_after_episodes=4)
    archive = tmp_path / "parked" / "part.tar.gz"
    assert studies.park(tmp_path / "part", archive) == 4
    assert studies.unpark(archive, tmp_path / "elsewhere")
    assert (tmp_path / "elsewhere" / "policies" / "episode_000004.pt").exists()
    resumed = run(config, tmp_path / "elsewhere")
    assert resumed["episode_rewards"] == whole["episode_rewards"]
    # a folder with a newer state (a checkpoint, or the finished run) is left as it is
    assert not studies.unpark(archive, tmp_path / "elsewhere")
    assert not studies.unpark(archive, tmp_path / "part")


def test_park_refuses_a_finished_run_one_without_a_checkpoint_and_one_in_use(tmp_path):
    from mad3pg.files import FolderLock, RunFileError

    folder = finished_run(tmp_path / "run")
    with pytest.raises(RunFileError, match="finished run"):
        studies.park(folder, tmp_path / "a.tar.gz")
    (folder / "eval.json").unlink()
    with pytest.raises(RunFileError, match="no checkpoint to park"):
        studies.park(folder, tmp_path / "a.tar.gz")
    (folder / "checkpoint.pt").write_bytes(b"")
    with FolderLock(folder), pytest.raises(RunFileError, match="in use by another process"):
        studies.park(folder, tmp_path / "a.tar.gz")
    assert not (tmp_path / "a.tar.gz").exists()


def test_unpark_refuses_an_archive_that_reaches_outside_its_folder(tmp_path):
    import tarfile

    archive = tmp_path / "evil.tar.gz"
    (tmp_path / "payload").write_text("x")
    with tarfile.open(archive, "w:gz") as tar:
        tar.add(tmp_path / "payload", arcname="../escaped")
    with pytest.raises(studies.RunFileError, match="not a run file"):
        studies.unpark(archive, tmp_path / "run")
    assert not (tmp_path / "escaped").exists()
