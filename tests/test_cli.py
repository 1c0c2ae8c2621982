import json
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mad3pg.cli import main
from mad3pg.topology import resolve_topology


def test_render_writes_a_png_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "episode.png"
    assert main(["render", "--out", str(out), "--topology", "paper-n5-a1", "--seed", "3"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    before = out.stat().st_mtime_ns
    assert main(["render", "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err and out.stat().st_mtime_ns == before
    assert main(["render", "--out", str(out), "--overwrite", "--actions", "discrete"]) == 0


def test_bad_options_give_a_one_line_error(tmp_path, capsys):
    assert main(["render", "--topology", "paper-n9", "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mad3pg render: error: unknown topology 'paper-n9'")
    assert "\n" not in err and not (tmp_path / "x.png").exists()


def test_console_script_help():
    result = subprocess.run(
        [sys.executable, "-m", "mad3pg.cli", "render", "--help"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "--topology" in result.stdout and "--overwrite" in result.stdout


def test_a_replay_larger_than_memory_is_a_one_line_error(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", "--topology", "grid-10x10", "--buffer-size", str(10**10), "--out", str(out)]
    assert main([*argv, "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mad3pg train: error: the run needs about 41")  # 4,434 B × 10¹⁰
    assert "replay 41" in err and "lower buffer_size" in err and "\n" not in err
    assert not out.exists()  # refused before anything was written


def test_config_files_round_trip_and_flags_override_them(tmp_path, capsys):
    argv = ["train", "--algo", "ddpg", "--topology", "ring-4", "--lr-actor", "0.002"]
    assert main([*argv, "--episodes", "8", "--print-config"]) == 0
    printed = capsys.readouterr().out
    (tmp_path / "run.yaml").write_text(printed)  # JSON is YAML too
    assert main(["train", "--config", str(tmp_path / "run.yaml"), "--print-config"]) == 0
    assert capsys.readouterr().out == printed
    out = tmp_path / "run"
    small = ["--final-eval-episodes", "4", "--eval-every", "0", "--no-progress"]
    assert main(["train", "--config", str(tmp_path / "run.yaml"), "--out", str(out), *small]) == 0
    written = json.loads((out / "config.json").read_text())
    expected = json.loads(printed)
    changed = ("final_eval_episodes", "eval_every", "machine")  # machine: config.json's alone
    assert {k: v for k, v in written.items() if k not in changed} == {
        k: v for k, v in expected.items() if k not in changed
    }
    assert written["learner"]["lr_actor"] == 0.002 and written["final_eval_episodes"] == 4
    capsys.readouterr()

    flat = tmp_path / "flat.yaml"
    flat.write_text("algo: ppo\nlr: 0.0005\nepisodes: 100\nseed: 3\n")
    assert main(["train", "--config", str(flat), "--seed", "4", "--print-config"]) == 0
    config = json.loads(capsys.readouterr().out)
    assert (config["algo"], config["learner"]["lr"], config["seed"]) == ("ppo", 0.0005, 4)

    flat.write_text("algo: ppo\nlearning_rate: 0.1\n")
    assert main(["train", "--config", str(flat), "--print-config"]) == 2
    assert "unknown option 'learning_rate'" in capsys.readouterr().err
    assert main(["train", "--resume", "--out", str(out), "--config", str(flat)]) == 2
    assert "drop --config" in capsys.readouterr().err


def test_a_png_render_keeps_its_title_and_a_gif_warns_nothing(tmp_path, monkeypatch, caplog):
    from matplotlib.figure import Figure

    from mad3pg.env import render

    drawn, save = {}, Figure.savefig

    def keep(figure, *args, **kwargs):  # the figure as written, to measure its title
        drawn["figure"] = figure
        return save(figure, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", keep)
    assert main(["render", "--topology", "paper-n5-a1", "--out", str(tmp_path / "e.png")]) == 0
    figure = drawn["figure"]
    box = figure.axes[0].title.get_window_extent(figure.canvas.get_renderer())
    width, height = figure.canvas.get_width_height()
    assert box.x0 >= 0 and box.x1 <= width and box.y1 <= height  # nothing cut off
    assert "tracking reward" in figure.axes[0].get_title()
    # a wide episode on square frames: matplotlib logged "Ignoring fixed y limits" per frame
    trail = np.random.default_rng(0).uniform(-1, 1, (9, 4, 2)) * [2.0, 0.5]  # [T, N+1, 2]
    with caplog.at_level(logging.WARNING, logger="matplotlib"):
        render.save_trajectory_gif(trail, resolve_topology("paper-n3"), tmp_path / "e.gif")
    assert not caplog.records, [r.getMessage() for r in caplog.records]


def test_a_run_too_short_to_learn_says_so_once_at_the_start(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", "--episodes", "20", "--num-envs", "10", "--final-eval-episodes", "10"]
    assert main([*argv, "--eval-every", "0", "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert printed.count("no updates:") == 1
    assert printed.startswith(
        "no updates: the run ends before learning starts at 102,400 transitions (20 episodes × "
        "100 steps = 2,000 transitions)"
    )
    assert "at least 1,024 episodes" in printed
    assert main(["train", "--algo", "ppo", *argv[1:], "--eval-every", "0", "--out",
                 str(tmp_path / "ppo"), "--no-progress"]) == 0  # fmt: skip
    assert "no updates" not in capsys.readouterr().out  # PPO updates every round


def test_a_config_files_switches_must_be_what_they_say(tmp_path, capsys):
    """YAML's "false" is a string, and bool("false") is True: refused, not applied."""
    flat = tmp_path / "run.yaml"
    cases = [('paper_hparams: "false"\n', "must be true or false, got 'false'"),
             ("preset: [tuned]\n", "must be a preset's name, got ['tuned']")]  # fmt: skip
    for text, problem in cases:
        flat.write_text(text)
        assert main(["train", "--config", str(flat), "--print-config"]) == 2
        assert problem in capsys.readouterr().err
    flat.write_text("paper_hparams: false\nalgo: ppo\n")
    assert main(["train", "--config", str(flat), "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out)["learner"]["lr"] == 3e-4  # not the paper's 0.01


def test_sweep_jobs_0_on_the_command_line_is_refused(tmp_path, capsys):
    sweep = Path(__file__).parents[1] / "examples" / "sweep_smoke.yaml"
    out = tmp_path / "o"
    assert main(["sweep", str(sweep), "--jobs", "0", "--out", str(out)]) == 2
    assert "--jobs must be a positive integer, got 0" in capsys.readouterr().err
    assert not out.exists()


def _printed_config(capsys, options: list[str]) -> dict:
    capsys.readouterr()
    assert main(["train", *options, "--print-config"]) == 0
    return json.loads(capsys.readouterr().out)


def test_tune_law_writes_the_best_gains_and_train_options_that_use_them(tmp_path, capsys):
    """K_p = 0.25 is far too soft on paper-n3, so the search keeps K_p = 4; the options it
    writes run the law and start a residual learner at it, on the task it was tuned for."""
    out = tmp_path / "gains.json"
    search = ["tune-law", "--topology", "paper-n3", "--starts", "10", "--gains-p", "0.25", "4",
              "--gains-d", "1", "--target", "static", "--out", str(out)]  # fmt: skip
    assert main(search) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    found = json.loads(out.read_text())
    assert (found["gain_p"], found["gain_d"], len(found["grid"])) == (4.0, 1.0, 2)
    assert found["tracking_reward"] == found["grid"][0]["tracking_reward"]
    law = _printed_config(capsys, found["train_options"]["law"])
    assert law["algo"] == "consensus" and law["env"]["target"] == "static"
    assert (law["learner"]["gain_p"], law["learner"]["gain_d"]) == (4.0, 1.0)
    residual = _printed_config(capsys, found["train_options"]["residual"])
    assert residual["learner"]["residual_law"] and residual["learner"]["share_params"]
    assert (residual["learner"]["law_gain_p"], residual["env"]["target"]) == (4.0, "static")


def test_tune_law_linear_writes_the_searched_gains_and_options_that_run_them(tmp_path, capsys):
    """The law it prints runs those exact gains; the residual starts at them."""
    out = tmp_path / "linear.json"
    search = ["tune-law", "--topology", "paper-n3", "--family", "linear", "--contact-gain",
              "--starts", "4", "--iterations", "1", "--population", "3", "--elites", "2",
              "--out", str(out)]  # fmt: skip
    assert main(search) == 0
    found = json.loads(out.read_text())
    assert found["family"] == "linear" and len(found["linear_gains"]) == 8
    assert found["gain_names"][-1] == "c" and found["search"]["population"] == 3
    law = _printed_config(capsys, found["train_options"]["law"])
    assert law["algo"] == "consensus" and law["learner"]["linear_gains"] == found["linear_gains"]
    residual = _printed_config(capsys, found["train_options"]["residual"])
    assert residual["learner"]["law_linear_gains"] == found["linear_gains"]
    assert residual["learner"]["residual_law"]
    # gains led by a negative one stay one option, not a flag
    from mad3pg.training.law_tuning import train_options

    negative = [-0.5, 1.0, 4.0, 1.0, 0.0, 0.0, 0.0]
    options = train_options("paper-n3", {}, {"linear_gains": negative})
    assert _printed_config(capsys, options["law"])["learner"]["linear_gains"] == negative


def test_tune_law_refuses_bad_input_and_an_existing_file_before_it_searches(tmp_path, capsys):
    out = tmp_path / "gains.json"
    out.write_text("{}")
    base = ["tune-law", "--topology", "paper-n3", "--starts", "10"]
    assert main([*base, "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err and out.read_text() == "{}"
    fresh = tmp_path / "fresh.json"
    refused = (
        (["--gains-p", "-1"], "--gains-p must be non-negative, got -1.0"),
        (["--contact-compensations", "nan"], "--contact-compensations"),
        (["--starts", "0"], "--starts must be a positive integer, got 0"),
        (["--contact-gain"], "--contact-gain not for --family consensus"),
        (["--elites", "0"], "--elites not for --family consensus"),
        (["--spread", "0.5"], "--spread not for --family consensus"),
        (["--family", "linear", "--start-gains=1,2"], "--start-gains takes 7 gains, got 2"),
        (["--family", "linear", "--spread", "-1"], "--spread must be positive, got -1.0"),
        (["--family", "linear", "--gains-p", "1"], "--gains-p not for --family linear"),
        (
            ["--family", "linear", "--population", "2", "--elites", "3"],
            "--elites must be in 2..--population (2), got 3",
        ),
        (["--family", "linear", "--iterations", "0"], "--iterations must be positive"),
    )
    for bad, named in refused:
        assert main([*base, *bad, "--out", str(fresh)]) == 2
        assert named in capsys.readouterr().err and not fresh.exists()

    with pytest.raises(SystemExit):  # argparse's own refusal of the value
        main([*base, "--family", "linear", "--start-gains=1,nan", "--out", str(fresh)])
    assert "takes comma-separated finite numbers, got '1,nan'" in capsys.readouterr().err
