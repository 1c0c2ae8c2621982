"""The learner preset ``tuned`` (issue 12): it resolves to the values the README documents, an
explicit flag overrides it, it is refused where it does not apply, and the reproduction runs
and reports it as rows of its own."""

import json

import pytest

from mad3pg.algorithms.presets import preset_of
from mad3pg.cli import main
from mad3pg.reproduce.aggregate import marl_eval_json, marl_eval_problems, read_runs
from mad3pg.reproduce.grid import PRESETS, grid
from mad3pg.reproduce.report import TUNED_PANEL, write_report
from mad3pg.reproduce.runner import run_config
from mad3pg.training.config import config_from_options
from tests.test_reproduce import _fake_run

# restated from the README's "Beyond the paper: --preset tuned" (not read from the code)
DOCUMENTED = {"lr_actor": 1e-3, "lr_critic": 1e-3, "critic_layer_norm": True,
              "learning_starts": 6400, "random_start": True, "critic_warmup": 750}  # fmt: skip


def _printed_config(capsys, *flags) -> dict:
    assert main(["train", *flags, "--print-config"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("algo", ["mad3pg", "maddpg", "ddpg"])
def test_the_preset_resolves_to_the_documented_values(algo, capsys):
    faithful = _printed_config(capsys, "--algo", algo)["learner"]
    tuned = _printed_config(capsys, "--algo", algo, "--preset", "tuned")["learner"]
    assert {k: tuned[k] for k in DOCUMENTED} == DOCUMENTED
    assert {k: v for k, v in tuned.items() if k not in DOCUMENTED} == {
        k: v for k, v in faithful.items() if k not in DOCUMENTED
    }  # nothing else changes
    assert faithful["lr_actor"] == 0.01  # the paper's Table 2 default is left alone


def test_an_explicit_flag_overrides_the_preset(capsys, tmp_path):
    learner = _printed_config(capsys, "--preset", "tuned", "--lr-critic", "0.005")["learner"]
    assert learner["lr_critic"] == 0.005 and learner["lr_actor"] == DOCUMENTED["lr_actor"]
    config_file = tmp_path / "c.yaml"
    config_file.write_text("preset: tuned\nlr_actor: 0.002\n")
    learner = _printed_config(capsys, "--config", str(config_file))["learner"]
    assert learner["lr_actor"] == 0.002 and learner["lr_critic"] == DOCUMENTED["lr_critic"]


def test_the_preset_is_refused_where_it_does_not_apply(capsys, tmp_path):
    assert main(["train", "--algo", "ppo", "--preset", "tuned", "--print-config"]) == 2
    assert "applies to mad3pg, maddpg, ddpg, not ppo" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        config_from_options({}, preset="fast")
    with pytest.raises(SystemExit):
        main(["train", "--preset", "fast"])
    out = tmp_path / "run"
    assert main(["train", "--resume", "--out", str(out), "--preset", "tuned"]) == 2
    assert "drop --preset" in capsys.readouterr().err and not out.exists()


def test_the_tuned_grid_is_the_ddpg_family_with_the_preset_beside_the_faithful_runs():
    preset = PRESETS["tuned"]
    specs = grid(preset.tables, preset.seeds, preset.rewards, preset.graphs,
                 preset.table4_methods, preset.table3_methods, preset.learner_preset)  # fmt: skip
    learners = [s for s in specs if s.algo not in ("consensus", "mpc")]
    assert len(learners) == 5 * 3 * 5  # paper-n3 POSG and A1-A4, three methods, five seeds
    assert {s.algo for s in learners} == {"mad3pg", "maddpg", "ddpg"}
    assert specs[0].name == "paper-n3__private__mad3pg-tuned__seed0"
    config = run_config(specs[0], 25_000, None, "cpu")
    assert {k: getattr(config.learner, k) for k in DOCUMENTED} == DOCUMENTED
    assert preset_of(config.algo, config.to_dict()["learner"]) == "tuned"
    faithful = run_config(grid(("table3",), 1)[0], 25_000, None, "cpu")
    assert preset_of(faithful.algo, faithful.to_dict()["learner"]) is None


@pytest.mark.parametrize("algo", ["mad3pg", "maddpg", "ddpg"])
def test_a_partly_tuned_run_is_not_labelled_tuned(algo):
    # a run is "tuned" only if it holds every one of the preset's options: the faithful
    # learner with any single one of them, or with all of them but one, is not
    faithful = config_from_options({"algo": algo}).to_dict()["learner"]
    assert preset_of(algo, {**faithful, **DOCUMENTED}) == "tuned"
    for key, value in DOCUMENTED.items():
        assert preset_of(algo, {**faithful, key: value}) is None, key
        all_but_one = {**faithful, **DOCUMENTED, key: faithful[key]}
        assert faithful[key] != value and preset_of(algo, all_but_one) is None, key
    assert preset_of("ppo", {**faithful, **DOCUMENTED}) is None  # not a family it covers


def test_the_report_gives_tuned_runs_rows_and_a_marl_eval_block_of_their_own(tmp_path):
    for seed, (faithful, tuned) in enumerate([(-0.010, -0.004), (-0.030, -0.006)]):
        _fake_run(tmp_path, "mad3pg", "paper-n3", "private", seed, faithful, 1e-5, 100)
        _fake_run(tmp_path, "mad3pg", "paper-n3", "private", seed, tuned, 1e-5, 90,
                  learner=DOCUMENTED, name="mad3pg-tuned")  # fmt: skip
    for seed, tuned in enumerate([-0.005, -0.003]):
        _fake_run(tmp_path, "maddpg", "paper-n3", "private", seed, tuned, 1e-5, 90,
                  learner=DOCUMENTED, name="maddpg-tuned")  # fmt: skip
    runs = read_runs(tmp_path)
    assert sorted(r.method for r in runs) == ["mad3pg"] * 2 + ["mad3pg-tuned"] * 2 + [
        "maddpg-tuned"] * 2  # fmt: skip
    text = write_report(tmp_path).read_text()
    assert "| MAD3PG | -0.0200 ± 0.1271 |" in text  # t(0.975, 1)·0.01
    assert "| MAD3PG (tuned) | -0.0050 ± 0.0127 |" in text
    panel = text.split(f"### {TUNED_PANEL}")[1].split("##")[0].splitlines()
    assert "| P(MAD3PG > method) | P(MAD3PG (tuned) > method) |" in panel[2]
    rows = {line.split(" | ")[0][2:]: line.split(" | ")[-2:] for line in panel[4:] if line}
    # tuned MAD3PG {-0.004, -0.006} against tuned MADDPG {-0.005, -0.003}: 1 of 4 pairs won
    assert rows["MADDPG (tuned)"] == ["0.00", "0.25 |"]
    assert rows["MAD3PG (tuned)"] == ["0.00", "– |"] and rows["MAD3PG"] == ["–", "1.00 |"]
    blocks = marl_eval_json(runs)
    assert set(blocks) == {"mad3pg_tracking_table3", "mad3pg_tracking_tuned_table3"}
    assert marl_eval_problems(blocks) == []


def test_reproduce_with_the_tuned_preset_trains_tuned_runs_and_reports_them(tmp_path, capsys):
    out = tmp_path / "rep"
    argv = ["reproduce", "table3", "--preset", "tuned", "--seeds", "1", "--episodes", "20",
            "--num-envs", "10", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    names = sorted(p.name for p in (out / "runs").iterdir())
    assert names == ["paper-n3__private__consensus__seed0", "paper-n3__private__ddpg-tuned__seed0",
                     "paper-n3__private__mad3pg-tuned__seed0",
                     "paper-n3__private__maddpg-tuned__seed0",
                     "paper-n3__private__mpc__seed0"]  # fmt: skip
    learner = json.loads((out / "runs" / names[2] / "config.json").read_text())["learner"]
    assert {k: learner[k] for k in DOCUMENTED} == DOCUMENTED
    report = (out / "report.md").read_text()
    assert "| MAD3PG (tuned) |" in report and "| DDPG (tuned) |" in report


def test_a_tuned_method_with_no_task_in_common_gets_no_probability(tmp_path):
    _fake_run(tmp_path, "mad3pg", "paper-n3", "private", 0, -0.004, 1e-5, 90,
              learner=DOCUMENTED, name="mad3pg-tuned")  # fmt: skip
    _fake_run(tmp_path, "ddpg", "paper-n5-a1", "private", 0, -0.006, 1e-5, 90,
              learner=DOCUMENTED, name="ddpg-tuned")  # fmt: skip
    text = write_report(tmp_path).read_text()  # no "share no task" error from a partial grid
    panel = text.split(f"### {TUNED_PANEL}")[1].split("##")[0]
    assert "| DDPG (tuned) | 1 | -0.0060 | [-0.0060, -0.0060] | – |" in panel


def test_the_preset_is_described_by_its_family_and_values():
    from mad3pg.algorithms.presets import describe, preset_options

    assert describe("tuned") == (
        "mad3pg/maddpg/ddpg: lr_actor 0.001, lr_critic 0.001, critic_layer_norm True, "
        "learning_starts 6400, random_start True, critic_warmup 750"
    )
    with pytest.raises(ValueError) as error:
        preset_options("fast", "mad3pg")
    assert str(error.value) == "unknown preset 'fast'; choose one of tuned"
