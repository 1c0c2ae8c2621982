"""experiments/scaling.py: the compact records a study resumes from, and its report."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from mad3pg.training.records import binned_curve

ROOT = Path(__file__).parents[1]


@pytest.fixture
def study(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location(
        "scaling_study", ROOT / "experiments" / "scaling.py"
    )
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)  # its dataclass looks itself up there
    spec.loader.exec_module(module)
    monkeypatch.setattr(module, "RECORDS", tmp_path / "records")
    return module


def test_binned_curve_averages_consecutive_episodes_by_hand(study, tmp_path):
    metrics = tmp_path / "metrics.csv"
    rows = ["episode,transitions,updates,reward_mean,reward_agent_0,distance_mean,wall_seconds"]
    rows += [f"{e},{100 * e},0,{-e},{-e},{2 * e},{0.5 * e}" for e in range(1, 8)]
    metrics.write_text("\n".join(rows) + "\n")
    curve = binned_curve(metrics, 3).splitlines()  # 7 episodes -> bins of 3, 3, 1
    assert curve == [
        "episode,reward_mean,distance_mean,wall_seconds",
        "3,-2,4,1.5",
        "6,-5,10,3.0",
        "7,-7,14,3.5",
    ]


def test_a_record_counts_as_done_and_the_report_reads_records_alone(study, tmp_path):
    folder = tmp_path / "run"
    (folder / "policies").mkdir(parents=True)
    (folder / "config.json").write_text("{}")
    (folder / "evaluations.csv").write_text("episode\n")
    (folder / "policies" / "episode_025000.pt").write_bytes(b"weights")
    (folder / "metrics.csv").write_text(
        "episode,transitions,updates,reward_mean,distance_mean,wall_seconds\n1,100,0,-0.5,1,2\n"
    )
    (folder / "eval.json").write_text(json.dumps({"tracking_reward": -0.25, "wall_seconds": 9.0}))
    run = study.Run("tree-10", "ddpg", 0)
    assert study.finished(run) is None
    study.write_record(folder, study.RECORDS / run.name)
    assert study.finished(run)["tracking_reward"] == -0.25
    assert (study.RECORDS / run.name / "actor.pt").read_bytes() == b"weights"
    report = study.report()
    assert "| tree-10 | 10 | ddpg | self | 1/1 | -0.2500 (n=1) | – | – | 0: -0.2500 | 9 |" in report
    for algo, reward in (("consensus", -0.2), ("mpc", -0.1)):  # the yardsticks' records
        (folder / "eval.json").write_text(
            json.dumps({"tracking_reward": reward, "wall_seconds": 1})
        )
        study.write_record(folder, study.RECORDS / study.Run("tree-10", algo, 0).name)
    # −0.25 against the law's −0.2 and the MPC's −0.1: 1.25 times, half a margin below
    assert "| ddpg | self | 1/1 | -0.2500 (n=1) | 1.25 | -0.50 | 0: -0.2500 | 9 |" in study.report()
    assert "tree-10__mad3pg__s0" in report  # still to do
