"""Training runs: the typed config, the loop, run folders, loading a trained policy."""

from mad3pg.training.config import ALGORITHMS, TrainConfig
from mad3pg.training.loop import (
    Callback,
    RunFolderError,
    build_learner,
    evaluate_run,
    load_policy,
    metric_columns,
    pretrained_policy,
    run,
    run_name,
    train,
)

__all__ = [
    "ALGORITHMS",
    "Callback",
    "RunFolderError",
    "build_learner",
    "TrainConfig",
    "evaluate_run",
    "load_policy",
    "metric_columns",
    "pretrained_policy",
    "run",
    "run_name",
    "train",
]
