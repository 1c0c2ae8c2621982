"""experiments/linear_laws.py: its law family against the consensus law, and its search."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from mad3pg.algorithms.consensus import consensus_action
from mad3pg.algorithms.set_encoders import SlotLayout
from mad3pg.env.tracking import TrackingEnv

ROOT = Path(__file__).parents[1]


@pytest.fixture(scope="module")
def laws():
    spec = importlib.util.spec_from_file_location(
        "linear_laws", ROOT / "experiments" / "linear_laws.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("graph", ["paper-n3", "grid-2x3"])
def test_the_law_is_the_family_at_its_gains_and_the_other_terms_read_their_slots(laws, graph):
    env = TrackingEnv(graph, num_envs=4)
    obs = env.reset(seed=3)
    for _ in range(5):  # away from the start, so velocities are not zero
        obs = env.step(
            torch.rand(4, env.num_agents, 2, generator=torch.Generator().manual_seed(1)) * 2 - 1
        )[0]
    layout = SlotLayout.build(env.topology)
    law = laws.linear_law(torch.tensor(laws.LINEAR_START), layout)(obs)
    torch.testing.assert_close(law, consensus_action(obs, 4.0, 1.0))
    # own velocity alone, small enough not to clip: u_i = 0.1 v_i
    damping = laws.linear_law(torch.tensor([0, 0, 0, 0, 0.1, 0, 0.0]), layout)(obs)
    torch.testing.assert_close(damping, 0.1 * obs[..., 2:4])
    # the degree-normalised position term: the neighbours' sum over their count, by hand
    normalised = laws.linear_law(torch.tensor([0, 0, 0, 0, 0, 0.01, 0.0]), layout)(obs)
    for i in range(env.num_agents):
        slots = [k for k in range(layout.neighbour.shape[1]) if layout.neighbour[i, k]]
        by_hand = sum(obs[:, i, 4 + 4 * k : 6 + 4 * k] for k in slots) * 0.01 / max(1, len(slots))
        torch.testing.assert_close(normalised[:, i], torch.as_tensor(by_hand).expand(4, 2))


def test_the_eighth_gain_is_the_law_answering_the_contacts(laws):
    """(K_p, K_d, K_p, K_d, 0, 0, 0, c) is the consensus law with contact compensation c, on
    trackers packed close enough to touch."""
    from mad3pg.algorithms.consensus import Consensus, ConsensusConfig
    from mad3pg.env.physics import ContactModel
    from mad3pg.env.tracking import TrackingConfig

    env = TrackingEnv("grid-2x3", num_envs=4)
    env.reset(seed=3)
    packed = torch.randn(4, env.num_agents, 2, generator=torch.Generator().manual_seed(0))
    env.pos[:, :-1] = 0.04 * packed
    obs = env.observe()
    layout = SlotLayout.build(env.topology)
    contact = ContactModel.of(TrackingConfig())
    gains = torch.tensor([2.0, 0.25, 2.0, 0.25, 0.0, 0.0, 0.0, 0.5])
    law = Consensus(ConsensusConfig(2.0, 0.25, 0.5), layout=layout, contact=contact).act(obs)
    torch.testing.assert_close(laws.linear_law(gains, layout)(obs), law)
    plain = laws.linear_law(gains[:7], layout)(obs)
    assert not torch.allclose(plain, law)  # the contacts are there to answer


@pytest.mark.slow
def test_a_rerun_goes_on_from_its_searches_and_refuses_other_settings(tmp_path):
    out = tmp_path / "laws.md"
    command = [sys.executable, str(ROOT / "experiments" / "linear_laws.py"), "--graphs",
               "paper-n3", "--iterations", "1", "--population", "2", "--elites", "2",
               "--out", str(out)]  # fmt: skip
    subprocess.run([*command, "--starts", "2"], check=True, capture_output=True)
    first = json.loads(out.with_suffix(".json").read_text())["searches"]["paper-n3"]
    again = subprocess.run([*command, "--starts", "2"], check=True, capture_output=True, text=True)
    assert "paper-n3: law" not in again.stdout  # not searched again
    assert json.loads(out.with_suffix(".json").read_text())["searches"]["paper-n3"] == first
    other = subprocess.run([*command, "--starts", "3"], capture_output=True, text=True)
    assert other.returncode == 2 and "holds searches with other settings" in other.stderr
    assert "| paper-n3 | " in out.read_text()


def test_the_margin_is_paired_on_the_mpc_records_own_starts(laws, tmp_path, monkeypatch):
    """The law itself, against its own record on the MPC's 5 starts and an MPC 0.001 better on
    each: share 0 on every resample. Were the starts not the records' own, it would not be."""
    from mad3pg.algorithms.consensus import Consensus
    from mad3pg.env.tracking import TrackingConfig
    from mad3pg.evaluation import evaluate_policy
    from mad3pg.topology import resolve_topology

    monkeypatch.setattr(laws, "STUDY_RECORDS", tmp_path)
    assert (
        laws.margin_on_mpc_starts(torch.tensor(laws.LINEAR_START), "paper-n3") is None
    )  # no records
    law = evaluate_policy(Consensus().act, resolve_topology("paper-n3"), TrackingConfig(), 8,
                          laws.EVAL_SEED)["episode_rewards"]  # fmt: skip
    for name, rewards in (("consensus", law), ("mpc", [r + 0.001 for r in law[:5]])):
        (tmp_path / f"paper-n3__{name}__s0").mkdir()
        (tmp_path / f"paper-n3__{name}__s0" / "eval.json").write_text(
            json.dumps({"episode_rewards": rewards})
        )
    margin = laws.margin_on_mpc_starts(torch.tensor(laws.LINEAR_START), "paper-n3")
    assert margin["starts"] == 5
    assert (margin["share"], margin["low"], margin["high"]) == pytest.approx((0.0,) * 3, abs=1e-4)
