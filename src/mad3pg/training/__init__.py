"""Training runs: the typed config (``config``), the loop (``loop``), run folders
(``run_folder``), the memory budget (``budget``), loading a trained policy (``policy``),
evaluating it (``evaluate``), and the executor of many runs (``executor``, ``ray_backend``)."""

from mad3pg.training.config import ALGORITHMS, TrainConfig
from mad3pg.training.evaluate import evaluate_run, select_snapshot
from mad3pg.training.executor import RunsFailedError, execute_runs
from mad3pg.training.loop import Callback, run, train
from mad3pg.training.policy import TrainedPolicy, build_learner, load_policy, pretrained_policy
from mad3pg.training.run_folder import RunFolderError, metric_columns, run_name

__all__ = [
    "ALGORITHMS",
    "Callback",
    "RunFolderError",
    "RunsFailedError",
    "TrainConfig",
    "TrainedPolicy",
    "build_learner",
    "evaluate_run",
    "execute_runs",
    "load_policy",
    "metric_columns",
    "pretrained_policy",
    "run",
    "run_name",
    "select_snapshot",
    "train",
]
