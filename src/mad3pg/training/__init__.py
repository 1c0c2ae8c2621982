"""Training runs: the typed config, the loop, run folders, loading a trained policy."""

from mad3pg.training.config import ALGORITHMS, TrainConfig
from mad3pg.training.loop import (
    RunFolderError,
    evaluate_run,
    load_policy,
    metric_columns,
    train,
)

__all__ = [
    "ALGORITHMS",
    "RunFolderError",
    "TrainConfig",
    "evaluate_run",
    "load_policy",
    "metric_columns",
    "train",
]
