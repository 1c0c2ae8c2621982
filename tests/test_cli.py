import json
import subprocess
import sys

from mad3pg.cli import main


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
    assert {k: v for k, v in written.items() if k not in ("final_eval_episodes", "eval_every")} == {
        k: v for k, v in expected.items() if k not in ("final_eval_episodes", "eval_every")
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
