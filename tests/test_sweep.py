"""``mad3pg sweep``: a YAML grid over train options through the local executor, resumable,
with every option checked before anything is written."""

import csv
import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest

from mad3pg.cli import main
from mad3pg.sweep import load_sweep
from mad3pg.training import train

SMOKE = Path(__file__).parents[1] / "examples" / "sweep_smoke.yaml"


def test_the_smoke_sweep_runs_resumes_and_summarises(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", str(SMOKE), "--out", str(out)]) == 0
    log = capsys.readouterr().out
    assert "0 of 4 runs already finished; 4 to run" in log
    assert "[4 done, 0 running, 0 failed of 4]" in log
    with open(out / "summary.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    assert sorted((r["algo"], r["seed"]) for r in rows) == [
        ("mad3pg", "0"), ("mad3pg", "1"), ("ppo", "0"), ("ppo", "1")
    ]  # fmt: skip
    assert all(float(r["tracking_reward"]) < 0 for r in rows)

    # one run lost after its first checkpoint: only it is trained again, and resumed
    ppo = next(p for p in (out / "runs").iterdir() if "__ppo__seed1__" in p.name)
    config = load_sweep(SMOKE).runs(out)[ppo]
    shutil.rmtree(ppo)
    train(config, ppo, progress=False, stop_after_episodes=4)
    assert main(["sweep", str(SMOKE), "--out", str(out)]) == 0
    log = capsys.readouterr().out
    assert "3 of 4 runs already finished; 1 to run" in log and ppo.name in log
    with open(out / "summary.csv", newline="") as file:
        again = list(csv.DictReader(file))
    drop = lambda table: [{k: v for k, v in r.items() if k != "wall_seconds"} for r in table]  # noqa: E731
    assert drop(again) == drop(rows)  # the same numbers after the resume


@pytest.mark.parametrize(
    "text, message",
    [
        ("grid: {algo: [mad3pg]}\nfixd: {episodes: 8}\n", "unknown key(s) fixd"),
        ("grid: {algo: [mad3pg, sac]}\n", "unknown algo 'sac'"),
        ("grid: {lr_actr: [0.1]}\n", "unknown option 'lr_actr'"),
        ("grid: {seed: 3}\n", "grid.seed must be a non-empty list"),
        ("grid: {seed: [0]}\nfixed: {seed: 1}\n", "seed both in grid and fixed"),
        # a hyphenated grid key and its fixed twin once passed, the fixed value dropped
        ("grid: {lr-actor: [0.1]}\nfixed: {lr_actor: 0.5}\n", "lr_actor both in grid and fixed"),
        ("grid: {lr-actor: [0.1], lr_actor: [0.2]}\n", "grid names option lr_actor twice"),
        ("jobs: 0\n", "jobs must be a positive integer"),
        ("grid: {lr_actor: [0.001, 1.0e-3]}\n", "repeats the run"),  # one run, trained once
        # 4^10 runs: refused at once (checking each config would take most of an hour)
        (
            "grid: {"
            + ", ".join(
                f"{k}: [1, 2, 3, 4]"
                for k in (
                    "seed",
                    "num_envs",
                    "hidden",
                    "batch_size",
                    "buffer_size",
                    "episode_length",
                    "eval_every",
                    "snapshot_every",
                    "updates_per_round",
                    "warmup_episodes",
                )
            )
            + "}\n",
            "the grid makes 1,048,576 runs, more than --max-runs 10,000",
        ),
    ],
)
def test_bad_sweeps_are_refused_naming_the_key_and_write_nothing(tmp_path, capsys, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_dry_run_lists_the_runs(tmp_path, capsys):
    example = Path(__file__).parents[1] / "examples" / "sweep_critics.yaml"
    assert main(["sweep", str(example), "--out", str(tmp_path / "x"), "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"18 runs into {tmp_path / 'x'}/runs:" and len(lines) == 19
    assert not (tmp_path / "x").exists()
    assert main(["sweep", str(example), "--dry-run", "--max-runs", "17"]) == 2
    assert "the grid makes 18 runs, more than --max-runs 17" in capsys.readouterr().err


def test_the_summary_names_each_run_its_swept_values_and_result(tmp_path):
    from mad3pg.sweep import write_summary

    sweep_file = tmp_path / "s.yaml"
    sweep_file.write_text("grid: {topology: [paper-n3, ring-4], lr-actor: [0.002]}\n")
    sweep = load_sweep(sweep_file)
    runs = sweep.runs(tmp_path / "out")
    for k, run_dir in enumerate(runs):
        run_dir.mkdir(parents=True)
        (run_dir / "eval.json").write_text(f'{{"tracking_reward": -0.{k + 1}, "wall_seconds": 9}}')
    path = write_summary(tmp_path / "out", sweep, runs)
    assert path == tmp_path / "out" / "summary.csv"
    with open(path, newline="") as file:
        rows = list(csv.reader(file))
    names = [run_dir.name for run_dir in runs]
    assert rows == [
        ["run", "topology", "lr_actor", "tracking_reward", "wall_seconds"],
        [names[0], "paper-n3", "0.002", "-0.1", "9"],
        [names[1], "ring-4", "0.002", "-0.2", "9"],
    ]


def test_a_grid_at_the_cap_is_checked_and_a_long_check_shows_its_progress(
    tmp_path, monkeypatch, capsys
):  # fmt: skip
    import mad3pg.sweep as sweep_module

    sweep_file = tmp_path / "s.yaml"
    sweep_file.write_text("grid: {seed: [0, 1, 2]}\n")
    sweep = load_sweep(sweep_file)
    assert len(sweep.runs(tmp_path, max_runs=3)) == 3  # at the cap: accepted
    with pytest.raises(ValueError) as error:
        sweep.runs(tmp_path, max_runs=2)
    assert str(error.value) == (
        "the grid makes 3 runs, more than --max-runs 2; shrink it, or raise --max-runs"
    )
    clock = iter(range(0, 100, 3))  # every config check "takes" 3 s
    monkeypatch.setattr(sweep_module, "time", SimpleNamespace(monotonic=lambda: next(clock)))
    sweep.runs(tmp_path)
    assert capsys.readouterr().err.splitlines() == [
        "checked 1 of 3 runs", "checked 2 of 3 runs", "checked 3 of 3 runs"
    ]  # fmt: skip
    clock = iter([0, 1, 1.5, 2])  # never more than 2 s: none
    sweep.runs(tmp_path)
    assert capsys.readouterr().err == ""
    clock = iter([0, 1, 2.5, 3, 5])  # 2.5 s after the start, then 2 s after that line: one
    sweep.runs(tmp_path)
    assert capsys.readouterr().err == "checked 2 of 3 runs\n"


@pytest.mark.parametrize(
    "text, message",
    [
        ("[1, 2]\n", "must hold a mapping with the keys out, jobs, threads, grid, fixed"),
        ("grdi: {}\nfixd: {}\n", "unknown key(s) fixd, grdi; the keys are out, jobs, threads, "
         "grid, fixed"),
    ],
)  # fmt: skip
def test_a_malformed_sweep_file_is_named_with_the_keys_it_may_hold(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as error:
        load_sweep(path)
    assert str(error.value) == f"{path}{':' if 'unknown' in message else ''} {message}"


def test_the_file_gives_out_jobs_threads_and_fixed_and_the_flags_override_them(
    tmp_path, capsys
):  # fmt: skip
    path = tmp_path / "grid.yaml"
    path.write_text("out: elsewhere\njobs: 3\nthreads: 2\ngrid: {seed: [0]}\nfixed: {episodes: 8}")
    sweep = load_sweep(path)
    assert (sweep.out, sweep.jobs, sweep.threads, sweep.fixed) == (
        "elsewhere", 3, 2, {"episodes": 8}
    )  # fmt: skip
    path.write_text("grid: {seed: [0, 1]}\n")
    sweep = load_sweep(path)
    assert (sweep.out, sweep.jobs, sweep.threads, sweep.fixed) == (None, 1, 1, {})
    assert main(["sweep", str(path), "--dry-run"]) == 0  # no out anywhere: sweeps/<file stem>
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "2 runs into sweeps/grid/runs:" and lines[1].startswith("  paper-n3__")
    for flag in ("--jobs", "--threads", "--max-runs"):
        assert main(["sweep", str(path), flag, "0", "--dry-run"]) == 2
        assert f"{flag} must be a positive integer, got 0" in capsys.readouterr().err
    path.write_text("grid: [seed]\n")
    with pytest.raises(ValueError, match="grid and fixed must be mappings of option: value"):
        load_sweep(path)
    path.write_text("grid: {seed: [0]}\nfixed: [episodes]\n")
    with pytest.raises(ValueError, match="grid and fixed must be mappings of option: value"):
        load_sweep(path)
