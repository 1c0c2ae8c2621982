"""``mad3pg robustness``: trained policies over a grid of communication faults, against the
runs' own evaluations."""

import csv
import json

import pytest
from script_loader import load_script

from mad3pg.cli import main
from mad3pg.robustness import markdown_table, settings
from mad3pg.training import evaluate_run, train
from mad3pg.training.config import config_from_options

TINY = {"topology": "paper-n5-a2", "episodes": 8, "num_envs": 4, "eval_every": 8,
        "eval_episodes": 4, "final_eval_episodes": 12}  # fmt: skip


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    static = train(config_from_options({**TINY, "algo": "ppo"}), root / "ppo", progress=False)
    faulty = train(config_from_options({**TINY, "algo": "ppo", "link_failure": 0.2}),
                   root / "ppo-p02", progress=False)  # fmt: skip
    law = train(config_from_options({**TINY, "algo": "consensus"}), root / "law", progress=False)
    return static, faulty, law


def test_the_grid_is_written_and_p0_is_each_runs_own_evaluation(runs, tmp_path, capsys):
    out = tmp_path / "rob"
    args = ["robustness", *map(str, runs), "--link-failure", "0,0.5", "--comm-range", "0.3",
            "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    with open(out / "robustness.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 3 * 3
    assert {r["method"] for r in rows} == {"ppo", "ppo (trained p = 0.2)", "consensus"}
    static, _, law = runs
    for run in (static, law):  # p = 0 on a static-trained run is its static evaluation
        own = json.loads((run / "eval.json").read_text())["tracking_reward"]
        row = next(r for r in rows if r["run"] == run.name and r["setting"] == "p = 0")
        assert float(row["tracking_reward"]) == pytest.approx(own, rel=1e-6)
    for ext in ("md", "png", "json"):
        assert (out / f"robustness.{ext}").stat().st_size > 0
    table = (out / "robustness.md").read_text()
    assert "| ppo (trained p = 0.2) | 1 |" in table and "range 0.3" in table

    # an earlier result is kept unless --overwrite, and refused before any evaluation
    before = (out / "robustness.csv").read_text()
    assert main(args) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    assert (out / "robustness.csv").read_text() == before
    assert main([*args, "--overwrite"]) == 0


def test_the_faults_change_the_evaluation_of_a_policy_trained_without_them(runs, tmp_path):
    static = runs[0]
    out = tmp_path / "rob"
    assert main(["robustness", str(static), "--link-failure", "0,1", "--out", str(out)]) == 0
    rows = json.loads((out / "robustness.json").read_text())
    perfect, cut = (r["tracking_reward"] for r in rows)
    assert perfect != cut  # with every link down the policy sees neither neighbour nor target
    evaluated, _ = evaluate_run(static, out=tmp_path / "cut.json",
                                communication={"link_failure": 1.0})  # fmt: skip
    assert evaluated["tracking_reward"] == pytest.approx(cut, rel=1e-6)


def test_the_failure_scope_reaches_the_evaluations(runs, tmp_path):
    # --failure-scope episode: each copy's links fail once per episode, as in
    # ``mad3pg evaluate --failure-scope episode``, which draws differently from per step
    static = runs[0]
    out = tmp_path / "rob"
    args = ["robustness", str(static), "--link-failure", "0.5", "--failure-scope", "episode",
            "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    (row,) = json.loads((out / "robustness.json").read_text())
    scoped = {}
    for scope in ("episode", "step"):
        scoped[scope], _ = evaluate_run(static, out=tmp_path / f"{scope}.json",
                                        communication={"link_failure": 0.5,
                                                       "failure_scope": scope})  # fmt: skip
    assert row["tracking_reward"] == pytest.approx(scoped["episode"]["tracking_reward"], rel=1e-6)
    assert scoped["episode"]["tracking_reward"] != scoped["step"]["tracking_reward"]


@pytest.mark.parametrize(
    "extra, message",
    [
        ([], "give --link-failure and/or --comm-range"),
        (["--link-failure", "0,1.5"], r"must lie in \[0, 1\]"),
        (["--comm-range", "0"], "must be positive"),
    ],
)
def test_bad_grids_are_refused(runs, tmp_path, capsys, extra, message):
    assert main(["robustness", str(runs[0]), "--out", str(tmp_path / "o"), *extra]) == 2
    assert __import__("re").search(message, capsys.readouterr().err)
    assert not (tmp_path / "o").exists()


def test_a_missing_run_is_named(tmp_path, capsys):
    args = ["robustness", str(tmp_path / "nope"), "--link-failure", "0"]
    assert main([*args, "--out", str(tmp_path / "o")]) == 2
    assert "no such run folder or policy file" in capsys.readouterr().err


def test_an_unfinished_run_is_refused_not_read_as_its_last_snapshot(tmp_path, capsys):
    options = {**TINY, "algo": "ppo", "checkpoint_every": 4}
    killed = train(config_from_options(options), tmp_path / "killed", progress=False,
                   stop_after_episodes=4)  # fmt: skip
    args = ["robustness", str(killed), "--link-failure", "0", "--out", str(tmp_path / "o")]
    assert main(args) == 2
    assert "unfinished run(s) (no eval.json)" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_the_study_trains_the_reproductions_cells_with_failures_on():
    from mad3pg.reproduce.grid import RunSpec
    from mad3pg.reproduce.runner import run_config

    study = load_script("experiments/robustness.py")
    runs = study.fault_trained_runs(seeds=1)
    assert sorted(p.name for p in runs) == [
        "paper-n3__private__mad3pg__seed0__p0.2", "paper-n3__private__ppo__seed0__p0.2",
        "paper-n5-a1__private__mad3pg__seed0__p0.2", "paper-n5-a1__private__ppo__seed0__p0.2",
    ]  # fmt: skip
    for run, config in runs.items():
        graph, _, algo, _, _ = run.name.split("__")
        static = run_config(RunSpec(algo, graph, "private", 0), 25_000, None, "cpu")
        assert config.env.link_failure == 0.2
        assert config.to_dict() | {"env": None} == static.to_dict() | {"env": None}


def test_the_table_gives_each_method_its_mean_and_t_interval_over_runs():
    def row(method, seed, reward, distance):
        return {"graph": "g", "method": method, "seed": seed, "setting": "p = 0",
                "tracking_reward": reward, "final_distance_mean": distance}  # fmt: skip

    rows = [row("a", 0, -0.01, 0.2), row("a", 1, -0.03, 0.4), row("b", 0, -0.05, 1.0)]
    table = markdown_table(rows, settings([0.0], []))
    # two runs: mean -0.02, half-width t(0.975, 1) * s / sqrt(2) = 12.7062 * 0.014142 / 1.41421
    assert "| a | 2 | -0.0200 ± 0.1271 (0.300) |" in table
    assert "| b | 1 | -0.0500 (1.000) |" in table  # one run: no interval
