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
