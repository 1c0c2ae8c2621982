"""experiments/information_ceiling.py: the law with a target link for every agent."""

import pytest
import torch
from script_loader import load_script

from mad3pg.algorithms.consensus import consensus_action
from mad3pg.env.tracking import TrackingEnv
from mad3pg.evaluation import bind_policy
from mad3pg.topology import Topology

# agent 0 sees the target (β_0 = 2); 1 listens to 0 and 2 to 1, neither sees the target
CHAIN = Topology(A=((0, 0, 0), (1, 0, 0), (0, 0.5, 0)), B=(2, 0, 0), name="chain-3")


def _script():
    return load_script("experiments/information_ceiling.py")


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
    result = {"laws": {"law": {"reward": -0.005}, "mpc": {"reward": -0.004}}}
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


def test_the_communicating_law_adds_its_neighbours_actions_of_the_same_step():
    script = _script()
    env, obs = _env_and_obs()
    sums = obs[0, :, 4:].unflatten(-1, (-1, 4)).sum(-2)  # the law's sums of the slots
    own = 0.5 * sums[:, :2] + 2.0 * sums[:, 2:]
    # on the chain 0 <- 1 <- 2 the fixed point is found down the chain, by hand
    u0 = own[0].clamp(-1, 1)  # no neighbour
    u1 = (own[1] + 0.5 * u0).clamp(-1, 1)
    u2 = (own[2] + 0.5 * u1).clamp(-1, 1)  # α_21 = 0.5 is its only weight: the mean is u1
    action = script.CommunicatingLaw(CHAIN, gain_p=0.5, gain_d=2.0, coupling=0.5)(obs)[0]
    assert torch.allclose(action, torch.stack([u0, u1, u2]), atol=1e-6)
    assert not torch.allclose(action, consensus_action(obs, 0.5, 2.0)[0])
    law = script.CommunicatingLaw(CHAIN, gain_p=0.5, gain_d=2.0, coupling=0.0)
    assert torch.equal(law(obs), consensus_action(obs, 0.5, 2.0))


def test_the_report_shows_every_law_and_a_dash_where_one_did_not_run():
    def law(reward, third=None):
        choice = None if third is None else {"gain_p": 1.0, "gain_d": 0.5, "third": third}
        return {
            "reward": reward,
            "roles": {"linked": 2 * reward, "others": reward},
            "choice": choice,
        }

    horizons = {"H = 5": -0.006, "H = 10": -0.004, "H = 15": -0.004, "no contact model": -0.0045}
    small = {"graph": "g-small", "starts": 1000, "mpc_variants": horizons,
             "without_contacts": {"law": -0.004, "mpc": -0.003},
             "laws": {"law": law(-0.005), "mpc": law(-0.004), "tuned law": law(-0.005),
                      "informed law": law(-0.0049, 0.25),
                      "communicating law": law(-0.0045, 0.5)}}  # fmt: skip
    large = {"graph": "g-large", "starts": 200, "mpc_variants": {}, "without_contacts": {},
             "laws": {"law": law(-0.02), "mpc": law(-0.01), "tuned law": law(-0.018),
                      "informed law": law(-0.017, 0.0)}}  # fmt: skip
    text = _script().report([small, large])
    assert "-0.00450 (0.50) | (1.0, 0.5, 0.5)" in text  # the communicating law's share
    large_row = "| g-large | 200 | -0.02000 | -0.01000 | -0.01800 (0.20) | -0.01700 (0.30) | "
    assert large_row + "(1.0, 0.5, 0.0) | – | – |" in text
    assert (
        "| g-small | -0.00600 (-1.00) | -0.00400 (1.00) | -0.00400 (1.00) | -0.00450 (0.50) "
        "| -0.00400 (1) |" in text
    )
    assert "| g-small | -0.00400 | -0.00300 | 0.75 | 0.80 |" in text  # the MPC ÷ the law
    assert text.count("| g-small |") == 4 and text.count("| g-large |") == 2  # none of N ≤ 20's


def test_the_contact_blind_mpc_plans_as_the_mpc_but_for_the_pushes():
    """Apart, the two make the same plan; with two trackers overlapping, they differ."""
    script = _script()
    from mad3pg.algorithms.mpc import MPC

    def plans(states):
        env = TrackingEnv(CHAIN, num_envs=1)
        env.reset(seed=0)
        env.set_state(states[None])
        planners = [MPC(CHAIN), script.ContactBlindMPC(CHAIN)]
        for planner in planners:
            bind_policy(planner.act, env)
        for planner in planners:
            planner.act(env.observe())
        return [planner.plan for planner in planners]  # [N, H, 2, E]

    apart = torch.tensor([[0.0, 0.0, 0, 0], [0.3, 0.0, 0, 0], [0.6, 0.0, 0, 0], [0.0, 0.1, 0, 0]])
    seeing, blind = plans(apart)
    assert torch.allclose(seeing, blind) and seeing.abs().min() < 0.9  # not all at the bounds
    overlapping = apart.clone()
    overlapping[1, :2] = torch.tensor([0.02, 0.0])  # inside 2 × tracker_size of agent 0
    seeing, blind = plans(overlapping)
    assert not torch.allclose(seeing, blind, atol=1e-3)
