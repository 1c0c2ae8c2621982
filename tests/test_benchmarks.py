"""The benchmark scripts still run (a smoke run; speed itself is never asserted)."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
from script_loader import load_script

pytestmark = pytest.mark.slow  # each starts a Python process that imports torch and trains

ROOT = Path(__file__).parents[1]


def test_env_throughput_quick_run_writes_its_table(tmp_path):
    out = tmp_path / "table.md"
    subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "env_throughput.py"),
            "--quick",
            "--sizes",
            "1",
            "8",
            "--out",
            str(out),
        ],
        check=True,
        capture_output=True,
    )
    table = out.read_text()
    assert "| 3 | 8 |" in table and "| 5 | 1 |" in table


def test_train_throughput_quick_run_writes_its_table(tmp_path):
    """With the mpe2 reference when the ``bench`` extra is installed, without it otherwise."""
    out = tmp_path / "train.md"
    has_reference = importlib.util.find_spec("mpe2") is not None
    command = [sys.executable, str(ROOT / "benchmarks" / "train_throughput.py"), "--quick"]
    if not has_reference:
        command.append("--no-reference")
    subprocess.run([*command, "--out", str(out)], check=True, capture_output=True)
    table = out.read_text()
    assert ("| reference (mpe2" in table) == has_reference
    assert "| mad3pg, E = 10 |" in table and "| mad3pg, E = 20 |" in table
    assert "| maddpg, E = 10 |" in table and "GFLOP" in table


def test_scaling_quick_run_writes_its_table_and_figure(tmp_path):
    out = tmp_path / "scaling.md"
    command = [sys.executable, str(ROOT / "benchmarks" / "scaling.py"), "--quick"]
    command += ["--sizes", "3", "--families", "chain", "--out", str(out)]
    subprocess.run(command, check=True, capture_output=True)
    table = out.read_text()
    assert "| chain-3 | 3 | 8 |" in table and "| complete-3 | 3 | 16 |" in table
    assert "bytes per transition" in table and (tmp_path / "scaling.png").exists()


def test_critic_hops_benchmark_times_the_views_of_each_k():
    """|V| of each K on the directed chain is K + 1 agents (self and K ancestors), all 20."""
    module = load_script("benchmarks/critic_hops.py")
    result = module.measure("chain-20", budget=0.01)
    assert [(r["hops"], r["critic_slots"]) for r in result["rows"]] == [
        ("0", 1), ("1", 2), ("2", 3), ("4", 5), ("all", 20)
    ]  # fmt: skip
    assert all(r["update_ms"] > 0 for r in result["rows"])
    assert "| chain-20 | 20 | all | 20 |" in module.report([result])


def test_freed_memory_benchmark_measures_each_call_and_reports_the_ratio(monkeypatch):
    monkeypatch.setenv("MAD3PG_KEEP_FREED_MEMORY", "1")  # restored after the child's setting
    module = load_script("benchmarks/freed_memory.py")
    row = module.measure("paper-n3", "default")
    assert set(row) == {f"{q}_{u}" for q in ("env_step", "act", "update") for u in ("ms", "faults")}
    assert all(row[f"{q}_ms"] > 0 for q in ("env_step", "act", "update"))
    graphs, modes = (("paper-n3", 3), ("grid-10x10", 100)), ("default", "kept")
    rows = [{"graph": g, "agents": n, "mode": m, **{k: 2.0 if m == "kept" else 4.0 for k in row}}
            for g, n in graphs for m in modes]  # fmt: skip
    runs = [{"mode": m, "wall_s": w, "faults": 9, "peak_mb": 1, "tracking_reward": -0.1}
            for m, w in (("default", 10.0), ("kept", 8.0))]  # fmt: skip
    text = module.report(rows, runs, "a machine")
    assert "| grid-10x10 | 100 | act | 4.0 | 2.0 | 0.50× | 4 | 2 |" in text
    assert "10.0 s default, 8.0 s kept (0.80×)" in text


def test_shared_runs_quick_run_writes_its_table(tmp_path):
    out = tmp_path / "shared.md"
    command = [sys.executable, str(ROOT / "benchmarks" / "shared_runs.py"), "--quick"]
    subprocess.run([*command, "--out", str(out)], check=True, capture_output=True)
    table = out.read_text()
    assert "| per-agent | paper-n3 | 20 |" in table and "| shared | grid-10x10 | 20 |" in table
    assert "| paper-n3 | 3 |" in table and (tmp_path / "shared.json").exists()


def test_shared_runs_counts_an_updates_flops_as_the_hand_count_does():
    """The per-agent count against ``train_throughput.update_flops``'s hand count of the
    matmuls (element-wise work is not counted by either). The shared learner reads 1024
    agent-transitions, the per-agent one 1024 × N."""
    module = load_script("benchmarks/shared_runs.py")
    hand = load_script("benchmarks/train_throughput.py")
    n3, grid = module.update_flops("paper-n3"), module.update_flops("grid-4x5")
    # paper-n3: D = 8 (self and 1 neighbour or the target); critics read V = 2 agents' o, a
    by_hand = hand.update_flops(3, 8, 2, 2 * (8 + 2)) / 1e9
    assert n3["per_agent"]["gflop"] == pytest.approx(by_hand, rel=1e-3)
    assert (n3["shared"]["joint_batch"], grid["shared"]["joint_batch"]) == (342, 52)  # ⌈1024 / N⌉
    assert grid["shared"]["gflop"] < 0.5 * grid["per_agent"]["gflop"]


def test_a_scaled_time_over_its_goal_settles_nothing():
    met = load_script("benchmarks/shared_runs.py").met_text
    assert (met(80.0, 90.0, True), met(95.0, 90.0, False)) == ("yes", "no")
    assert met(2373.0, 900.0, True) == "unknown (an upper bound)" and met(1.0, None, False) == "–"
