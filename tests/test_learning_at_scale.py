"""experiments/learning_at_scale.py: its commands, the records it resumes from, its report."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


@pytest.fixture
def study(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location(
        "learning_at_scale", ROOT / "experiments" / "learning_at_scale.py"
    )
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)  # its dataclass looks itself up there
    spec.loader.exec_module(module)
    monkeypatch.setattr(module, "RECORDS", tmp_path / "records")
    monkeypatch.setattr(module, "PARKED", tmp_path / "parked")  # not the repository's archives
    monkeypatch.setattr(module, "LINEAR_LAWS", {
        "linear-law": tmp_path / "linear_laws.json",
        "linear-law-contacts": tmp_path / "linear_laws_contacts.json",
    })  # fmt: skip
    monkeypatch.setattr(module, "HOPS_BENCHMARK", tmp_path / "critic_hops.json")
    return module


def test_each_cell_gets_its_budget(study, tmp_path):
    shared = study.train_command(study.Run("grid-10x10", "shared-mad3pg", 1), tmp_path / "x")
    assert shared[shared.index("--episodes") + 1] == "10000" and "--share-params" in shared
    assert shared[shared.index("--seed") + 1] == "1" and shared[-1] == str(tmp_path / "x")
    small = study.train_command(study.Run("tree-10", "shared-mad3pg", 0), tmp_path / "x")
    assert small[small.index("--episodes") + 1] == "25000"
    mpc = study.train_command(study.Run("geometric-50", "mpc", 0), tmp_path / "x")
    assert mpc[mpc.index("--final-eval-episodes") + 1] == "200"
    names = [r.name for r in sorted(study.study(), key=study.priority)]
    assert names[0] == "paper-n3__random__s0" and names.index("grid-10x10__mpc__s0") < names.index(
        "paper-n3__shared-mad3pg__s1"
    )  # every seed 0 before any seed 1
    assert names[-1] == "geometric-100__shared-mad3pg-neighbourhood__s2"  # a probe's seed 2
    assert names.index("grid-4x5__shared-mad3pg-kall__s2") < names.index(
        "paper-n3__shared-mad3pg-neighbourhood__s1"
    )
    assert "paper-n3__residual-ppo__s0" in names and "paper-n3__residual-ppo__s1" not in names
    # the cells, all seeds, before the rest: its learners on its graphs (grid-4x5 is
    # in its K sweep alone), then the best learner's seeds, then the probes
    assert (
        names.index("grid-4x5__shared-mad3pg-kall__s2")
        < names.index("grid-4x5__shared-ppo__s0")
        < names.index("grid-5x10__residual-ppo-tuned-law-quiet__s1")
    )
    assert names.index("geometric-100__shared-ppo__s2") < names.index("tree-10__residual-ppo__s0")
    assert names.index("geometric-100__shared-ppo__s0") < names.index("chain-20__shared-ppo__s1")


def test_the_contact_law_residual_alone_is_shorter_at_n_100(study):
    def budget(graph: str, method: str) -> int:
        return study.episodes(study.Run(graph, method, 0))

    contact = "residual-ppo-contact-law-quiet"
    assert budget("geometric-100", contact) == budget("grid-10x10", contact) == 2000
    assert budget("geometric-50", contact) == 5000 and budget("grid-4x5", contact) == 25000
    assert budget("geometric-100", "residual-ppo-tuned-law-quiet") == 5000


def test_the_ddpg_family_updates_more_often_from_n_50(study, tmp_path):
    def rate(graph, method):
        command = study.train_command(study.Run(graph, method, 0), tmp_path / "x")
        assert command.count("--update-every") <= 1
        return command[command.index("--update-every") + 1] if "--update-every" in command else None

    assert rate("grid-5x10", "shared-mad3pg") == "40" == rate("geometric-100", "residual-mad3pg")
    assert rate("grid-4x5", "shared-mad3pg") is None and rate("grid-10x10", "shared-ppo") is None
    assert rate("grid-10x10", "shared-mad3pg-u100") == "100"  # its first runs, as they ran
    ppo = study.train_command(study.Run("geometric-50", "residual-ppo", 2), tmp_path / "x")
    assert ppo[ppo.index("--episodes") + 1] == "5000"
    local = study.train_command(study.Run("grid-5x10", "shared-ppo-neighbourhood", 0), Path("x"))
    assert local.count("--reward") == 1 and local[local.index("--reward") + 1] == "neighbourhood"
    assert ppo[ppo.index("--reward") + 1] == "private"  # the study's POSG otherwise
    names = {run.name for run in study.study()}
    assert "grid-5x10__shared-mad3pg-u100__s0" in names
    assert "tree-10__shared-mad3pg-u100__s0" not in names


def test_a_random_record_counts_as_done_and_the_report_reads_the_yardsticks(study):
    run = study.Run("paper-n3", "random", 0)
    study.execute(run, Path("unused"))
    result = study.finished(run.name)
    assert result["episodes"] == 1000 and result["tracking_reward"] < -0.01
    for method, reward in (("consensus", -0.005), ("mpc", -0.004)):
        record = study.RECORDS / f"paper-n3__{method}__s0"
        record.mkdir(parents=True)
        (record / "eval.json").write_text(
            json.dumps({"tracking_reward": reward, "wall_seconds": 2})
        )
    report = study.report()
    ratio = result["tracking_reward"] / -0.005
    share = (result["tracking_reward"] + 0.005) / 0.001
    assert f"| paper-n3 | 3 | random policy | 1 | {result['tracking_reward']:.4f} (n=1) |" in report
    assert f"| {ratio:.2f} | {share:.2f} | 0 |" in report
    assert (
        "| paper-n3 | 3 | MPC (full information) | 1 | -0.0040 (n=1) | – | 0.80 | 1.00 | 2 |"
        in report
    )
    to_do = len(study.study()) - 3  # all but the three records above
    next_up = (  # yardsticks first
        "paper-n3__consensus-tuned__s0, paper-n3__consensus-contacts__s0, paper-n5-a1__random__s0, "
    )
    # 2 learners × 8 graphs × 3 seeds, and K ∈ {0, 2, 4, all} × 3 seeds on chain-20 and
    # grid-4x5, with K = 1 on grid-4x5 (on chain-20 it is among the first 48)
    asked = "75 of them cells the issue asks for"
    assert f"Runs still to do: {to_do}, {asked}" in report and f"next: {next_up}" in report
    assert "| linear local law" not in report  # no search on record
    study.LINEAR_LAWS["linear-law"].write_text(
        json.dumps({"searches": {"paper-n3": {"best_eval": -0.0045, "wall_seconds": 60}}})
    )
    row = "| linear local law, CEM-trained (`linear_laws.py`) | 1 | -0.0045 (n=1) | – |"
    assert f"{row} 0.90 | 0.50 | 60 |" in study.report()  # −0.0045 ÷ −0.005; half the margin


def test_the_k_sweep_runs_on_its_two_graphs_and_is_tabulated_by_k(study):
    sweep = [r for r in study.study() if r.method in study.HOPS]
    assert {r.graph for r in sweep} == {"chain-20", "grid-4x5"} and len(sweep) == 2 * 4 * 3
    command = study.train_command(study.Run("chain-20", "shared-mad3pg-kall", 2), Path("x"))
    assert command[command.index("--critic-hops") + 1] == "all"
    for method, reward in (("shared-mad3pg-k0", -0.01), ("shared-mad3pg", -0.008)):
        record = study.RECORDS / f"chain-20__{method}__s0"
        record.mkdir(parents=True)
        (record / "eval.json").write_text(json.dumps({"tracking_reward": reward}))
    assert "| chain-20 | -0.0100 (n=1) | -0.0080 (n=1) | – | – | – |" in study.report()
    best = {"tracking_reward": -0.009, "policy_episode": 3000}
    (study.RECORDS / "chain-20__shared-mad3pg-k0__s0" / "best_snapshot.json").write_text(
        json.dumps(best)
    )
    assert "| chain-20, best snapshot | -0.0090 | – | – | – | – |" in study.report()


def test_the_tuned_law_takes_the_best_gains_of_its_search(study, monkeypatch, tmp_path):
    """K_p = 0.25 is far too soft on paper-n3 (results/consensus_gains.md), so the search
    keeps K_p = 4; the command passes its gains on, and the record keeps the search."""
    monkeypatch.setattr(study, "TUNING_GAINS_P", (0.25, 4.0))
    monkeypatch.setattr(study, "TUNING_GAINS_D", (1.0,))
    monkeypatch.setattr(study, "TUNING_STARTS", 20)
    gains = study.tuned_gains("paper-n3")
    assert (gains["gain_p"], gains["gain_d"]) == (4.0, 1.0) and len(gains["grid"]) == 2
    assert gains["grid"][0]["tracking_reward"] > gains["grid"][1]["tracking_reward"]
    command = study.train_command(study.Run("paper-n3", "consensus-tuned", 0), tmp_path, gains)
    assert command[command.index("--gain-p") + 1] == "4.0" and "--algo" in command


def test_levelling_off_finds_the_best_evaluation_and_the_first_close_to_it(study):
    curve = [(1000, -0.010), (2000, -0.0062), (3000, -0.0070), (4000, -0.0060), (5000, -0.0061)]
    assert study.levelling_off(curve) == (4000, 2000)  # -0.0062 ≥ 1.05 × -0.0060 = -0.0063
    assert study.levelling_off(curve, within=0.01) == (4000, 4000)


def test_only_refuses_names_outside_the_study():
    command = [sys.executable, str(ROOT / "experiments" / "learning_at_scale.py")]
    done = subprocess.run(
        [*command, "--only", "paper-n3__nope__s0"], capture_output=True, text=True
    )
    assert done.returncode == 2 and "not runs of the study: paper-n3__nope__s0" in done.stderr


def test_a_yardstick_level_on_the_periodic_starts_reads_their_episodes(study):
    """The curves figure draws the law on the starts the periodic evaluations use (the first
    of the final ones), not on all 1000."""
    for seed, episodes in ((0, [-1.0, -3.0, -8.0]), (1, [-2.0, -4.0, -9.0])):
        record = study.RECORDS / f"grid-4x5__shared-mad3pg-k0__s{seed}"
        record.mkdir(parents=True)
        (record / "eval.json").write_text(
            json.dumps({"tracking_reward": sum(episodes) / 3, "episode_rewards": episodes})
        )
    assert study.mean_reward("grid-4x5", "shared-mad3pg-k0", first=2) == pytest.approx(-2.5)
    assert study.mean_reward("grid-4x5", "shared-mad3pg-k0") == pytest.approx(-27 / 6)


def test_the_best_snapshot_is_tabulated_beside_the_final_policy(study, tmp_path, monkeypatch):
    def record(name, result, best=None):
        folder = study.RECORDS / name
        folder.mkdir(parents=True)
        (folder / "eval.json").write_text(json.dumps(result))
        if best is not None:
            (folder / "best_snapshot.json").write_text(json.dumps(best))

    record("grid-4x5__consensus__s0", {"tracking_reward": -0.02})
    final = {"tracking_reward": -0.025, "wall_seconds": 9}
    record("grid-4x5__shared-mad3pg__s0", final,
           {"tracking_reward": -0.018, "policy_episode": 16000})  # fmt: skip
    row = "| grid-4x5 | MAD3PG, shared (tuned) | 1 | -0.0250 | 1.25 | -0.0180 | 0.90 | 16,000 |"
    assert row in study.report()
    # a local folder of another run than the record's (its final evaluation differs) is left
    run = study.Run("grid-4x5", "shared-mad3pg", 0)
    (tmp_path / "runs" / run.name / "policies").mkdir(parents=True)
    (tmp_path / "runs" / run.name / "eval.json").write_text(json.dumps({"tracking_reward": -1}))
    (study.RECORDS / run.name / "best_snapshot.json").unlink()
    monkeypatch.setattr(study, "run_cli", lambda *a: pytest.fail("chose from another run"))
    study.best_snapshot(run, tmp_path / "runs")
    assert study.chosen_snapshot(run) is None


def test_the_chosen_snapshot_is_kept_as_a_policy_file_with_its_config(study, tmp_path):
    import torch

    run = study.Run("grid-4x5", "shared-mad3pg", 0)
    final = {"tracking_reward": -0.025}
    (study.RECORDS / run.name).mkdir(parents=True)
    (study.RECORDS / run.name / "eval.json").write_text(json.dumps(final))
    best = {"tracking_reward": -0.018, "policy_episode": 2000,
            "selection": {"best_episode": 2000}}  # fmt: skip
    (study.RECORDS / run.name / "best_snapshot.json").write_text(json.dumps(best))
    folder = tmp_path / "runs" / run.name
    (folder / "policies").mkdir(parents=True)
    (folder / "eval.json").write_text(json.dumps(final))
    (folder / "config.json").write_text(json.dumps({"seed": 0}))
    for episode in (1000, 2000, 3000):
        state = {"episode": episode, "actor.w": torch.full((2,), float(episode))}
        torch.save(state, folder / "policies" / f"episode_{episode:06d}.pt")
    study.best_snapshot(run, tmp_path / "runs")
    kept = torch.load(study.RECORDS / run.name / "best_actor.pt", weights_only=True)
    assert kept["episode"] == 2000 and kept["actor.w"].tolist() == [2000.0, 2000.0]
    assert kept["config"] == {"seed": 0}  # self-contained, as the record's actor.pt


def test_best_snapshots_transfer_beside_those_trained_there_on_the_same_starts(study, monkeypatch):
    commands = []
    monkeypatch.setattr(study, "run_cli", lambda command, name: commands.append(command))
    source = study.RECORDS / "grid-5x10__shared-mad3pg__s0"
    source.mkdir(parents=True)
    assert study.best_transfer_section() == []  # no best snapshot kept: nothing is run
    assert commands == []
    (source / "best_actor.pt").write_bytes(b"")
    study.transfer("shared-mad3pg", "grid-5x10", 0, "grid-10x10", best=True)
    policy, target = commands[0][2], commands[0][commands[0].index("--topology") + 1]
    assert policy.endswith("grid-5x10__shared-mad3pg__s0/best_actor.pt") and target == "grid-10x10"
    assert commands[0][commands[0].index("--episodes") + 1] == "200"
    cached = (
        study.RECORDS.parent
        / "transfer"
        / "grid-5x10__shared-mad3pg__s0__best__on__grid-10x10.json"
    )
    cached.parent.mkdir()
    cached.write_text(json.dumps({"tracking_reward": -0.031}))
    native = study.RECORDS / "grid-10x10__shared-mad3pg__s0"
    native.mkdir()
    (native / "eval.json").write_text(json.dumps({"tracking_reward": -0.05}))
    rewards = [-0.02] * 200 + [-1.0] * 800  # the transfer's 200 starts are the first 200
    (native / "best_snapshot.json").write_text(json.dumps({"episode_rewards": rewards}))
    law = study.RECORDS / "grid-10x10__consensus__s0"
    law.mkdir()
    (law / "eval.json").write_text(json.dumps({"episode_rewards": [-0.03] * 200 + [-9.0] * 800}))
    lines = study.best_transfer_section()
    assert "| consensus law | (each graph itself) | – | -0.0300 | – |" in lines
    assert "| MAD3PG, shared (tuned) | grid-5x10 | 0 | -0.0310 | – |" in lines
    assert "| MAD3PG, shared (tuned) | (each graph itself) | – | -0.0200 | – |" in lines


def test_the_residual_on_the_tuned_law_starts_at_the_graphs_tuned_gains(study, tmp_path):
    run = study.Run("grid-5x10", "residual-ppo-tuned-law", 0)
    with pytest.raises(RuntimeError, match="grid-5x10__consensus-tuned__s0 first"):
        study.train_command(run, tmp_path / "x")
    tuned = study.RECORDS / "grid-5x10__consensus-tuned__s0"
    tuned.mkdir(parents=True)
    (tuned / "gains.json").write_text(json.dumps({"gain_p": 1.5, "gain_d": 0.125}))
    contacts = study.RECORDS / "grid-5x10__consensus-contacts__s0"
    contacts.mkdir(parents=True)
    (contacts / "gains.json").write_text(
        json.dumps({"gain_p": 2.0, "gain_d": 0.25, "contact_compensation": 1.0})
    )
    law = study.train_command(study.Run("grid-5x10", "consensus-contacts", 0), tmp_path / "x",
                              json.loads((contacts / "gains.json").read_text()))  # fmt: skip
    assert law[law.index("--contact-compensation") + 1] == "1.0"
    on_it = study.train_command(study.Run("grid-5x10", "residual-ppo-contact-law-quiet", 0),
                                tmp_path / "x")  # fmt: skip
    assert on_it[on_it.index("--law-gain-p") + 1] == "2.0"
    assert on_it[on_it.index("--law-contact-compensation") + 1] == "1.0"
    command = study.train_command(run, tmp_path / "x")
    assert "--law-contact-compensation" not in command
    assert command[command.index("--law-gain-p") + 1] == "1.5"
    assert command[command.index("--law-gain-d") + 1] == "0.125"
    assert "--residual-law" in command and command[command.index("--episodes") + 1] == "5000"
    assert set(study.LEARNERS) - set(study.HOPS) <= set(study.ROWS)  # each has its table row
    assert command[command.index("--checkpoint-every") + 1] == "1000"  # PPO's, small
    mad3pg = study.train_command(study.Run("grid-5x10", "shared-mad3pg", 0), tmp_path / "x")
    assert "--checkpoint-every" not in mad3pg  # a replay buffer in each: the default 5,000


def test_the_goals_are_read_off_the_records(study, monkeypatch):
    monkeypatch.setattr(study, "PER_AGENT", {})  # the committed per-agent runs left out

    def record(name, **result):
        (study.RECORDS / name).mkdir(parents=True)
        (study.RECORDS / name / "eval.json").write_text(json.dumps(result))

    for method, reward in (("consensus", -0.005), ("mpc", -0.004), ("shared-ppo", -0.0048),
                           ("residual-ppo", -0.0044)):  # fmt: skip
        record(f"paper-n3__{method}__s0", tracking_reward=reward)
    for method, reward in (("consensus", -0.02), ("mpc", -0.01), ("shared-mad3pg", -0.019)):
        record(f"tree-10__{method}__s0", tracking_reward=reward)
    for method, reward in (("consensus", -0.02), ("mpc", -0.01), ("consensus-tuned", -0.017),
                           ("residual-ppo-tuned-law-quiet", -0.0166)):  # fmt: skip
        record(f"grid-4x5__{method}__s0", tracking_reward=reward)
    study.LINEAR_LAWS["linear-law-contacts"].write_text(
        json.dumps({"searches": {"tree-10": {"best_eval": -0.012, "wall_seconds": 60}}})
    )
    lines = study.goals_section()
    # the better RL policy of the two, 0.88 of the law and (−0.0044 + 0.005) / 0.001 = 0.6;
    # started at the consensus law, so all its 12% is learned
    assert (
        "| paper-n3 | PPO, shared, residual on the law | 1 | 0.88 | 0.60 | – | yes | +12.00% "
        "| – | – | – | – | – | – |" in lines
    )
    # the contact linear law: −0.012 ÷ −0.02 = 0.60, (−0.012 + 0.02) / 0.01 = 0.80 of the margin
    tree = (
        "| tree-10 | MAD3PG, shared (tuned) | 1 | 0.95 | 0.10 | – | no | – | – | – | – | – | 0.60 "
    )
    assert f"{tree}| 0.80 |" in lines
    assert any("answering the contacts takes: 0.80 (tree-10)" in line for line in lines)
    # started at the tuned law: 1 − 0.0166 / 0.017 = 2.35% learned of its 17%
    quiet = study.LABELS["residual-ppo-tuned-law-quiet"]
    no_laws = "| – | – | – | – | – | – |"
    assert f"| grid-4x5 | {quiet} | 1 | 0.83 | 0.34 | – | yes | +2.35% {no_laws}" in lines
    assert any(
        "on 2 of 3 graphs (paper-n3, grid-4x5)" in line and "0.60 (paper-n3" in line
        for line in lines
    )
    assert not any("grid-5x10" in line for line in lines)  # no transfer measured: no table

    cached = study.RECORDS.parent / "transfer" / "grid-5x10__shared-ppo__s0__on__grid-10x10.json"
    cached.parent.mkdir()
    cached.write_text(json.dumps({"tracking_reward": -0.0327}))
    # trained there: scored on the transfer's starts, the first 200
    rewards = [-0.03] * 200 + [-9.0] * 800
    record("grid-10x10__shared-ppo__s0", episode_rewards=rewards, tracking_reward=-7.206)
    for method, reward in (("k0", -0.01), ("", -0.008), ("k2", -0.0078), ("k4", -0.0076)):
        record(f"chain-20__shared-mad3pg{'-' * bool(method)}{method}__s0", tracking_reward=reward)
    lines = study.goals_section()
    assert "| PPO, shared | 1 | -0.0327 | -0.0300 | 1.09 | yes |" in lines
    # best K = 4; K = 2 is within 5% of it (−0.0078 ≥ 1.05 × −0.0076), K = 1 is not
    kappa = "- chain-20: best at K = 4; within 5% of it from K = 2 (K measured: 0, 1, 2, 4)"
    assert f"{kappa}." in lines
    # with every K's best snapshot: K = 1's is best, and K = 0's (−0.0062) within 5% of it
    for method, reward in (("k0", -0.0062), ("", -0.006), ("k2", -0.0064), ("k4", -0.0061)):
        folder = study.RECORDS / f"chain-20__shared-mad3pg{'-' * bool(method)}{method}__s0"
        best = {"tracking_reward": reward, "policy_episode": 3000}
        (folder / "best_snapshot.json").write_text(json.dumps(best))
    snapshots = "best snapshots: best at K = 1; within 5% of it from K = 0."
    assert f"{kappa}; {snapshots}" in study.goals_section()


def test_the_paired_share_is_scored_on_the_mpcs_starts_with_each_start_averaged_over_seeds(
    study, monkeypatch
):
    monkeypatch.setattr(study, "PER_AGENT", {})
    episodes = {"consensus__s0": [-0.03, -0.02, -0.02, -5.0], "mpc__s0": [-0.01] * 3,
                "shared-ppo__s0": [-0.02, -0.01, -0.015, -9.0],
                "shared-ppo__s1": [-0.02, -0.01, -0.005, -9.0]}  # fmt: skip
    for name, rewards in episodes.items():
        (study.RECORDS / f"grid-5x10__{name}").mkdir(parents=True)
        record = {"tracking_reward": sum(rewards) / len(rewards), "episode_rewards": rewards}
        (study.RECORDS / f"grid-5x10__{name}" / "eval.json").write_text(json.dumps(record))
    # on the MPC's 3 starts: PPO's per-start means −0.02, −0.01, −0.01 (sum −0.04), the law's
    # sum −0.07, the MPC's −0.03: (−0.04 + 0.07) / (−0.03 + 0.07) = 0.75
    share, low, high = study.paired_share("grid-5x10", "shared-ppo")
    assert share == pytest.approx(0.75)
    assert low <= share <= high
    assert study.paired_share("grid-5x10", "shared-mad3pg") is None  # no record
    row = next(line for line in study.goals_section() if line.startswith("| grid-5x10 |"))
    # unpaired, over all 4 starts: seeds −9.045/4 and −9.035/4 against the law's −5.07/4
    assert row.startswith("| grid-5x10 | PPO, shared | 2 | 1.78 |")
    assert f"| {share:.2f} ({low:.2f} to {high:.2f}) |" in row
    for name, changed in (("shared-mad3pg__s0", {"episode_rewards": [-0.02] * 2}),  # too few
                          ("shared-ppo-quiet__s0", {"seed": 7})):  # other starts  # fmt: skip
        (study.RECORDS / f"grid-5x10__{name}").mkdir()
        record = {"tracking_reward": -0.02, "episode_rewards": [-0.02] * 4, **changed}
        (study.RECORDS / f"grid-5x10__{name}" / "eval.json").write_text(json.dumps(record))
        assert study.paired_share("grid-5x10", name.split("__")[0]) is None


def test_the_residual_on_the_linear_law_starts_at_its_searched_gains(study, tmp_path):
    """The residual on the CEM-trained contact law reads its gains from linear_laws.py's
    search on the graph, trains the short budget from N = 50 on, and is refused without one."""
    run = study.Run("geometric-50", "residual-ppo-linear-contact-law-quiet", 0)
    with pytest.raises(RuntimeError, match="no search on geometric-50"):
        study.train_command(run, tmp_path / "x")
    gains = [2.5, 0.25, 2.0, 2.0, 0.25, -2.0, 0.0, 0.75]
    study.LINEAR_LAWS["linear-law-contacts"].write_text(
        json.dumps({"searches": {"geometric-50": {"best_gains": gains}}})
    )
    command = study.train_command(run, tmp_path / "x")
    assert "--law-linear-gains=2.5,0.25,2.0,2.0,0.25,-2.0,0.0,0.75" in command
    assert command[command.index("--episodes") + 1] == "2000" and "--law-gain-p" not in command
    assert study.start_law(run.method) == "linear-law-contacts"
    assert study.episodes(study.Run("grid-4x5", run.method, 0)) == 25_000


def test_the_linear_laws_transfer_goal_reads_their_searches(study):
    assert study.linear_transfer_lines() == []  # no search on record
    study.LINEAR_LAWS["linear-law-contacts"].write_text(json.dumps({
        "searches": {"grid-10x10": {"best_eval": -0.025}},
        "transfer": {"grid-5x10->grid-10x10": -0.028},
    }))  # fmt: skip
    # −0.028 / −0.025 = 1.12: outside 10%
    (line,) = study.linear_transfer_lines()[1:]
    assert "from grid-5x10 -0.0280, searched on grid-10x10 -0.0250" in line
    assert line.endswith("ratio 1.12: within 10% no.")
    assert study.transfer_goal_lines()[-1] == line  # no RL transfer on record: the law alone


def test_no_report_runs_and_records_but_draws_nothing(study, tmp_path, monkeypatch):
    """A driver in a worktree (``--no-report``) runs its list and leaves the report alone;
    ``--report-only`` with it is refused before anything runs."""
    report = tmp_path / "learning_at_scale.md"
    monkeypatch.setattr(study, "REPORT", report)
    ran = []
    monkeypatch.setattr(study, "execute", lambda run, runs: ran.append(run.name))
    name = "paper-n3__random__s0"
    argv = ["learning_at_scale.py", "--jobs", "1", "--runs", str(tmp_path / "runs"), "--only", name]
    monkeypatch.setattr("sys.argv", [*argv, "--no-report"])
    study.main()
    assert ran == [name] and not report.exists()
    monkeypatch.setattr("sys.argv", [*argv, "--no-report", "--report-only"])
    with pytest.raises(SystemExit):
        study.main()
    assert ran == [name]


def test_park_refuses_before_writing_and_parked_runs_go_first(study, tmp_path, monkeypatch, capsys):
    """``--park`` checks every name (in the study, unfinished, with a checkpoint in RUNS)
    before packing any; a parked run is run first, as a run begun on this machine is."""
    runs, first, second = tmp_path / "runs", "tree-10__shared-ppo__s1", "tree-10__shared-ppo__s2"
    (study.RECORDS / "tree-10__shared-ppo__s0").mkdir(parents=True)
    (study.RECORDS / "tree-10__shared-ppo__s0" / "eval.json").write_text('{"tracking_reward": -1}')
    (runs / first).mkdir(parents=True)
    (runs / first / "checkpoint.pt").write_bytes(b"")
    base = ["learning_at_scale.py", "--runs", str(runs), "--park"]
    for names, reason in (([first, "paper-n3__nope__s0"], "not runs of the study"),
                          ([first, "tree-10__shared-ppo__s0"], "finished"),
                          ([first, second], f"no checkpoint in {runs} for: {second}")):  # fmt: skip
        monkeypatch.setattr("sys.argv", [*base, *names])
        with pytest.raises(SystemExit):
            study.main()
        assert reason in capsys.readouterr().err and not (tmp_path / "parked").exists()
    ran = []
    monkeypatch.setattr(study, "execute", lambda run, runs: ran.append(run.name))
    (tmp_path / "parked").mkdir()
    (tmp_path / "parked" / f"{second}.tar.gz").write_bytes(b"")
    only = ["--only", "paper-n3__random__s0", second]
    monkeypatch.setattr("sys.argv", ["x", "--jobs", "1", "--runs", str(tmp_path / "r"), *only,
                                     "--no-report"])  # fmt: skip
    study.main()
    assert ran == [second, "paper-n3__random__s0"]
