"""The recipes of docs/extending.md, exercised: a new critic view and a new learner, defined
in this file alone, registered, trained through the CLI, and drawn by ``plot`` and the
report with their labels and colours."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import ClassVar

import pytest
import torch

from mad3pg.algorithms import catalogue
from mad3pg.algorithms.catalogue import METHODS, OFF_POLICY, ON_POLICY, Method
from mad3pg.algorithms.consensus import consensus_action
from mad3pg.algorithms.critic_views import CRITIC_VIEWS, register_critic_view
from mad3pg.algorithms.learner import LearnerSpec, Metrics, RolloutSchedule
from mad3pg.buffers import Transitions
from mad3pg.cli import main
from mad3pg.reproduce import figures
from mad3pg.topology import Topology


# -- a critic view: agent i, its in-neighbours and theirs ----------------------------------
def two_hop(topology: Topology) -> torch.Tensor:
    linked = (topology.adjacency() > 0).float()  # [N, N]
    reach = linked + linked @ linked + torch.eye(topology.num_agents)
    return reach > 0


# -- a learner: the consensus law with a gain per agent that each rollout nudges up --------
@dataclass(frozen=True)
class GainConfig:
    gain_step: float = 0.1
    """How much each rollout raises the gain."""

    @property
    def rollout(self) -> RolloutSchedule:
        return RolloutSchedule(minibatches=1)


class GainLearner:
    DIAGNOSTICS: ClassVar[tuple[str, ...]] = ("gain",)

    def __init__(self, spec: LearnerSpec, config: GainConfig) -> None:
        self.config, self.slot_width = config, spec.slot_width
        self.gain = torch.ones(spec.topology.num_agents)  # [N]
        self.updates = 0

    @classmethod
    def from_spec(cls, spec, config, *, device="cpu", generator=None) -> GainLearner:
        return cls(spec, config)

    def exploration(self, progress: float) -> float:
        return 0.0

    def act(self, obs, exploration=0.0, generator=None) -> torch.Tensor:
        law = consensus_action(obs, 4.0, 1.0, self.slot_width)  # [E, N, 2]
        return (self.gain[:, None] * law).clamp(-1.0, 1.0)

    def learn(self, rollout: Transitions, generator) -> Metrics:
        self.gain += self.config.gain_step
        self.updates += 1
        return {"gain": self.gain.clone()}

    def policy_state(self) -> dict:
        return {"gain": self.gain.clone()}

    def load_policy_state(self, state: dict) -> None:
        self.gain = state["gain"].clone()

    def state_dict(self) -> dict:
        return {**self.policy_state(), "updates": self.updates}

    def load_state_dict(self, state: dict) -> None:
        self.load_policy_state(state)
        self.updates = state["updates"]


NEW_METHODS = (
    Method("mad3pg-2hop", "MAD3PG (two-hop critic)", "tab:cyan",
           "MAD3PG whose critics read two hops of in-neighbours", OFF_POLICY, "continuous",
           "mad3pg.algorithms.ddpg_family:DDPGFamily",
           "mad3pg.algorithms.ddpg_family:DDPGConfig", critic_view="two-hop"),
    Method("gain", "gain law", "tab:olive", "the consensus law with a learnt gain",
           ON_POLICY, "continuous", GainLearner, GainConfig),
)  # fmt: skip


@pytest.fixture
def registered():
    register_critic_view("two-hop", two_hop)
    for method in NEW_METHODS:
        catalogue.register(method)
    yield
    for method in NEW_METHODS:
        METHODS.pop(method.name)
    CRITIC_VIEWS.pop("two-hop")


RUN = ["--episodes", "20", "--num-envs", "10", "--eval-every", "0", "--eval-episodes", "4",
       "--final-eval-episodes", "8", "--checkpoint-every", "10",
       "--snapshot-every", "10"]  # fmt: skip
OFF = ["--batch-size", "32", "--learning-starts", "500", "--update-every", "50"]


def test_a_new_critic_view_and_a_new_learner_train_through_the_cli_and_are_drawn(
    tmp_path, registered, monkeypatch
):
    runs = tmp_path / "study" / "runs"
    for name, extra in (("mad3pg-2hop", OFF), ("gain", ["--gain-step", "0.5"])):
        folder = runs / f"paper-n3__private__{name}__seed0"
        assert main(["train", "--algo", name, *RUN, *extra, "--out", str(folder)]) == 0
        assert json.loads((folder / "eval.json").read_text())["algo"] == name
        assert main(["plot", str(folder)]) == 0 and (folder / "curves.png").exists()

    # paper-n3 is the chain 0 <- 1 <- 2: agent 2's two-hop critic reads agent 0 too
    from mad3pg.training import load_policy

    learner = load_policy(runs / "paper-n3__private__mad3pg-2hop__seed0").learner
    assert learner.view.tolist() == [[True, False, False], [True, True, False], [True, True, True]]
    # the gain learner learnt: two rollouts of 0.5 each
    gain = load_policy(runs / "paper-n3__private__gain__seed0").learner.gain
    assert torch.allclose(gain, torch.full((3,), 2.0))

    drawn = {}
    real_save = figures._save

    def capture(figure, path):
        drawn[path.name] = {
            line.get_label(): line.get_color() for ax in figure.axes for line in ax.get_lines()
        }
        return real_save(figure, path)

    monkeypatch.setattr(figures, "_save", capture)
    assert main(["plot", str(tmp_path / "study")]) == 0
    report = (tmp_path / "study" / "report.md").read_text()
    assert "MAD3PG (two-hop critic)" in report and "gain law" in report
    curves = drawn[figures.FIGURES["fig5"]]
    assert curves["MAD3PG (two-hop critic) (1 seed)"] == "tab:cyan"
    assert curves["gain law (1 seed)"] == "tab:olive"


def test_names_already_taken_are_refused():
    with pytest.raises(ValueError, match="already in the catalogue"):
        catalogue.register(METHODS["mad3pg"])
    with pytest.raises(ValueError, match="already registered"):
        register_critic_view("neighbours", two_hop)
