"""Statistics beside the mean ± t-interval, after Agarwal et al. (2021), "Deep reinforcement
learning at the edge of the statistical precipice" (the practice of rliable and marl-eval),
with numpy and scipy only:

- the interquartile mean (IQM) of all runs of all tasks: the mean of the middle 50%, robust to
  one bad seed yet using more of the runs than the median;
- its 95% interval by the *stratified* bootstrap: runs are resampled within each task, so
  every resample keeps each task's number of runs;
- the probability of improvement P(X > Y): for each task, the chance that a random run of X
  scores above a random run of Y (ties count a half; Mann-Whitney's U / (n·m)), averaged over
  tasks;
- the performance profile: the fraction of runs scoring above each threshold τ;
- against the yardsticks: a reward's ratio to the consensus law's, and its share of the
  margin between the law and the full-information MPC.

``Scores`` maps a task (a table cell: a graph and reward scheme) to one score per run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import stats

Scores = dict[str, Sequence[float]]


def interquartile_mean(values) -> float:
    """Mean of the middle 50% of the values (25% cut from each end, as ``trim_mean``)."""
    return float(stats.trim_mean(np.asarray(values, dtype=float).ravel(), 0.25))


def _tasks(scores: Scores) -> list[np.ndarray]:
    if not scores or any(len(runs) == 0 for runs in scores.values()):
        raise ValueError("every task needs at least one run")
    return [np.asarray(scores[task], dtype=float) for task in sorted(scores)]


def iqm_interval(
    scores: Scores, confidence: float = 0.95, resamples: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """(IQM over all runs, lower, upper): the percentile interval of the IQM over
    ``resamples`` stratified bootstrap samples (tasks in name order, one index draw
    ``[resamples, n_task]`` per task from ``numpy.random.default_rng(seed)``)."""
    tasks = _tasks(scores)
    rng = np.random.default_rng(seed)
    resampled = np.concatenate(
        [runs[rng.integers(0, len(runs), (resamples, len(runs)))] for runs in tasks], axis=1
    )  # [resamples, all runs]
    boot = stats.trim_mean(resampled, 0.25, axis=1)
    tail = (1 - confidence) / 2
    low, high = np.quantile(boot, [tail, 1 - tail])
    return interquartile_mean(np.concatenate(tasks)), float(low), float(high)


def probability_of_improvement(x: Scores, y: Scores) -> float:
    """P(X > Y) averaged over the tasks both have: per task U / (n·m), where Mann-Whitney's U
    counts the pairs (x_i, y_j) with x_i > y_j, ties as a half."""
    common = sorted(set(x) & set(y))
    if not common:
        raise ValueError("the two methods share no task")
    chances = []
    for task in common:
        a, b = np.asarray(x[task], dtype=float), np.asarray(y[task], dtype=float)
        chances.append(stats.mannwhitneyu(a, b).statistic / (len(a) * len(b)))
    return float(np.mean(chances))


def performance_profile(values, thresholds) -> np.ndarray:
    """Fraction of runs scoring above each threshold τ.  # [len(thresholds)]"""
    runs = np.asarray(values, dtype=float).ravel()
    return (runs[None, :] > np.asarray(thresholds, dtype=float)[:, None]).mean(axis=1)


def ratio_to_consensus(reward: float, consensus: float) -> float:
    """R / R_consensus: 1 at the consensus law; rewards are costs (negative), so above 1 is
    worse than the law and below 1 better. NaN without the law's reward."""
    return reward / consensus if consensus else math.nan


def margin_share(reward: float, consensus: float, mpc: float) -> float:
    """The share of the consensus-to-MPC margin a reward captures,
    (R − R_consensus) / (R_MPC − R_consensus): 0 at the law, 1 at the MPC, negative below
    the law. NaN without both yardsticks (or with no margin between them)."""
    margin = mpc - consensus
    return (reward - consensus) / margin if margin else math.nan


def paired_margin_share(
    reward: Sequence[float],
    consensus: Sequence[float],
    mpc: Sequence[float],
    confidence: float = 0.95,
    resamples: int = 10_000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """(share, lower, upper): ``margin_share`` of the means of per-start rewards, the three
    scored on the same starts, and its percentile interval over ``resamples`` bootstrap
    samples of the starts (one index draw ``[resamples, starts]`` from
    ``numpy.random.default_rng(seed)``), so that a share near a goal can be read with the
    noise of the starts it was measured on."""
    rows = np.asarray([reward, consensus, mpc], dtype=float)  # [3, starts]
    if rows.shape[1] == 0:
        raise ValueError("paired_margin_share needs at least one start")
    index = np.random.default_rng(seed).integers(0, rows.shape[1], (resamples, rows.shape[1]))
    means = rows[:, index].mean(axis=-1)  # [3, resamples]
    boot = (means[0] - means[1]) / (means[2] - means[1])
    tail = (1 - confidence) / 2
    low, high = np.quantile(boot, [tail, 1 - tail])
    share = margin_share(*rows.mean(axis=1).tolist())
    return share, float(low), float(high)


def ratio_text(value: float) -> str:
    """A ratio or share for a table: two decimals, or – when it is unknown (NaN)."""
    return "–" if math.isnan(value) else f"{value:.2f}"
