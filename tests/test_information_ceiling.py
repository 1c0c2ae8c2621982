"""experiments/information_ceiling.py: the law with a target link for every agent."""

import importlib.util
from pathlib import Path

import pytest
import torch

from mad3pg.algorithms.consensus import consensus_action
from mad3pg.env.tracking import TrackingEnv
from mad3pg.evaluation import bind_policy
from mad3pg.topology import Topology

ROOT = Path(__file__).parents[1]
# agent 0 sees the target (β_0 = 2); 1 listens to 0 and 2 to 1, neither sees the target
CHAIN = Topology(A=((0, 0, 0), (1, 0, 0), (0, 0.5, 0)), B=(2, 0, 0), name="chain-3")


def _script():
    spec = importlib.util.spec_from_file_location(
        "information_ceiling", ROOT / "experiments" / "information_ceiling.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _env_and_obs():
    env = TrackingEnv(CHAIN, num_envs=2)
    env.reset(seed=3)
    states = torch.tensor([[0.0, 0.0, 0.1, 0.0], [1.0, 0.0, 0.0, 0.0], [1.0, 2.0, 0.0, -0.1],
                           [0.5, 0.5, 0.2, 0.2]])  # [N+1, 4], the target last  # fmt: skip
    env.set_state(states.expand(2, -1, -1))
    return env, env.observe()


def test_each_unlinked_agent_gets_a_target_link_of_weight_w_and_the_linked_one_keeps_its_own():
    law = _script().TargetInformedLaw(CHAIN, gain_p=0.5, gain_d=2.0, weight=0.25)
    env, obs = _env_and_obs()
    bind_policy(law, env)
    action = law(obs)[0]
    # by hand: u_i = 0.5·(Σ α_ij (p_j − p_i) + β'_i (p_T − p_i)) + 2·(the same in velocities)
    p = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0], [0.5, 0.5]])  # the target last
    v = torch.tensor([[0.1, 0.0], [0.0, 0.0], [0.0, -0.1], [0.2, 0.2]])
    u0 = 0.5 * 2 * (p[3] - p[0]) + 2 * 2 * (v[3] - v[0])  # β_0 = 2, its own link
    u1 = 0.5 * (1 * (p[0] - p[1]) + 0.25 * (p[3] - p[1])) + 2 * (
        1 * (v[0] - v[1]) + 0.25 * (v[3] - v[1])
    )
    u2 = 0.5 * (0.5 * (p[1] - p[2]) + 0.25 * (p[3] - p[2])) + 2 * (
        0.5 * (v[1] - v[2]) + 0.25 * (v[3] - v[2])
    )
    expected = torch.stack([u0, u1, u2]).clamp(-1, 1)
    assert torch.allclose(action, expected, atol=1e-6)
    assert not torch.allclose(action, consensus_action(obs, 0.5, 2.0)[0])


def test_at_w_zero_it_is_the_law_and_it_refuses_to_act_without_an_env():
    script = _script()
    env, obs = _env_and_obs()
    law = script.TargetInformedLaw(CHAIN, gain_p=3.0, gain_d=0.5, weight=0.0)
    with pytest.raises(RuntimeError, match="bind_policy"):
        law(obs)
    bind_policy(law, env)
    assert torch.equal(law(obs), consensus_action(obs, 3.0, 0.5))


def test_the_share_of_the_margin():
    result = {"law": -0.005, "mpc": -0.004}
    assert _script().share(result, -0.0045) == pytest.approx(0.5)


def test_roles_split_the_agents_by_their_target_link():
    result = {"per_agent": [{"tracking_reward": r} for r in (-3.0, -1.0, -2.0)]}
    assert _script().roles(CHAIN, result) == {"linked": -3.0, "others": -1.5}


def test_it_refuses_to_overwrite_a_report(tmp_path, monkeypatch):
    out = tmp_path / "report.md"
    out.write_text("kept")
    script = _script()
    monkeypatch.setattr("sys.argv", ["information_ceiling.py", "--out", str(out)])
    with pytest.raises(SystemExit, match="exists"):
        script.main()
    assert out.read_text() == "kept"
