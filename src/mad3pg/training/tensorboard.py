"""TensorBoard logging of a run (``mad3pg train --tensorboard``; extra ``mad3pg[tensorboard]``):
a ``Callback`` that writes each round's training reward, distance and losses and each periodic
evaluation to ``RUN/tensorboard/``, the x axis in training episodes. View with
``tensorboard --logdir RUN/tensorboard``."""

from __future__ import annotations

from pathlib import Path

from mad3pg.files import refuse_symlink


class TensorBoardLogger:
    """The writer opens with the first record, so a run refused by its checks leaves no
    event file behind; it never writes through a symlinked ``tensorboard/``."""

    def __init__(self, log_dir: str | Path) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # torch's writer needs the tensorboard package
            raise ValueError(
                "--tensorboard needs the tensorboard package: pip install 'mad3pg[tensorboard]'"
            ) from None
        self.log_dir, self._open, self._writer = Path(log_dir), SummaryWriter, None

    @property
    def writer(self):
        if self._writer is None:
            refuse_symlink(self.log_dir)
            self._writer = self._open(str(self.log_dir))
        return self._writer

    def on_round(self, record: dict) -> None:
        step = record["episode"]
        self.writer.add_scalar("train/reward_mean", record["reward_mean"], step)
        self.writer.add_scalar("train/distance_mean", record["distance_mean"], step)
        for name, value in record["losses"].items():
            self.writer.add_scalar(f"losses/{name}", value, step)

    def on_evaluation(self, record: dict) -> None:
        self.writer.add_scalar("eval/tracking_reward", record["tracking_reward"], record["episode"])
        self.writer.flush()

    def on_train_end(self, result: dict) -> None:
        step = result["training_episodes"]
        self.writer.add_scalar("final/tracking_reward", result["tracking_reward"], step)
        self.writer.add_scalar("final/episode_reward_var", result["episode_reward_var"], step)
        self.writer.close()
