"""Issue 16's probes, one regression test each: run-folder locking, atomic and strict rewrites,
integrity checks, symlink refusals, and every check made before the first write."""

import json
import os
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from mad3pg.cli import main
from mad3pg.env.tracking import TrackingEnv
from mad3pg.files import FolderLock, RunFileError, json_text, read_json_lines, read_rows
from mad3pg.topology import Topology
from mad3pg.training import TrainConfig, evaluate_run, train
from mad3pg.training.config import config_from_options
from mad3pg.training.run_folder import (
    RunFolderError,
    default_run_dir,
    load_trusted,
    metric_columns,
)

# 8 episodes in 2 rounds of 4 copies, learning from transition 400 on: a checkpoint after
# each round, so there is something to resume from, and updates on both sides of it.
QUICK = dict(
    episodes=8,
    num_envs=4,
    batch_size=32,
    learning_starts=400,
    buffer_size=2000,
    update_every=50,
    eval_every=4,
    eval_episodes=4,
    final_eval_episodes=4,
    checkpoint_every=4,
    snapshot_every=4,
)


def quick(**options) -> TrainConfig:
    return config_from_options({**QUICK, **options})


def stopped_run(tmp_path: Path) -> Path:
    """A run killed (as far as its files go) after its first round of 4 episodes."""
    return train(quick(), tmp_path / "run", progress=False, stop_after_episodes=4)


def finished(tmp_path: Path, name: str = "reference") -> Path:
    return train(quick(), tmp_path / name, progress=False)


def metrics_without_wall(run: Path) -> list[list[str]]:
    return [row[:-1] for row in read_rows(run / "metrics.csv")]


def cli_error(argv: list[str], capsys) -> str:
    """The one-line error of a command that must fail with exit code 2."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    return err


# -- one writer per folder ------------------------------------------------------------------
def test_a_second_writer_is_refused_with_the_holders_pid(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    with FolderLock(run):  # another open file description: flock conflicts within a process too
        err = cli_error(["train", "--episodes", "4", "--out", str(run), "--overwrite"], capsys)
    assert f"in use by another process (pid {os.getpid()})" in err
    assert sorted(p.name for p in run.iterdir()) == [".lock"]  # nothing else written


def test_the_lock_dies_with_its_process(tmp_path):
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from mad3pg.files import FolderLock; "
            f"lock = FolderLock({str(tmp_path)!r}).__enter__(); print('held', flush=True); "
            "time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout.readline().strip() == "held"
    with pytest.raises(RunFileError, match=f"pid {holder.pid}"):
        FolderLock(tmp_path).__enter__()
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    with FolderLock(tmp_path):  # released by the OS
        pass


def test_resume_and_evaluate_take_the_lock(tmp_path):
    run = stopped_run(tmp_path)
    with FolderLock(run):
        with pytest.raises(RunFileError, match="in use"):
            train(None, run, resume=True, progress=False)
    run = finished(tmp_path)
    with FolderLock(run):
        with pytest.raises(RunFileError, match="in use"):
            evaluate_run(run)


# -- resume's trimming ------------------------------------------------------------------------
def test_a_kill_mid_trim_leaves_the_old_file_and_resume_still_matches(tmp_path):
    reference = finished(tmp_path)
    run = stopped_run(tmp_path)
    # the rewrite goes through metrics.csv.tmp: a kill leaves a stray temp file, never an
    # emptied metrics.csv
    (run / "metrics.csv.tmp").write_text("episode,transi")
    train(None, run, resume=True, progress=False)
    assert metrics_without_wall(run) == metrics_without_wall(reference)


def test_a_row_cut_inside_its_first_field_is_dropped_and_plot_reads_the_rest(tmp_path):
    reference = finished(tmp_path)
    run = stopped_run(tmp_path)
    with open(run / "metrics.csv", "a") as file:
        file.write("5")  # the next round's first row, cut by a kill after one character
    train(None, run, resume=True, progress=False)
    assert metrics_without_wall(run) == metrics_without_wall(reference)
    from mad3pg.reproduce.aggregate import Run, learning_curve

    run = Run(path=run, algo="mad3pg", method="mad3pg", graph="paper-n3", reward="private",
              seed=0, episodes=8, result={})  # fmt: skip
    assert learning_curve(run, bins=4)[0].tolist() == [2, 4, 6, 8]


def test_a_malformed_row_before_the_checkpoint_is_an_error_naming_file_and_line(tmp_path):
    run = stopped_run(tmp_path)
    lines = (run / "metrics.csv").read_text().split("\n")
    lines[2] = lines[2].replace(",", ";", 1)  # row of episode 2
    (run / "metrics.csv").write_text("\n".join(lines))
    with pytest.raises(RunFileError, match=r"metrics.csv, line 3: 8 fields where 9 are expected"):
        train(None, run, resume=True, progress=False)


def test_a_gap_before_the_checkpoint_is_an_error(tmp_path):
    run = stopped_run(tmp_path)
    lines = (run / "metrics.csv").read_text().split("\n")
    del lines[2]  # episode 2 lost
    (run / "metrics.csv").write_text("\n".join(lines))
    with pytest.raises(RunFileError, match="3 rows up to episode 4 where the checkpoint needs 4"):
        train(None, run, resume=True, progress=False)


def test_a_broken_json_line_is_an_error_naming_the_line_not_a_silent_cut(tmp_path):
    path = tmp_path / "evaluations.jsonl"
    path.write_text('{"episode": 4}\n{"episode": 8, "x": \n{"episode": 12}\n{"episode": 16')
    with pytest.raises(RunFileError, match="evaluations.jsonl, line 2"):
        read_json_lines(path)
    path.write_text('{"episode": 4}\n{"episode": 8}\n{"episode": 1')  # cut last line: dropped
    assert [r["episode"] for r in read_json_lines(path)] == [4, 8]


# -- silent wrong configs ---------------------------------------------------------------------
@pytest.mark.parametrize("text", ["[]", "{}", '{"algo": "mad3pg"}'])
def test_an_empty_or_foreign_config_is_refused_naming_the_file(tmp_path, text):
    run = stopped_run(tmp_path)
    (run / "config.json").write_text(text)
    with pytest.raises(ValueError, match=r"config.json: the config (must be a JSON|lacks)"):
        train(None, run, resume=True, progress=False)


def test_a_flipped_byte_in_the_checkpoint_refuses_the_resume(tmp_path):
    run = stopped_run(tmp_path)
    data = bytearray((run / "checkpoint.pt").read_bytes())
    data[len(data) // 2] ^= 0x01
    (run / "checkpoint.pt").write_bytes(bytes(data))
    with pytest.raises(RunFileError, match="does not match its checksum"):
        train(None, run, resume=True, progress=False)


def test_a_kill_between_checksum_and_rename_still_resumes_exactly(tmp_path):
    reference = finished(tmp_path)
    run = stopped_run(tmp_path)
    # the state of a kill after the new checkpoint's checksum was written, before its rename
    os.replace(run / "checkpoint.pt", run / "checkpoint.pt.tmp")
    (run / "checkpoint.pt").write_bytes(b"an older checkpoint")
    train(None, run, resume=True, progress=False)
    assert metrics_without_wall(run) == metrics_without_wall(reference)


def test_the_graph_is_read_once_so_editing_its_file_mid_run_changes_nothing(tmp_path):
    path = tmp_path / "graph.json"
    path.write_text(json.dumps({"A": [[0, 1], [1, 0]], "B": [1, 0], "name": "two"}))
    config = TrainConfig(topology=str(path))
    path.write_text(json.dumps({"A": [[0, 1], [1, 0]], "B": [1, 1], "name": "two"}))
    assert config.graph.B == (1.0, 0.0)
    path.unlink()
    assert config.graph.num_agents == 2


# -- security ---------------------------------------------------------------------------------
class _Payload:
    def __reduce__(self):
        return (print, ("this code ran while loading",))


def test_checkpoint_loading_never_unpickles_code(tmp_path, capsys):
    path = tmp_path / "evil.pt"
    torch.save({"episode": _Payload()}, path)
    with pytest.raises(RunFolderError, match="holds more than tensors"):
        load_trusted(path, "cpu")
    assert "this code ran" not in capsys.readouterr().out


def test_torch_lower_bound_is_one_whose_load_default_is_weights_only():
    text = (Path(__file__).parents[1] / "pyproject.toml").read_text()
    assert '"torch>=2.6"' in text


def test_resume_refuses_a_symlinked_metrics_file(tmp_path):
    run = stopped_run(tmp_path)
    outside = tmp_path / "outside.csv"
    outside.write_text((run / "metrics.csv").read_text())
    (run / "metrics.csv").unlink()
    (run / "metrics.csv").symlink_to(outside)
    before = outside.read_text()
    with pytest.raises(RunFileError, match="metrics.csv is a symlink"):
        train(None, run, resume=True, progress=False)
    assert outside.read_text() == before


def test_overwrite_refuses_a_symlinked_policies_folder(tmp_path):
    run = finished(tmp_path, "run")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    import shutil

    shutil.rmtree(run / "policies")
    (run / "policies").symlink_to(elsewhere)
    with pytest.raises(RunFileError, match="policies is a symlink"):
        train(quick(), run, overwrite=True, progress=False)
    assert list(elsewhere.iterdir()) == []


def test_plot_refuses_to_write_through_a_symlinked_report(tmp_path, capsys):
    out = tmp_path / "repro"
    (out / "runs").mkdir(parents=True)
    finished_run = train(quick(), out / "runs" / "paper-n3__private__mad3pg__s0", progress=False)
    assert finished_run.exists()
    victim = tmp_path / "victim.md"
    victim.write_text("keep me")
    (out / "report.md").symlink_to(victim)
    err = cli_error(["plot", str(out)], capsys)
    assert "report.md is a symlink" in err
    assert victim.read_text() == "keep me"


def test_default_run_folder_names_stay_inside_runs():
    graph = Topology([[0.0]], [1.0], name="../../../x")
    folder = default_run_dir(TrainConfig(topology=graph))
    assert folder == Path("runs") / "x__private__mad3pg__seed0"


# -- checks before the first write ------------------------------------------------------------
@pytest.mark.parametrize(
    "flags, message",
    [
        (["--device", "cuda:7"], "device 'cuda:7'"),
        (["--device", "nonsense"], "unknown device 'nonsense'"),
        (["--seed", str(2**64)], "option seed must be below 2**64"),
        (["--threads", "0"], "--threads must be a positive integer"),
        (["--lr-actor", "inf"], "option lr_actor must be a finite number"),
        (["--dt", "inf"], "option dt must be a finite number"),
        (["--batch-size", "5000", "--buffer-size", "4000"], "must not exceed buffer_size"),
        (["--final-eval-episodes", "0"], "final_eval_episodes must be a positive integer"),
        (["--final-eval-episodes", str(10**9)], "the run needs about"),  # its env: 10⁹ copies
        (["--batch-size", str(10**6), "--topology", "grid-10x10", "--algo", "maddpg"], "minibatch"),
        (["--num-envs", "3"], "nearest valid values are num_envs 2 or 4, or episodes 6 or 9"),
    ],
)
def test_bad_options_fail_in_one_line_and_write_nothing(tmp_path, capsys, flags, message):
    out = tmp_path / "run"
    err = cli_error(["train", "--episodes", "8", "--out", str(out), *flags], capsys)
    assert message in err
    assert not out.exists()


def test_graph_weights_must_be_bounded(tmp_path, capsys):
    path = tmp_path / "huge.json"
    path.write_text(json.dumps({"A": [[0, 1e300], [1, 0]], "B": [1, 0]}))
    err = cli_error(["train", "--topology", str(path), "--out", str(tmp_path / "run")], capsys)
    assert "A[0][1] = 1e+300: a link weight must be 0 or between 1e-06 and 1e+06" in err
    assert not (tmp_path / "run").exists()


def test_file_system_faults_are_one_line_errors(tmp_path, capsys):
    (tmp_path / "folder.json").mkdir()
    err = cli_error(["train", "--topology", str(tmp_path / "folder.json")], capsys)
    assert "cannot be read" in err
    (tmp_path / "a-file").write_text("")  # a folder cannot be made inside a file, even by root
    err = cli_error(["train", "--episodes", "4", "--out", str(tmp_path / "a-file" / "run")], capsys)
    assert "cannot create the run folder" in err


def test_small_runs_get_a_valid_number_of_copies():
    assert config_from_options({"episodes": 20}).num_envs == 20  # not the default 250
    assert config_from_options({"episodes": 20, "algo": "ppo"}).num_envs == 20
    assert config_from_options({}).num_envs == 250


# -- evaluate ---------------------------------------------------------------------------------
def test_evaluate_cannot_overwrite_the_runs_own_files(tmp_path, capsys):
    run = finished(tmp_path, "run")
    before = {name: (run / name).read_bytes() for name in ("config.json", "metrics.csv")}
    for name in ("config.json", "metrics.csv", "checkpoint.pt", "policies/episode_000008.pt"):
        err = cli_error(["evaluate", str(run), "--out", str(run / name), "--overwrite"], capsys)
        assert "one of the run's own files" in err
    assert before == {name: (run / name).read_bytes() for name in before}


def test_evaluating_an_unfinished_run_never_marks_it_finished(tmp_path, capsys):
    run = stopped_run(tmp_path)
    err = cli_error(["evaluate", str(run), "--out", str(run / "eval.json")], capsys)
    assert "is unfinished" in err
    assert not (run / "eval.json").exists()
    result, path = evaluate_run(run, episodes=4, out=tmp_path / "elsewhere.json")
    assert path.exists() and not (run / "eval.json").exists()


def test_evaluate_zero_episodes_names_the_episodes(tmp_path, capsys):
    run = finished(tmp_path, "run")
    err = cli_error(["evaluate", str(run), "--episodes", "0"], capsys)
    assert "evaluation episodes must be a positive integer, got 0" in err


def test_a_non_finite_evaluation_is_an_error_naming_the_run(tmp_path, monkeypatch):
    import mad3pg.training.loop as loop

    real = loop.evaluate_policy

    def broken(*args, **kwargs):
        result = real(*args, **kwargs)
        return {**result, "tracking_reward": float("inf")}

    monkeypatch.setattr(loop, "evaluate_policy", broken)
    with pytest.raises(RunFileError, match="run's final evaluation: the result holds NaN"):
        train(quick(eval_every=0), tmp_path / "run", progress=False)
    assert not (tmp_path / "run" / "eval.json").exists()
    with pytest.raises(RunFileError):
        json_text({"x": float("nan")}, "here")


# -- the env's inputs -------------------------------------------------------------------------
def test_reset_takes_numpy_seeds_and_64_bit_seeds_do_not_fold_onto_small_ones():
    env = TrackingEnv("paper-n3", num_envs=2)
    assert torch.equal(env.reset(seed=np.int64(3)), env.reset(seed=3))
    assert not torch.equal(env.reset(seed=2**32), env.reset(seed=1))
    assert not torch.equal(env.reset(seed=2**32 + 1), env.reset(seed=1))
    with pytest.raises(ValueError, match=r"\[0, 2\*\*64\)"):
        env.reset(seed=2**64)


def test_training_seeds_above_32_bits_do_not_share_episode_starts():
    from mad3pg.env.rng import mix32_int
    from mad3pg.training.seeds import exploration_seed, round_seed

    assert round_seed(1, 0) != round_seed(2**32 + 1, 0)
    assert round_seed(0, 0) != round_seed(2**32 + 1, 0)
    assert exploration_seed(1) != exploration_seed(2**32)
    # the first scheme folds the 64-bit words of (seed << 40) | (round << 1) | 1 together,
    # which maps seed 2**32 + 3 onto seed 2; past 2**24 seeds take the second scheme, apart
    folded_alias = mix32_int(((2**32 + 3) << 40) | (5 << 1) | 1)
    assert folded_alias == round_seed(2, 5) != round_seed(2**32 + 3, 5)


def test_seeds_never_share_training_episode_starts_and_old_runs_keep_theirs():
    from mad3pg.env.rng import mix32_int
    from mad3pg.training.seeds import round_seed

    # the first scheme gave seed 1's round 0 the starts of seed 0's round 128 (E = 50 runs
    # of 25,000 episodes have 500 rounds); now five seeds' 500 rounds are all distinct
    assert round_seed(1, 0) != round_seed(0, 128)
    assert len({round_seed(s, r) for s in range(5) for r in range(500)}) == 5 * 500
    # where the first scheme was collision-free its values stay: earlier runs reproduce
    for seed, r in [(0, 0), (3, 99), (4, 127), (2**24 - 1, 5)]:
        assert round_seed(seed, r) == mix32_int((seed << 40) | (r << 1) | 1)


def test_complex_and_boolean_actions_are_refused():
    env = TrackingEnv("paper-n3", num_envs=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="real numbers"):
        env.step(torch.zeros(2, 3, 2, dtype=torch.complex64))
    with pytest.raises(ValueError, match="real numbers"):
        env.step(torch.zeros(2, 3, 2, dtype=torch.bool))
    discrete = TrackingEnv("paper-n3", num_envs=2, actions="discrete")
    discrete.reset(seed=0)
    with pytest.raises(ValueError, match="real numbers"):
        discrete.step(torch.zeros(2, 3, dtype=torch.complex64))


# -- packaging --------------------------------------------------------------------------------
def test_the_package_metadata_raises_no_deprecation_warning():
    from setuptools.config.pyprojecttoml import read_configuration

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        config = read_configuration(Path(__file__).parents[1] / "pyproject.toml")
    assert config["project"]["license"] == "MIT"


def test_metric_columns_are_what_the_strict_reader_checks(tmp_path):
    path = tmp_path / "metrics.csv"
    path.write_text(",".join(metric_columns(1)) + "\n1,100,0,-1,-1,0.5,0.1\n")
    assert read_rows(path, metric_columns(1)) == [["1", "100", "0", "-1", "-1", "0.5", "0.1"]]
    with pytest.raises(RunFileError, match="line 1: expected the header"):
        read_rows(path, metric_columns(2))


def test_train_refuses_a_folder_whose_policies_belong_to_no_run(tmp_path, capsys):
    """A reproduction folder holds policies/ (the pretrained ones) and no run: train --out on
    it must not call it an unfinished run, and --overwrite must not delete them."""
    folder = tmp_path / "reproduction"
    (folder / "policies").mkdir(parents=True)
    (folder / "policies" / "paper-n3__private__mad3pg__seed0.pt").write_bytes(b"weights")
    (folder / "report.md").write_text("# a report\n")
    for extra in ([], ["--overwrite"]):
        assert main(["train", "--episodes", "10", "--num-envs", "10", "--out", str(folder),
                     *extra]) == 2  # fmt: skip
        error = capsys.readouterr().err
        assert "no run (no config.json)" in error and "unfinished" not in error
    assert (folder / "policies" / "paper-n3__private__mad3pg__seed0.pt").read_bytes() == b"weights"


def test_evaluate_never_replaces_another_runs_result_unasked(tmp_path, capsys):
    options = {"episodes": 10, "num_envs": 10, "eval_every": 0, "final_eval_episodes": 5}
    runs = [train(config_from_options(options), tmp_path / n, progress=False) for n in "ab"]
    theirs = (runs[1] / "eval.json").read_text()
    assert main(["evaluate", str(runs[0]), "--out", str(runs[1] / "eval.json")]) == 2
    assert "exists; pass --overwrite" in capsys.readouterr().err
    assert (runs[1] / "eval.json").read_text() == theirs


def test_a_broken_policy_file_is_one_line(tmp_path, capsys):
    """Empty, text, truncated, or missing its episode: refused by name, not a traceback."""
    record = Path(__file__).parents[1] / "results/reproduction/policies"
    good = (record / "paper-n3__private__mad3pg__seed0.pt").read_bytes()
    state = torch.load(record / "paper-n3__private__mad3pg__seed0.pt", weights_only=True)
    del state["episode"]
    torch.save(state, tmp_path / "no_episode.pt")
    (tmp_path / "empty.pt").write_bytes(b"")
    (tmp_path / "text.pt").write_text("hello\n")
    (tmp_path / "cut.pt").write_bytes(good[: len(good) // 2])
    for name, problem in (("empty", "cut short"), ("text", "cut short"), ("cut", "cut short"),
                          ("no_episode", "not a policy file")):  # fmt: skip
        assert (
            main(["evaluate", str(tmp_path / f"{name}.pt"), "--out", str(tmp_path / "o.json")]) == 2
        )
        error = capsys.readouterr().err
        assert len(error.strip().splitlines()) == 1 and problem in error, error


def test_resume_with_an_edited_config_is_refused_by_name(tmp_path, capsys):
    run = stopped_run(tmp_path)
    config = json.loads((run / "config.json").read_text())
    config["learner"]["hidden"] = 16  # the checkpoint's networks have 64 units
    (run / "config.json").write_text(json.dumps(config))
    assert main(["train", "--resume", "--out", str(run)]) == 2
    error = capsys.readouterr().err
    assert len(error.strip().splitlines()) == 1 and "does not fit the run's config.json" in error


def test_config_json_records_the_machine_and_a_resume_elsewhere_warns(tmp_path):
    from mad3pg.machine import machine_change, machine_facts

    run = stopped_run(tmp_path)
    saved = json.loads((run / "config.json").read_text())
    assert saved["machine"] == machine_facts()  # issue 25 §3: CPU, capability, torch, BLAS
    assert saved["machine"]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert TrainConfig.load(run / "config.json").to_dict() == {
        k: v for k, v in saved.items() if k != "machine"
    }  # the machine is no part of the config: resume and --config leave it out
    now = torch.backends.cpu.get_cpu_capability()
    other = "AVX2" if now == "AVX512" else "AVX512"  # whichever this machine is not
    saved["machine"]["cpu_capability"] = other
    (run / "config.json").write_text(json.dumps(saved))
    assert f"another machine (cpu_capability: {other} -> {now})" in machine_change(run)
    with pytest.warns(RuntimeWarning, match="was started on another machine"):
        train(None, run, resume=True, progress=False, stop_after_episodes=8)
