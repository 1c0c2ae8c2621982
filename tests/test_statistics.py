"""The robust statistics (Agarwal et al., 2021) by hand: IQM, the stratified bootstrap against
an independent resampling loop, the probability of improvement against a pair count, the
performance profile, and their section of the report on made-up run folders."""

import json
from pathlib import Path

import numpy as np
import pytest

from mad3pg.reproduce.aggregate import (
    balanced_marl_eval,
    marl_eval_json,
    marl_eval_problems,
    read_runs,
)
from mad3pg.reproduce.figures import FIGURES
from mad3pg.reproduce.report import write_report
from mad3pg.reproduce.statistics import (
    interquartile_mean,
    iqm_interval,
    margin_share,
    paired_margin_share,
    performance_profile,
    probability_of_improvement,
    ratio_to_consensus,
)
from tests.test_reproduce import _fake_run


def iqm_by_hand(values) -> float:
    ordered = sorted(values)
    cut = len(ordered) // 4  # 25% of 8 runs: 2 from each end
    middle = ordered[cut : len(ordered) - cut]
    return sum(middle) / len(middle)


def test_iqm_is_the_mean_of_the_middle_half():
    # skewed values, so that the IQM is neither the mean, nor the median, nor a mean trimmed
    # of another share (symmetric ones give all of these alike)
    values = [64, 0, 16, 2, 32, 1, 8, 4]  # sorted: 0 1 | 2 4 8 16 | 32 64
    assert interquartile_mean(values) == pytest.approx((2 + 4 + 8 + 16) / 4)  # 7.5
    assert np.mean(values) == 15.875 and np.median(values) == 6.0  # not the IQM
    assert np.mean(sorted(values)[1:-1]) == 10.5  # 1/8 cut from each end: not the IQM either
    outlier = [21, -100.0, 13, 1, 8, 2, 5, 3]  # sorted: −100 1 | 2 3 5 8 | 13 21
    assert interquartile_mean(outlier) == pytest.approx((2 + 3 + 5 + 8) / 4)  # 4.5
    assert interquartile_mean(outlier) == pytest.approx(iqm_by_hand(outlier))
    assert np.median(outlier) == 4.0 and np.mean(sorted(outlier)[1:-1]) == pytest.approx(32 / 6)


def test_bootstrap_equals_an_independent_resampling_loop():
    scores = {"b": [0.1, 0.5, 0.2, 0.9], "a": [1.0, 3.0, 2.0, 5.0]}  # tasks taken in name order
    resamples = 500
    rng = np.random.default_rng(7)
    draws = {t: rng.integers(0, 4, (resamples, 4)) for t in ("a", "b")}
    boot = []
    for r in range(resamples):
        sample = [scores[t][i] for t in ("a", "b") for i in draws[t][r]]
        boot.append(iqm_by_hand(sample))
    expected = np.quantile(boot, [0.025, 0.975])
    iqm, low, high = iqm_interval(scores, resamples=resamples, seed=7)
    assert iqm == pytest.approx(iqm_by_hand(scores["a"] + scores["b"]))
    assert (low, high) == pytest.approx(tuple(expected))


def test_the_bootstrap_is_stratified_by_task():
    # each task's runs are all alike, so a resample that keeps every task's run count is
    # always the same multiset: the interval collapses onto the IQM (an unstratified one
    # would mix the tasks' shares and spread)
    iqm, low, high = iqm_interval({"x": [0.0, 0.0, 0.0], "y": [1.0]}, resamples=300)
    assert low == high == iqm == pytest.approx(iqm_by_hand([0, 0, 0, 1]))


def test_probability_of_improvement_counts_pairs():
    x = {"t1": [3.0, 1.0], "t2": [0.5], "only_x": [9.0]}
    y = {"t1": [2.0, 1.0], "t2": [0.5, 1.0]}
    # t1: 3>2, 3>1, 1<2, 1=1 -> (1 + 1 + 0 + 0.5) / 4; t2: 0.5=0.5, 0.5<1 -> 0.5 / 2
    assert probability_of_improvement(x, y) == pytest.approx((2.5 / 4 + 0.5 / 2) / 2)
    assert probability_of_improvement(y, x) == pytest.approx(1 - (2.5 / 4 + 0.5 / 2) / 2)
    with pytest.raises(ValueError, match="share no task"):
        probability_of_improvement({"a": [1]}, {"b": [1]})


def test_performance_profile_is_the_fraction_above_each_threshold():
    fractions = performance_profile([1.0, 2.0, 3.0], [0.0, 1.0, 2.5, 3.0])
    assert fractions.tolist() == pytest.approx([1, 2 / 3, 1 / 3, 0])


def test_ratio_and_margin_share_on_a_worked_example():
    consensus, mpc = -0.005, -0.004  # the margin: 0.001
    assert ratio_to_consensus(-0.006, consensus) == pytest.approx(1.2)  # 20% worse
    assert margin_share(-0.0045, consensus, mpc) == pytest.approx(0.5)  # half-way to the MPC
    assert margin_share(-0.006, consensus, mpc) == pytest.approx(-1.0)  # a margin below it
    assert margin_share(mpc, consensus, mpc) == pytest.approx(1.0)
    assert np.isnan(margin_share(-0.006, consensus, float("nan")))  # no MPC run: unknown
    assert np.isnan(margin_share(-0.006, consensus, consensus))  # no margin to share
    assert np.isnan(ratio_to_consensus(-0.006, 0.0))  # no law's reward: unknown


def test_every_table_cell_is_read_against_both_yardsticks(tmp_path):
    for graph in ("paper-n3", "paper-n5-a1"):
        _fake_run(tmp_path, "consensus", graph, "private", 0, -0.005, 1e-6, 1)
        _fake_run(tmp_path, "mpc", graph, "private", 0, -0.004, 1e-6, 1, episodes=10)
        for seed, reward in enumerate((-0.0040, -0.0060)):  # mean −0.005: the law's level
            _fake_run(tmp_path, "mad3pg", graph, "private", seed, reward, 1e-5, 100)
        _fake_run(tmp_path, "ppo", graph, "private", 0, -0.0055, 1e-5, 100)
    text = write_report(tmp_path).read_text()
    assert "100 training episodes per learning run" in text  # the MPC's 10 are not one
    for title in ("## Table 3", "## Table 4"):
        section = text.split(title, 1)[1].split("\n## ", 1)[0]  # the table, then its yardsticks
        rows = {line.split(" | ")[0][2:]: line for line in section.splitlines()
                if "÷ consensus" not in line and line.startswith("| ")}  # fmt: skip
        assert rows["PPO"].endswith("| 1.10 | -0.50 |")  # −0.0055: 10% worse, half a margin
        assert rows["MAD3PG"].endswith("| 1.00 | 0.00 |")
        assert rows["MPC (full information)"].endswith("| 0.80 | 1.00 |")
    tables = json.loads((tmp_path / "tables.json").read_text())
    assert tables["table4"]["ppo"]["paper-n5-a1"]["margin_share"] == pytest.approx(-0.5)
    assert tables["table3"]["consensus"]["private"]["ratio_to_consensus"] == 1.0
    header, *rows = (tmp_path / "table3.csv").read_text().splitlines()
    assert header.endswith("ratio_to_consensus,margin_share")
    mpc = next(r for r in rows if r.startswith("mpc,"))
    assert mpc.endswith(",0.8,1.0") and "–" in text.split("MPC (full information) |")[1][:40]


def test_report_has_the_robust_statistics_and_the_profiles(tmp_path):
    mad3pg = [-0.010, -0.020, -0.030, -0.015]
    maddpg = [-0.012, -0.050, -0.040, -0.011]
    for seed, (ours, theirs) in enumerate(zip(mad3pg, maddpg)):
        _fake_run(tmp_path, "mad3pg", "paper-n3", "private", seed, ours, 1e-5, 100)
        _fake_run(tmp_path, "maddpg", "paper-n3", "private", seed, theirs, 1e-5, 200)
    text = write_report(tmp_path).read_text()
    assert "## Robust statistics (Agarwal et al., 2021)" in text
    # IQM of 4 runs: the middle two; P(MAD3PG > MADDPG): 4 + 2 + 2 + 2 of the 16 pairs
    assert f"| MAD3PG | 4 | {(-0.015 - 0.020) / 2:.4f} |" in text
    wins = sum(a > b for a in mad3pg for b in maddpg)
    maddpg_row = next(line for line in text.splitlines() if line.startswith("| MADDPG | 4 |"))
    assert maddpg_row.endswith(f"| {wins / 16:.2f} |") and wins == 10
    assert (tmp_path / "figures" / FIGURES["profiles"]).stat().st_size > 0


def test_marl_eval_blocks_pass_its_data_check_and_an_unbalanced_one_fails(tmp_path):
    for seed in (0, 1):
        for algo in ("mad3pg", "ppo"):
            _fake_run(tmp_path, algo, "paper-n3", "private", seed, -0.01, 1e-5, 100)
        _fake_run(tmp_path, "mad3pg", "paper-n5-a1", "private", seed, -0.02, 1e-5, 100)
    _fake_run(tmp_path, "consensus", "paper-n3", "private", 0, -0.005, 1e-6, 1)
    data = marl_eval_json(read_runs(tmp_path))
    assert sorted(data) == [
        "mad3pg_tracking_consensus",
        "mad3pg_tracking_table3",
        "mad3pg_tracking_table4",
    ]  # one consensus run beside two seeds of the learners: apart, so each block balances
    assert marl_eval_problems(data) == []
    _fake_run(tmp_path, "ppo", "paper-n3", "private", 2, -0.01, 1e-5, 100)  # a third PPO seed
    unbalanced = marl_eval_json(read_runs(tmp_path))
    problems = marl_eval_problems(unbalanced)
    assert len(problems) == 1 and problems[0].startswith("mad3pg_tracking_table3: unequal")
    # the report writes what the check accepts, and names the run it left out
    kept, left_out = balanced_marl_eval(unbalanced)
    assert left_out == ["mad3pg_tracking_table3: paper-n3__private ppo run_2"]
    assert kept["mad3pg_tracking_table4"] == unbalanced["mad3pg_tracking_table4"]
    text = write_report(tmp_path).read_text()
    written = json.loads((tmp_path / "marl_eval.json").read_text())
    assert marl_eval_problems(written) == [] and written == kept
    assert "would refuse" not in text and "paper-n3__private ppo run_2" in text
    # a task that lacks an algorithm of its block is left out whole
    for seed in (0, 1):
        _fake_run(tmp_path, "ppo", "paper-n5-a1", "private", seed, -0.01, 1e-5, 100)
        _fake_run(tmp_path, "mad3pg", "paper-n5-a2", "private", seed, -0.01, 1e-5, 100)
    kept, left_out = balanced_marl_eval(marl_eval_json(read_runs(tmp_path)))
    assert "mad3pg_tracking_table4: paper-n5-a2__private (not every algorithm yet)" in left_out
    assert sorted(kept["mad3pg_tracking_table4"]) == ["paper-n5-a1__private"]


def test_the_committed_marl_eval_file_passes_the_data_check():
    committed = Path(__file__).parents[1] / "results" / "reproduction" / "marl_eval.json"
    data = json.loads(committed.read_text())
    assert {"mad3pg_tracking_table3", "mad3pg_tracking_table4"} <= set(data)
    assert marl_eval_problems(data) == []


def test_a_paired_margin_share_and_its_interval_by_hand():
    """Halfway between the law and the MPC on every start: 0.5, and every resample too. Two
    starts, one at the law and one at the MPC: the share of the means is 0.5 and a resample
    of both starts at one of them gives 0 or 1, so the 95% interval spans [0, 1]."""
    law, mpc = [-0.03, -0.02, -0.025], [-0.01, -0.012, -0.015]
    halfway = [(a + b) / 2 for a, b in zip(law, mpc)]
    assert paired_margin_share(halfway, law, mpc, resamples=200) == pytest.approx((0.5,) * 3)
    share, low, high = paired_margin_share([-0.02, -0.01], [-0.02, -0.02], [-0.01, -0.01])
    assert (share, low, high) == (pytest.approx(0.5), 0.0, 1.0)
    with pytest.raises(ValueError, match="at least one start"):
        paired_margin_share([], [], [])


def test_the_paired_interval_is_the_normal_one_on_many_starts():
    """Law and MPC the same on every start and the reward at share s_i of the margin on start
    i: the share is mean(s), and on 400 starts its 95% bootstrap interval is the normal one,
    mean(s) ± 1.96·sd(s)/√400, to within 5% of its half-width."""
    shares = np.random.default_rng(1).normal(0.4, 0.3, 400)
    law, mpc = np.full(400, -0.02), np.full(400, -0.01)
    share, low, high = paired_margin_share(law + 0.01 * shares, law, mpc)
    half = 1.96 * shares.std(ddof=1) / 20
    assert share == pytest.approx(shares.mean())
    assert low == pytest.approx(shares.mean() - half, abs=0.05 * half)
    assert high == pytest.approx(shares.mean() + half, abs=0.05 * half)
