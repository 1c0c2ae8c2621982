"""The reproduction: the grid, aggregation by hand on made-up run folders, the tiny preset end
to end through the CLI with resume, plot from run folders alone, render of a run."""

import csv
import json
import math
import re
import shutil
import subprocess
import sys

import pytest

from mad3pg.cli import main
from mad3pg.reproduce.aggregate import marl_eval_json, mean_ci, read_runs, table3, table4
from mad3pg.reproduce.figures import FIGURES
from mad3pg.reproduce.grid import PRESETS, RunSpec, grid
from mad3pg.reproduce.report import write_report
from mad3pg.reproduce.runner import run_config
from mad3pg.training import TrainConfig, train
from mad3pg.training.config import config_from_options
from mad3pg.training.executor import run_state
from mad3pg.training.records import trajectory_episodes


def test_grid_counts_and_shared_runs():
    specs = grid(("table3", "table4"), seeds=3)
    # Table 3: 2 reward columns, Table 4: 4 graphs; each cell 5 methods × 3 seeds and the two
    # yardsticks once
    assert len(specs) == (2 + 4) * (5 * 3 + 2)
    assert len({s.name for s in specs}) == len(specs)
    only_posg = grid(("table3",), seeds=2, rewards=("private",))
    assert [s.name for s in only_posg][:2] == [
        "paper-n3__private__mad3pg__seed0",
        "paper-n3__private__maddpg__seed0",
    ]
    assert sum(s.algo == "consensus" for s in only_posg) == sum(s.algo == "mpc" for s in only_posg)
    assert sum(s.algo == "mpc" for s in only_posg) == 1
    with pytest.raises(ValueError, match="unknown table 'table5'"):
        grid(("table5",), seeds=1)


def test_a_yardstick_plays_its_own_short_budget_and_a_learner_the_grids():
    mpc, law, learner = (run_config(RunSpec(a, "paper-n3", "private", 0), 25_000, None, "cpu")
                         for a in ("mpc", "consensus", "mad3pg"))  # fmt: skip
    assert (mpc.episodes, mpc.num_envs) == (1000, 250)
    assert law.episodes == learner.episodes == 25_000  # the law's cost is the env's
    assert run_config(RunSpec("mpc", "paper-n3", "private", 0), 100, None, "cpu").episodes == 100
    # a chosen E: the cap rounded up to a multiple of it
    assert run_config(RunSpec("mpc", "paper-n3", "private", 0), 25_000, 300, "cpu").episodes == 1200


def test_trajectory_points_follow_fig6():
    saved = list(range(1000, 25001, 1000))
    assert trajectory_episodes(25_000, saved) == [1000, 5000, 10000, 15000, 20000, 25000]
    assert trajectory_episodes(100, [10, 20, 50, 100]) == [10, 20, 50, 100]
    assert trajectory_episodes(100, []) == []


def test_mean_and_confidence_interval_by_hand():
    summary = mean_ci([-0.01, -0.02, -0.03])
    # mean −0.02, sample std 0.01, t(0.975, 2 dof) = 4.302653 (tables)
    assert summary.mean == pytest.approx(-0.02)
    assert summary.half_width == pytest.approx(4.302653 * 0.01 / math.sqrt(3), rel=1e-6)
    two = mean_ci([1.0, 3.0])  # std √2, t(0.975, 1) = 12.706205
    assert two.half_width == pytest.approx(12.706205 * math.sqrt(2) / math.sqrt(2), rel=1e-6)
    one = mean_ci([0.5])
    assert one.mean == 0.5 and math.isnan(one.half_width) and one.format() == "0.5000 (n=1)"


def _fake_run(
    root, algo, graph, reward, seed, tracking, var, seconds, episodes=100, learner=None, name=None
):
    folder = root / "runs" / f"{graph}__{reward}__{name or algo}__seed{seed}"
    folder.mkdir(parents=True)
    config = {
        "algo": algo,
        "topology": {"name": graph, "A": [[0.0]], "B": [1.0]},
        "env": {"reward": reward},
        "seed": seed,
        "episodes": episodes,
        "learner": learner or {},
    }
    (folder / "config.json").write_text(json.dumps(config))
    result = {
        "tracking_reward": tracking,
        "episode_reward_mean": tracking,
        "episode_reward_var": var,
        "wall_seconds": seconds,
        "episode_rewards": [tracking - 0.001, tracking + 0.001],
    }
    (folder / "eval.json").write_text(json.dumps(result))
    with open(folder / "metrics.csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["episode", "reward_mean"])
        writer.writerows([[e, tracking * (1 + 10 / e)] for e in range(1, episodes + 1)])
    return folder


def test_tables_from_made_up_run_folders(tmp_path):
    for seed, (reward, seconds) in enumerate([(-0.01, 100), (-0.02, 110), (-0.03, 120)]):
        _fake_run(tmp_path, "mad3pg", "paper-n3", "private", seed, reward, 1e-5, seconds)
    _fake_run(tmp_path, "ppo", "paper-n3", "private", 0, -0.1, 1e-4, 50)
    _fake_run(tmp_path, "mad3pg", "paper-n5-a2", "private", 0, -0.012, 2e-6, 300)
    _fake_run(tmp_path, "mad3pg", "paper-n5-a2", "private", 1, -0.014, 4e-6, 320)
    unfinished = _fake_run(tmp_path, "ddpg", "paper-n3", "private", 0, -0.5, 0.1, 1)
    (unfinished / "eval.json").unlink()  # not finished: left out of every table
    runs = read_runs(tmp_path)
    assert len(runs) == 6

    t3 = table3(runs, ["mad3pg", "ppo", "ddpg"], ["private"], "paper-n3")
    cell = t3["mad3pg"]["private"]
    assert cell["reward"].mean == pytest.approx(-0.02) and cell["seeds"] == [0, 1, 2]
    assert cell["reward"].half_width == pytest.approx(4.302653 * 0.01 / math.sqrt(3), rel=1e-6)
    assert cell["seconds"].mean == pytest.approx(110)
    assert t3["ppo"]["private"]["reward"].n == 1 and t3["ddpg"]["private"]["reward"].n == 0

    t4 = table4(runs, ["mad3pg"], ["paper-n5-a2"])
    cell = t4["mad3pg"]["paper-n5-a2"]
    assert cell["mean"].mean == pytest.approx(-0.013)
    assert cell["var"].mean == pytest.approx(3e-6)
    # two seeds: half-width t(0.975, 1)·s/√2 with s = √2·0.001 (E(r)), √2·1e-6 (D(r))
    assert cell["mean"].half_width == pytest.approx(12.706205 * 0.001, rel=1e-6)
    assert cell["var"].half_width == pytest.approx(12.706205 * 1e-6, rel=1e-6)

    report = write_report(tmp_path)
    text = report.read_text()
    assert "| MAD3PG | -0.0200 ± 0.0248 | -0.013 |" in text
    with open(tmp_path / "table3.csv", newline="") as file:
        rows = {(r["method"], r["reward"]): r for r in csv.DictReader(file)}
    assert float(rows[("mad3pg", "private")]["tracking_reward_mean"]) == pytest.approx(-0.02)
    assert rows[("mad3pg", "private")]["seeds"] == "3"
    marl = marl_eval_json(runs)["mad3pg_tracking_table3"]  # the layout, before balancing
    absolute = marl["paper-n3__private"]["mad3pg"]["run_1"]["absolute_metrics"]
    assert absolute["tracking_reward"] == pytest.approx([-0.021, -0.019])


def _reproduce(out, capsys):
    argv = ["reproduce", "all", "--preset", "tiny", "--out", str(out), "--episodes", "20"]
    assert main([*argv, "--num-envs", "10"]) == 0
    return capsys.readouterr().out


@pytest.mark.slow
def test_tiny_reproduction_end_to_end_resumes_and_replots(tmp_path, capsys):
    out = tmp_path / "repro"
    log = _reproduce(out, capsys)
    assert "0 of 14 runs already finished; 14 to run" in log
    for name in ("report.md", "table3.csv", "table4.csv", "tables.json", "marl_eval.json"):
        assert (out / name).exists(), name
    figures = sorted(p.name for p in (out / "figures").iterdir())
    assert figures == sorted(FIGURES.values())
    report = (out / "report.md").read_text()
    for name in FIGURES.values():
        assert f"(figures/{name})" in report
    (meta,) = json.loads((out / "reproduction.json").read_text())["invocations"]
    assert "20 episodes per run" in meta["budget"] and "cores" in meta["machine"]
    assert meta["runs_trained"] == 14
    # each finished run is compacted to a record of kilobytes
    record = out / "runs" / "paper-n3__private__mad3pg__seed0"
    assert sorted(p.name for p in record.iterdir() if p.name != ".lock") == [
        "actor.pt",
        "config.json",
        "curve.csv",
        "eval.json",
        "evaluations.csv",
        "evaluations.jsonl",
        "losses.csv",
        "trajectories.json",
    ]
    assert sum(p.stat().st_size for p in record.iterdir()) < 200_000
    assert [row.split(",")[0] for row in (record / "curve.csv").read_text().split()[1:]] == [
        str(e) for e in range(1, 21)
    ]  # 20 episodes: fewer than 250 rows, one per episode

    # an interrupted reproduction: one run killed half-way (checkpoint at 10 episodes, rows
    # written after it), another after its last checkpoint but before its evaluation (the
    # tiny runs of the off-policy learners never reach learning_starts; resuming in the middle
    # of learning is test_resume_while_learning_equals_an_uninterrupted_run)
    ppo = out / "runs" / "paper-n3__private__ppo__seed0"
    dqn = out / "runs" / "paper-n5-a1__private__dqn__seed0"
    expected = {run: json.loads((run / "eval.json").read_text()) for run in (ppo, dqn)}
    (ppo / "eval.json").unlink()
    shutil.rmtree(dqn)
    spec = next(s for s in grid(("table4",), 1, graphs=("paper-n5-a1",)) if s.algo == "dqn")
    tiny = PRESETS["tiny"].evaluation_episodes  # the grid's evaluation sizes
    train(run_config(spec, 20, 10, "cpu", tiny), dqn, stop_after_episodes=15)
    kept = (out / "runs" / "paper-n3__private__mad3pg__seed0" / "curve.csv").stat().st_mtime_ns
    log = _reproduce(out, capsys)
    assert "12 of 14 runs already finished; 2 to run" in log
    assert "paper-n3__private__ppo__seed0: tracking reward" in log
    for run in (ppo, dqn):
        again = json.loads((run / "eval.json").read_text())
        assert again["tracking_reward"] == expected[run]["tracking_reward"]
        assert again["episode_rewards"] == expected[run]["episode_rewards"]
    history = json.loads((out / "reproduction.json").read_text())["invocations"]
    assert [m["runs_trained"] for m in history] == [14, 2]
    assert [m["status"] for m in history] == ["finished", "finished"]
    mad3pg_curve = out / "runs" / "paper-n3__private__mad3pg__seed0" / "curve.csv"
    assert mad3pg_curve.stat().st_mtime_ns == kept  # a finished record is left alone

    # plot: from the run folders alone, without importing the training code
    for path in (out / "figures").iterdir():
        path.unlink()
    code = (
        "import sys; from mad3pg.cli import main; "
        f"assert main(['plot', {str(out)!r}]) == 0; "
        "assert not [m for m in sys.modules if m.startswith('mad3pg.training')], 'imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    assert sorted(p.name for p in (out / "figures").iterdir()) == figures

    # a different budget into the same folder is refused, not overwritten
    assert main(["reproduce", "table3", "--preset", "tiny", "--out", str(out)]) == 2
    assert "another config" in capsys.readouterr().err

    # render one evaluation episode of a run, still and animated
    run = out / "runs" / "paper-n3__private__mad3pg__seed0"
    assert main(["render", str(run), "--out", str(tmp_path / "episode.png")]) == 0
    assert main(["render", str(run), "--out", str(tmp_path / "episode.gif")]) == 0
    assert (tmp_path / "episode.gif").read_bytes()[:6] == b"GIF89a"
    assert main(["render", str(run), "--out", str(tmp_path / "episode.gif")]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["render", str(run), "--topology", "ring-4", "--out", "x.png"]) == 2
    assert "--topology cannot be used with RUN_DIR" in capsys.readouterr().err
    assert main(["render", str(run), "--episode", "7", "--out", str(tmp_path / "e7.png")]) == 2
    assert "saved after episodes: 20" in capsys.readouterr().err  # a record keeps the last


def _metrics_without_wall_time(run):
    with open(run / "metrics.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    return [{k: v for k, v in row.items() if k != "wall_seconds"} for row in rows]


@pytest.mark.parametrize("algo", ["mad3pg", "dqn"])
def test_resume_while_learning_equals_an_uninterrupted_run(tmp_path, algo):
    """A run killed half-way (after its checkpoint at episode 10) and resumed ends exactly as
    the same run uninterrupted, with updates before and after the checkpoint: networks,
    optimisers, replay (small, so it wraps) and RNG all come back."""
    config = config_from_options(
        {
            "algo": algo,
            "episodes": 20,
            "num_envs": 5,
            "batch_size": 32,
            "buffer_size": 800,
            "learning_starts": 300,  # the first update in the first round of 500 transitions
            "update_every": 50,
            "checkpoint_every": 10,
            "eval_every": 0,
            "final_eval_episodes": 10,
        }
    )
    whole, resumed = tmp_path / "whole", tmp_path / "resumed"
    train(config, whole)
    train(config, resumed, stop_after_episodes=15)
    train(None, resumed, resume=True)
    rows = _metrics_without_wall_time(whole)
    # by hand: 1000 transitions by episode 10, 2000 by 20; one update per 50 from the 300th:
    # 1000 // 50 − 299 // 50 = 15 updates before the checkpoint, 35 at the end
    assert [int(rows[e - 1]["updates"]) for e in (10, 20)] == [15, 35]
    assert _metrics_without_wall_time(resumed) == rows
    a, b = (json.loads((run / "eval.json").read_text()) for run in (whole, resumed))
    assert a["episode_rewards"] == b["episode_rewards"]
    assert a["tracking_reward"] == b["tracking_reward"]


def test_run_state_refuses_a_folder_with_another_config(tmp_path):
    spec = grid(("table3",), 1, rewards=("private",))[0]
    config = run_config(spec, episodes=100, num_envs=10, device="cpu")
    folder = tmp_path / spec.name
    assert run_state(folder, config) == "new"
    folder.mkdir()
    other = run_config(spec, episodes=200, num_envs=10, device="cpu")
    other.save(folder / "config.json")
    with pytest.raises(ValueError, match=r"episodes: 200 \(saved\) vs 100"):
        run_state(folder, config)
    moved = run_config(spec, episodes=200, num_envs=10, device="cuda")
    assert run_state(folder, moved) == "new"  # only the device differs: the same run


def test_runs_use_their_algorithms_own_number_of_copies_unless_one_is_given(capsys):
    specs = {s.algo: s for s in grid(("table3",), 1, rewards=("private",))}
    assert run_config(specs["mad3pg"], 25_000, None, "cpu").num_envs == 250  # DDPG family
    assert run_config(specs["ppo"], 25_000, None, "cpu").num_envs == 50
    assert run_config(specs["mad3pg"], 20, None, "cpu").num_envs == 20  # capped at episodes
    assert run_config(specs["mad3pg"], 25_000, 50, "cpu").num_envs == 50  # --num-envs wins
    assert main(["reproduce", "table3", "--num-envs", "0"]) == 2
    assert "--num-envs must be a positive integer, got 0" in capsys.readouterr().err


def test_a_compact_record_and_its_policy_file_evaluate_as_the_full_run_did(tmp_path, capsys):
    from mad3pg.training import evaluate_run, pretrained_policy
    from mad3pg.training.records import compact_run, write_trajectories

    spec = next(s for s in grid(("table3",), 1, rewards=("private",)) if s.algo == "mad3pg")
    out = tmp_path / "repro"
    run = train(run_config(spec, 20, 10, "cpu"), out / "runs" / spec.name, progress=False)
    before = json.loads((run / "eval.json").read_text())
    write_trajectories(run)
    numbers = re.findall(r"-?\d+\.\d+", (run / "trajectories.json").read_text())
    assert numbers and max(len(n.split(".")[1]) for n in numbers) <= 4  # 4 decimals, not 17
    compact_run(run)
    assert not (run / "checkpoint.pt").exists() and not (run / "policies").exists()
    again, _ = evaluate_run(run, out=tmp_path / "again.json")
    assert again["episode_rewards"] == before["episode_rewards"]
    assert again["policy_episode"] == 20

    write_report(out)  # copies each record's policy to out/policies/
    file = out / "policies" / f"{spec.name}.pt"
    assert main(["evaluate", str(file), "--out", str(tmp_path / "file.json")]) == 0
    from_file = json.loads((tmp_path / "file.json").read_text())
    assert from_file["episode_rewards"] == before["episode_rewards"]
    policy = pretrained_policy("paper-n3", "mad3pg", seed=0, root=out)
    assert (
        policy.episode == 20
        and policy.config.to_dict() == TrainConfig.load(run / "config.json").to_dict()
    )
    assert main(["render", str(file), "--out", str(tmp_path / "e.png")]) == 0
    with pytest.raises(ValueError, match="has: paper-n3__private__mad3pg__seed0"):
        pretrained_policy("paper-n3", "ppo", root=out)


def test_pretrained_policies_come_from_the_clone_whatever_the_cwd(tmp_path, monkeypatch):
    from mad3pg.training import pretrained_policy
    from mad3pg.training.policy import default_reproduction

    monkeypatch.chdir(tmp_path)  # not the repository root
    committed = default_reproduction()
    assert committed.is_absolute() and committed.parts[-2:] == ("results", "reproduction")
    policy = pretrained_policy("paper-n3", "mad3pg", seed=0)
    assert policy.config.algo == "mad3pg" and policy.config.graph.name == "paper-n3"
    with pytest.raises(ValueError, match="is not there: pretrained policies come with a clone"):
        pretrained_policy("paper-n3", "mad3pg", root=tmp_path / "nowhere")


@pytest.mark.slow  # a tiny table3 grid of 6 runs, 10-25 s
def test_a_stopped_reproduction_stays_on_record_with_its_path_in_the_repository(
    tmp_path, monkeypatch, capsys
):
    from mad3pg import paths
    from mad3pg.reproduce import runner

    monkeypatch.setattr(paths, "repository_root", tmp_path.resolve)  # a clone at tmp_path
    out = tmp_path / "results" / "quick"
    real = runner.run_grid

    def stopped(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "run_grid", stopped)
    argv = ["reproduce", "table3", "--preset", "tiny", "--episodes", "20", "--num-envs", "10"]
    assert main([*argv, "--out", str(out)]) == 130  # Ctrl-C: one line, and how to resume
    assert "stopped; run it again to resume" in capsys.readouterr().err
    (meta,) = json.loads((out / "reproduction.json").read_text())["invocations"]
    assert meta["status"] == "stopped" and meta["command"].endswith("--out results/quick")
    monkeypatch.setattr(runner, "run_grid", real)
    assert main([*argv, f"--out={out}"]) == 0
    history = json.loads((out / "reproduction.json").read_text())["invocations"]
    assert [m["status"] for m in history] == ["stopped", "finished"]
    assert history[1]["command"].endswith("--out=results/quick") and history[1]["runs_trained"]
    # an older record, written at the end with the absolute path, reads relative too
    history.insert(0, {**history[1], "command": f"mad3pg reproduce table3 --out {out}"})
    del history[0]["status"]
    (out / "reproduction.json").write_text(json.dumps({"invocations": history}))
    report = write_report(out).read_text().splitlines()
    lines = [line for line in report if line.startswith("- `mad3pg reproduce")]
    assert [line.split("`")[1] for line in lines] == [
        "mad3pg reproduce table3 --out results/quick",
        " ".join(["mad3pg", *argv, "--out", "results/quick"]),
        " ".join(["mad3pg", *argv, "--out=results/quick"]),
    ]
    assert "stopped after" in lines[1] and str(tmp_path) not in "\n".join(lines)
