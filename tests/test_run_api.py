"""The training API for outside launchers: ``run`` (start, resume or return the finished
result), its callbacks, and ``run_name``."""

import json

import pytest
import torch

from mad3pg.training import RunFolderError, run, run_name, train
from mad3pg.training.config import config_from_options

OPTIONS = dict(
    episodes=8, num_envs=4, eval_every=4, eval_episodes=4, final_eval_episodes=4,
    batch_size=32, learning_starts=300, update_every=50, checkpoint_every=4,
)  # fmt: skip


class Recorder:
    def __init__(self) -> None:
        self.evaluations, self.ends = [], []

    def on_evaluation(self, record: dict) -> None:
        self.evaluations.append(record)

    def on_train_end(self, result: dict) -> None:
        self.ends.append(result)


def test_run_starts_then_returns_the_finished_result_and_tells_its_callbacks(tmp_path):
    config, recorder = config_from_options(OPTIONS), Recorder()
    result = run(config, tmp_path / "run", callbacks=[recorder])
    assert result == json.loads((tmp_path / "run" / "eval.json").read_text())
    assert [r["episode"] for r in recorder.evaluations] == [4, 8]
    assert [r["transitions"] for r in recorder.evaluations] == [400, 800]
    with open(tmp_path / "run" / "evaluations.csv") as file:
        rewards = [float(line.split(",")[1]) for line in file.readlines()[1:]]
    assert [r["tracking_reward"] for r in recorder.evaluations] == pytest.approx(rewards)
    assert set(recorder.evaluations[1]["losses"]) >= {"updates", "critic_loss", "actor_loss"}
    assert recorder.ends == [result]
    again = Recorder()
    assert run(config, tmp_path / "run", callbacks=[again]) == result  # finished: no training
    assert again.evaluations == again.ends == []


def test_run_resumes_an_unfinished_run_to_the_uninterrupted_result(tmp_path):
    config = config_from_options(OPTIONS)
    whole = run(config, tmp_path / "whole")
    train(config, tmp_path / "part", progress=False, stop_after_episodes=4)
    resumed = run(config, tmp_path / "part")
    assert resumed["episode_rewards"] == whole["episode_rewards"]


def test_run_refuses_a_folder_of_another_config_and_bad_arguments(tmp_path):
    run(config_from_options(OPTIONS), tmp_path / "run")
    other = config_from_options({**OPTIONS, "seed": 1})
    with pytest.raises(RunFolderError, match="another config"):
        run(other, tmp_path / "run")
    with pytest.raises(ValueError, match="resume must be auto, never or must"):
        run(other, tmp_path / "x", resume="yes")
    with pytest.raises(ValueError, match="threads must be a positive integer"):
        run(other, tmp_path / "x", threads=0)


def test_run_sets_its_threads_and_restores_them(tmp_path, monkeypatch):
    seen = []
    import mad3pg.training.loop as loop

    real = loop.train
    monkeypatch.setattr(loop, "train", lambda *a, **k: (seen.append(torch.get_num_threads()),
                                                        real(*a, **k))[1])  # fmt: skip
    before = torch.get_num_threads()
    run(config_from_options(OPTIONS), tmp_path / "run", threads=2)
    assert seen == [2] and torch.get_num_threads() == before


def test_run_name_is_deterministic_and_tells_configs_apart():
    config = config_from_options(OPTIONS)
    name = run_name(config)
    assert name == run_name(config_from_options(OPTIONS))
    assert name.startswith("paper-n3__private__mad3pg__seed0__") and len(name.split("__")[-1]) == 8
    assert run_name(config_from_options({**OPTIONS, "lr_actor": 0.001})) != name


def test_tensorboard_logs_rounds_losses_and_evaluations(tmp_path):
    pytest.importorskip("tensorboard")  # in the test extra; the package's own extra otherwise
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from mad3pg.cli import main

    flags = [f"--{k.replace('_', '-')}={v}" for k, v in OPTIONS.items()]
    out = tmp_path / "run"
    assert main(["train", *flags, "--out", str(out), "--tensorboard", "--no-progress"]) == 0
    events = EventAccumulator(str(out / "tensorboard"))
    events.Reload()
    reward = events.Scalars("train/reward_mean")
    assert [e.step for e in reward] == [4, 8]
    with open(out / "metrics.csv") as file:
        rows = [line.split(",") for line in file.read().split()[1:]]
    by_hand = [sum(float(r[3]) for r in rows[k : k + 4]) / 4 for k in (0, 4)]
    assert [e.value for e in reward] == pytest.approx(by_hand, rel=1e-6)
    with open(out / "losses.csv") as file:
        critic = [float(line.split(",")[2]) for line in file.read().split()[1:]]
    assert [e.value for e in events.Scalars("losses/critic_loss")] == pytest.approx(critic)
    assert [e.step for e in events.Scalars("eval/tracking_reward")] == [4, 8]
    final = json.loads((out / "eval.json").read_text())["tracking_reward"]
    assert events.Scalars("final/tracking_reward")[0].value == pytest.approx(final)


def test_plot_of_one_run_draws_its_curves_and_losses(tmp_path, capsys):
    from mad3pg.cli import main

    out = tmp_path / "run"
    run(config_from_options(OPTIONS), out)
    assert main(["plot", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out / 'curves.png'}"
    from matplotlib.image import imread

    image = imread(out / "curves.png")
    assert image.shape[0] > 2 * image.shape[1]  # a reward panel above five loss panels


@pytest.mark.slow  # drawing 2 × 51 frames
def test_eval_gif_draws_the_first_evaluation_episode_at_each_evaluation(tmp_path):
    from PIL import Image

    from mad3pg.cli import main

    flags = [f"--{k.replace('_', '-')}={v}" for k, v in OPTIONS.items()]
    out = tmp_path / "run"
    assert main(["train", *flags, "--out", str(out), "--eval-gif", "--no-progress"]) == 0
    gifs = sorted(p.name for p in (out / "gifs").iterdir())
    assert gifs == ["episode_000004.gif", "episode_000008.gif"]
    with Image.open(out / "gifs" / gifs[0]) as image:
        assert image.format == "GIF" and image.n_frames == 51  # every 2nd of 100 steps, + last


def test_plot_of_a_run_without_updates_draws_no_empty_loss_panels(tmp_path, capsys):
    from matplotlib.image import imread

    from mad3pg.cli import main

    out = tmp_path / "run"
    run(config_from_options({**OPTIONS, "learning_starts": 10**6}), out)
    assert len((out / "losses.csv").read_text().splitlines()) == 1  # the header alone
    assert main(["plot", str(out)]) == 0
    image = imread(out / "curves.png")
    assert image.shape[0] < image.shape[1]  # the reward panel alone


def test_a_refused_run_with_tensorboard_leaves_nothing_and_a_link_is_not_followed(tmp_path):
    pytest.importorskip("tensorboard")
    from mad3pg.cli import main

    flags = [f"--{k.replace('_', '-')}={v}" for k, v in OPTIONS.items()]
    refused = tmp_path / "refused"
    assert main(["train", *flags, "--batch-size", "0", "--out", str(refused), "--tensorboard"]) == 2
    assert not refused.exists()  # the writer had not opened: no event file, no folder
    linked = tmp_path / "linked"
    linked.mkdir()
    (tmp_path / "elsewhere").mkdir()
    (linked / "tensorboard").symlink_to(tmp_path / "elsewhere")
    assert main(["train", *flags, "--out", str(linked), "--tensorboard", "--no-progress"]) == 2
    assert list((tmp_path / "elsewhere").iterdir()) == []
