"""experiments/late_messages.py: the law plus its neighbours' actions of the step before."""

import torch
from script_loader import load_script

from mad3pg.algorithms.consensus import consensus_action
from mad3pg.env.tracking import TrackingEnv
from mad3pg.evaluation import bind_policy
from mad3pg.topology import Topology

# agent 0 sees the target; 1 listens to 0; 2 listens to 0 (weight 1) and 1 (weight 3)
GRAPH = Topology(A=((0, 0, 0), (1, 0, 0), (1, 3, 0)), B=(2, 0, 0), name="fan-3")


def _law(coupling: float):
    return load_script("experiments/late_messages.py").LateMessageLaw(GRAPH, 0.5, 1.0, coupling)


def _env():
    env = TrackingEnv(GRAPH, num_envs=2)
    env.reset(seed=3)
    states = torch.tensor([[0.0, 0.0, 0.1, 0.0], [0.4, 0.0, 0.0, 0.0], [0.2, 0.6, 0.0, -0.1],
                           [0.5, 0.5, 0.2, 0.2]])  # [N+1, 4], the target last  # fmt: skip
    env.set_state(states.expand(2, -1, -1))
    return env


def test_the_first_step_is_the_law_and_the_next_adds_the_weighted_mean_of_the_last_actions():
    env, law = _env(), _law(0.5)
    bind_policy(law, env)
    obs = env.observe()
    first = law(obs)
    assert torch.equal(first, consensus_action(obs, 0.5, 1.0))  # no message yet
    u = first[0]
    # by hand: agent 0 has no neighbours; 1 reads u_0; 2 reads (1·u_0 + 3·u_1) / 4
    messages = torch.stack([torch.zeros(2), u[0], (u[0] + 3 * u[1]) / 4])
    second = law(obs)[0]
    pd = 0.5 * (obs[0, :, 4:].unflatten(-1, (-1, 4))[..., :2].sum(1)) + 1.0 * (
        obs[0, :, 4:].unflatten(-1, (-1, 4))[..., 2:].sum(1)
    )  # before the clip
    expected = (pd + 0.5 * messages).clamp(-1, 1)
    assert torch.allclose(second, expected, atol=1e-6)
    assert not torch.allclose(second, first[0])


def test_binding_to_an_env_forgets_the_last_actions_and_at_c_zero_it_is_the_law():
    env, law = _env(), _law(0.5)
    bind_policy(law, env)
    obs = env.observe()
    law(obs)
    bind_policy(law, env)
    assert torch.equal(law(obs), consensus_action(obs, 0.5, 1.0))
    still = _law(0.0)
    bind_policy(still, env)
    still(obs)
    assert torch.equal(still(obs), consensus_action(obs, 0.5, 1.0))


def test_the_predicted_message_extrapolates_the_last_two_actions_from_the_third_step():
    env = _env()
    late, predicted = (
        _law(0.5),
        load_script("experiments/late_messages.py").PredictedMessageLaw(GRAPH, 0.5, 1.0, 0.5),
    )
    bind_policy(late, env)
    bind_policy(predicted, env)
    obs = env.observe()
    for _ in range(2):  # the first two steps: no message, then the last action
        assert torch.equal(predicted(obs), late(obs))
    u1, u0 = predicted.previous, predicted.before  # the actions of steps 2 and 1
    slots = obs[..., 4:].unflatten(-1, (-1, 4)).sum(dim=-2)
    pd = 0.5 * slots[..., :2] + 1.0 * slots[..., 2:]
    expected = (pd + 0.5 * late.mean @ (2 * u1 - u0)).clamp(-1, 1)
    assert torch.allclose(predicted(obs), expected, atol=1e-6)
    assert not torch.allclose(late(obs), expected)  # the late law sends u(t − 1) itself
