"""training/studies.py: what the experiment scripts' long studies share."""

import subprocess
from pathlib import Path

import pytest

from mad3pg.training import studies


def finished_run(folder: Path) -> Path:
    """A run folder as train leaves it, by hand: two snapshots, four episodes of metrics."""
    (folder / "policies").mkdir(parents=True)
    (folder / "config.json").write_text('{"algo": "mad3pg"}\n')
    (folder / "evaluations.csv").write_text("episode,tracking_reward\n2,-0.5\n")
    (folder / "policies" / "episode_000002.pt").write_bytes(b"early")
    (folder / "policies" / "episode_000004.pt").write_bytes(b"final")
    rows = [f"{e},{-e / 10},{e},{e * 1.5}" for e in range(1, 5)]
    (folder / "metrics.csv").write_text(
        "episode,reward_mean,distance_mean,wall_seconds\n" + "\n".join(rows) + "\n"
    )
    (folder / "eval.json").write_text('{"tracking_reward": -0.25}\n')
    return folder


def test_a_record_keeps_the_last_snapshot_the_binned_curve_and_its_extras(tmp_path):
    folder = finished_run(tmp_path / "run")
    (folder / "gains.json").write_text("{}\n")
    record = tmp_path / "record"
    studies.write_record(folder, record, curve_rows=2, extra=("gains.json", "absent.json"))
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
    with pytest.raises(RuntimeError, match="^seed7 failed:\nx+the real error$") as error:
        studies.train_to_end(tmp_path / "seed7", lambda: ["mad3pg", "train"])
    assert len(str(error.value)) < 2100  # the end of stderr, not all of it


def test_run_all_goes_on_past_a_failure_and_redraws_after_each_run():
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
