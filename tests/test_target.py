"""Target motions own their options: a motion defined here, in one class, gets its config
options and command-line flags and runs; the committed records' flat keys still load."""

import json
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

from mad3pg.cli import build_parser, main
from mad3pg.env.target import TARGET_MOTIONS, SpeedParams, TargetMotion
from mad3pg.env.tracking import TrackingConfig, TrackingEnv
from mad3pg.options import require_positive
from mad3pg.training.config import TrainConfig

RESULTS = Path(__file__).resolve().parents[1] / "results"


@pytest.fixture
def spiral():
    """A motion defined in this file alone: it spirals out from its start."""

    class Spiral(TargetMotion, name="spiral"):
        """Turns at ``target_spin`` rad/s while moving at ``target_speed``."""

        @dataclass(frozen=True)
        class Params(SpeedParams):
            target_spin: float = 2.0
            """Turn rate in rad/s."""

            def __post_init__(self) -> None:
                super().__post_init__()
                require_positive(self, ("target_spin",))

        def reset(self, rng, pos, vel) -> None:
            super().reset(rng, pos, vel)
            self.heading = torch.zeros(pos.shape[1])

        def step(self, rng, pos, vel, t) -> None:
            self.heading = self.heading + self.params.target_spin * self.dt
            direction = torch.stack((self.heading.cos(), self.heading.sin()))
            vel.copy_(self.params.target_speed * direction)
            pos.add_(vel, alpha=self.dt)

    yield Spiral
    del TARGET_MOTIONS["spiral"]  # the registry is global: leave the other tests' as it was


def test_a_new_motion_gets_its_options_and_runs(spiral):
    env = TrackingEnv("paper-n3", num_envs=4, target="spiral", target_spin=1.5)
    assert env.config.target_params == spiral.Params(target_speed=0.5, target_spin=1.5)
    env.reset(seed=0)
    for _ in range(3):
        env.step(torch.zeros(4, 3, 2))
    heading = torch.atan2(env.vel[:, 3, 1], env.vel[:, 3, 0])
    torch.testing.assert_close(heading, torch.full((4,), 3 * 1.5 * 0.1))
    with pytest.raises(ValueError, match="option target_spin must be positive"):
        TrackingConfig.from_options(target="spiral", target_spin=0.0)
    with pytest.raises(ValueError, match="option target_spin must be float"):  # typed without
        TrackingConfig.from_options(target_spin="fast")  # `from __future__ import annotations`
    with pytest.raises(ValueError, match="unknown option 'target_spn'"):
        TrackingConfig.from_options(target_spn=1.0)


def test_a_new_motion_gets_its_flags(spiral, capsys):
    help_text = build_parser("train")._subparsers._group_actions[0].choices["train"].format_help()
    flat = " ".join(help_text.split())
    assert "--target-spin TARGET_SPIN Turn rate in rad/s. (default: spiral: 2.0)" in flat
    argv = ["train", "--target", "spiral", "--target-spin", "3", "--episodes", "8"]
    assert main([*argv, "--print-config"]) == 0
    env = json.loads(capsys.readouterr().out)["env"]
    assert (env["target"], env["target_spin"], env["target_speed"]) == ("spiral", 3.0, 0.5)


def test_two_motions_must_agree_on_a_shared_option():
    with pytest.raises(ValueError, match="'target_speed' differs from the one of"):

        class Fast(TargetMotion, name="fast"):
            @dataclass(frozen=True)
            class Params:
                target_speed: float = 2.0

    assert "fast" not in TARGET_MOTIONS


def test_the_committed_records_load_with_their_flat_target_options():
    paths = sorted(RESULTS.glob("**/config.json"))
    assert paths
    for path in paths:
        saved = json.loads(path.read_text())["env"]
        env = TrainConfig.load(path).env
        assert {name: env.to_dict()[name] for name in saved} == saved
        assert env.target_speed == saved["target_speed"]
