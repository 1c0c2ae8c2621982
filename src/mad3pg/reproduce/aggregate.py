"""Read run folders and aggregate them into the paper's tables: mean ± 95% confidence interval
over seeds (Student's t), never importing the training code.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from mad3pg.algorithms.presets import preset_of
from mad3pg.files import read_json_lines, read_table
from mad3pg.reproduce.grid import TABLE3_GRAPH, TABLE4_GRAPHS, YARDSTICKS, method_name
from mad3pg.reproduce.statistics import margin_share, ratio_to_consensus


@dataclass(frozen=True)
class Run:
    """What a finished run folder says about itself."""

    path: Path
    algo: str
    method: str  # the table row: the algorithm, or ALGO-PRESET with a learner preset
    graph: str
    reward: str
    seed: int
    episodes: int
    result: dict  # eval.json

    @property
    def tracking_reward(self) -> float:
        return self.result["tracking_reward"]

    @property
    def wall_seconds(self) -> float:
        return self.result["wall_seconds"]


def read_run(path: Path) -> Run | None:
    """The run in ``path``, or None while it is unfinished (no ``eval.json``)."""
    path = Path(path)
    if not (path / "eval.json").exists():
        return None
    config = json.loads((path / "config.json").read_text())
    preset = preset_of(config["algo"], config.get("learner", {}))
    return Run(
        path=path,
        algo=config["algo"],
        method=method_name(config["algo"], preset),
        graph=config["topology"]["name"],
        reward=config["env"]["reward"],
        seed=config["seed"],
        episodes=config["episodes"],
        result=json.loads((path / "eval.json").read_text()),
    )


def read_runs(out: Path) -> list[Run]:
    """Every finished run under ``out/runs``, in name order."""
    folders = sorted(p for p in (Path(out) / "runs").glob("*") if p.is_dir())
    return [run for run in map(read_run, folders) if run is not None]


@dataclass(frozen=True)
class Summary:
    """Mean over n seeds and the half-width of its 95% confidence interval (NaN for n = 1)."""

    mean: float
    half_width: float
    n: int

    def format(self, digits: int = 4, scientific: bool = False) -> str:
        spec = f".{digits - 1}e" if scientific else f".{digits}f"
        if self.n == 0:
            return "–"
        if self.n == 1 or math.isnan(self.half_width):
            return f"{self.mean:{spec}} (n=1)"
        return f"{self.mean:{spec}} ± {self.half_width:{spec}}"


def mean_ci(values, confidence: float = 0.95) -> Summary:
    """Mean and t-interval half-width ``t_{(1+c)/2, n−1} · s / √n`` (s: sample std, ddof 1)."""
    values = np.asarray(list(values), dtype=float)
    n = len(values)
    if n == 0:
        return Summary(math.nan, math.nan, 0)
    if n == 1:
        return Summary(float(values[0]), math.nan, 1)
    sem = values.std(ddof=1) / math.sqrt(n)
    return Summary(float(values.mean()), float(stats.t.ppf((1 + confidence) / 2, n - 1) * sem), n)


def select(runs: list[Run], **where) -> list[Run]:
    return [r for r in runs if all(getattr(r, k) == v for k, v in where.items())]


def method_scores(runs: list[Run], cells: dict[str, dict]) -> dict[str, dict[str, list[float]]]:
    """method -> task -> the tracking rewards of its runs there, for the statistics of
    ``statistics.py``; ``cells`` maps a task name to the run fields that pick its runs."""
    scores: dict[str, dict[str, list[float]]] = {}
    for task, where in cells.items():
        for run in select(runs, **where):
            scores.setdefault(run.method, {}).setdefault(task, []).append(run.tracking_reward)
    return scores


def table3(runs: list[Run], methods, rewards, graph: str) -> dict:
    """method -> reward -> {"reward": Summary, "seconds": Summary, "seeds": [...]}"""
    table = {}
    for method in methods:
        table[method] = {}
        for reward in rewards:
            cell = select(runs, method=method, reward=reward, graph=graph)
            table[method][reward] = {
                "reward": mean_ci(r.tracking_reward for r in cell),
                "seconds": mean_ci(r.wall_seconds for r in cell),
                "seeds": sorted(r.seed for r in cell),
            }
    return table


def table4(runs: list[Run], methods, graphs) -> dict:
    """method -> graph -> {"mean": Summary of E(r), "var": Summary of D(r), "seeds": [...]}:
    E(r) and D(r) are each run's mean and variance over its evaluation episodes, then
    summarised over seeds."""
    table = {}
    for method in methods:
        table[method] = {}
        for graph in graphs:
            cell = select(runs, method=method, graph=graph, reward="private")
            table[method][graph] = {
                "mean": mean_ci(r.result["episode_reward_mean"] for r in cell),
                "var": mean_ci(r.result["episode_reward_var"] for r in cell),
                "seconds": mean_ci(r.wall_seconds for r in cell),
                "seeds": sorted(r.seed for r in cell),
            }
    return table


def against_yardsticks(table: dict, key: str) -> dict:
    """``table`` (method -> task -> cell) with each cell's ``ratio_to_consensus`` and
    ``margin_share`` (``statistics.py``) added, read from the mean of its ``key`` Summary and
    the yardsticks' rows of the same table (NaN where one is missing)."""
    consensus, mpc = table.get("consensus", {}), table.get("mpc", {})

    def level(row: dict, task: str) -> float:
        return row[task][key].mean if task in row else math.nan

    return {
        method: {
            task: {
                **cell,
                "ratio_to_consensus": ratio_to_consensus(cell[key].mean, level(consensus, task)),
                "margin_share": margin_share(
                    cell[key].mean, level(consensus, task), level(mpc, task)
                ),
            }
            for task, cell in cells.items()
        }
        for method, cells in table.items()
    }


def learning_curve(run: Run, bins: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """The run's training reward (``reward_mean`` of metrics.csv) averaged in ``bins`` equal
    stretches of episodes: (last episode of each stretch, mean reward in it)."""
    return folder_learning_curve(run.path, bins)


def folder_learning_curve(folder: Path, bins: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """``learning_curve`` of a run folder, finished or not."""
    path = folder / "metrics.csv"
    if not path.exists():  # a compact record: the curve binned when the run finished
        path = folder / "curve.csv"
    header, rows = read_table(path)
    column = header.index("reward_mean")
    episodes = np.array([int(r[0]) for r in rows])
    rewards = np.array([float(r[column]) for r in rows])
    groups = np.array_split(np.arange(len(rows)), min(bins, len(rows)))
    return (
        np.array([episodes[g[-1]] for g in groups]),
        np.array([rewards[g].mean() for g in groups]),
    )


def _short(values: list[float]) -> list[float]:
    """Six significant digits: the file stays small, the statistics do not change."""
    return [float(f"{v:.6g}") for v in values]


def marl_eval_block(run: Run) -> str:
    """The marl-eval environment block of a run: its checker wants every algorithm of a block
    on every task with the same number of runs, so the tables, each yardstick and the runs of
    a learner preset (a subset of the methods and tasks) are apart."""
    if run.algo in YARDSTICKS:
        return f"mad3pg_tracking_{run.algo}"
    preset = "" if run.method == run.algo else run.method.split("-", 1)[1] + "_"
    if run.graph == TABLE3_GRAPH:
        return f"mad3pg_tracking_{preset}table3"
    if run.graph in TABLE4_GRAPHS:
        return f"mad3pg_tracking_{preset}table4"
    return f"mad3pg_tracking_{preset}other"


def marl_eval_json(runs: list[Run]) -> dict:
    """Per-run evaluation results in the ``marl-eval`` layout, environment block -> task ->
    algorithm -> run -> step: ``{"step_count", "tracking_reward": [one value per evaluation
    episode]}``, with the final 1000-episode evaluation under ``absolute_metrics``. The task
    is ``GRAPH__REWARD``; the periodic steps come from ``evaluations.jsonl``."""
    data: dict = {}
    for run in runs:
        block = data.setdefault(marl_eval_block(run), {})
        task = block.setdefault(f"{run.graph}__{run.reward}", {})
        entry = {}
        periodic = run.path / "evaluations.jsonl"
        if periodic.exists():
            for k, record in enumerate(read_json_lines(periodic)):
                entry[f"step_{k}"] = {
                    "step_count": record["transitions"],
                    "tracking_reward": _short(record["episode_rewards"]),
                }
        final = _short(run.result.get("episode_rewards", []))
        entry["absolute_metrics"] = {"tracking_reward": final}
        task.setdefault(run.method, {})[f"run_{run.seed}"] = entry
    return data


def balanced_marl_eval(data: dict) -> tuple[dict, list[str]]:
    """What of a partial grid marl-eval's data check accepts: per block, the tasks that have
    every algorithm of the block, and in them the seeds that every algorithm has. Returns
    that, and what was left out (``block: task algorithm run_k, ...`` or ``block: task``)."""
    kept, left_out = {}, []
    for env, tasks in data.items():
        algorithms = set().union(*(set(algos) for algos in tasks.values()))
        complete = {t: algos for t, algos in tasks.items() if set(algos) == algorithms}
        left_out += [f"{env}: {t} (not every algorithm yet)" for t in tasks if t not in complete]
        if not complete:
            continue
        runs = [set(r) for algos in complete.values() for r in algos.values()]
        common = set.intersection(*runs)
        kept[env] = {
            t: {a: {k: r[k] for k in sorted(common)} for a, r in algos.items()}
            for t, algos in complete.items()
        }
        left_out += [
            f"{env}: {t} {a} {', '.join(sorted(set(r) - common))}"
            for t, algos in complete.items()
            for a, r in algos.items()
            if set(r) - common
        ]
    return kept, left_out


def marl_eval_problems(data: dict) -> list[str]:
    """What marl-eval's data check (``DiagnoseData.check_data``) would refuse, restated: per
    environment block, the same algorithms on every task, the same number of runs for every
    task and algorithm, the same number of steps in every run, the same metrics at every
    step, and no comma in an algorithm name."""
    problems = []
    for env, tasks in data.items():
        algorithms = {tuple(sorted(algos)) for algos in tasks.values()}
        if len(algorithms) > 1:
            problems.append(f"{env}: the tasks have different algorithms {sorted(algorithms)}")
        runs = {(t, a): len(r) for t, algos in tasks.items() for a, r in algos.items()}
        if len(set(runs.values())) > 1:
            problems.append(f"{env}: unequal numbers of runs {runs}")
        entries = [e for algos in tasks.values() for r in algos.values() for e in r.values()]
        if len({len(entry) for entry in entries}) > 1:
            problems.append(f"{env}: runs with different numbers of steps")
        metrics = {
            tuple(sorted(set(step) - {"step_count"})) for e in entries for step in e.values()
        }
        if len(metrics) > 1:
            problems.append(f"{env}: steps with different metrics {sorted(metrics)}")
        if any("," in a for algos in tasks.values() for a in algos):
            problems.append(f"{env}: an algorithm name holds a comma")
    return problems
