"""Independent DQN: the target by hand, the Huber step, target networks, the action mapping."""

import io

import numpy as np
import pytest
import torch

from mad3pg.algorithms.dqn import DQN, DQNConfig, dqn_target
from mad3pg.buffers import Transitions
from mad3pg.env.tracking import DISCRETE_MOVES, TrackingEnv
from mad3pg.topology import resolve_topology


def _dqn(config=None, seed=0, graph="paper-n3"):
    top = resolve_topology(graph)
    env = TrackingEnv(top)
    return DQN(
        top, env.obs_sizes, env.obs_dim, config, generator=torch.Generator().manual_seed(seed)
    )


def test_dqn_and_double_dqn_targets_by_hand():
    rewards = torch.tensor([1.0, 2.0, 3.0])
    terminated = torch.tensor([False, False, True])
    next_q_target = torch.tensor(
        [[1.0, 5.0, 2.0, 0.0, 0.0], [3.0, 1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 9.0]]
    )
    # plain DQN: max of the target network; the terminated transition takes r alone
    y = dqn_target(rewards, terminated, next_q_target, gamma=0.5)
    torch.testing.assert_close(y, torch.tensor([1 + 0.5 * 5, 2 + 0.5 * 3, 3.0]))
    # double DQN: the online network picks moves 0 and 1, the target network scores them
    next_q_online = torch.tensor([[9.0, 0, 0, 0, 0], [0, 9.0, 0, 0, 0], [9.0, 0, 0, 0, 0]])
    y = dqn_target(rewards, terminated, next_q_target, gamma=0.5, next_q_online=next_q_online)
    torch.testing.assert_close(y, torch.tensor([1 + 0.5 * 1, 2 + 0.5 * 1, 3.0]))


def _batch(generator, size=16):
    return Transitions(
        obs=torch.randn(size, 3, 8, generator=generator),
        actions=torch.randint(5, (size, 3), generator=generator),
        rewards=torch.randn(size, 3, generator=generator),
        next_obs=torch.randn(size, 3, 8, generator=generator),
        terminated=torch.rand(size, generator=generator) < 0.3,
        truncated=torch.rand(size, generator=generator) < 0.3,
    )


@pytest.mark.parametrize("double", [False, True])
def test_update_takes_a_huber_step_on_the_taken_moves_and_moves_the_targets(double):
    dqn = _dqn(DQNConfig(tau=0.25, gamma=0.9, double=double))
    # a target network unlike the online one, so that double DQN picks other moves
    dqn.q_target.mul_(-1.5)
    batch = _batch(torch.Generator().manual_seed(1))
    online, target = dqn.q.params.detach().clone(), dqn.q_target.clone()
    # independently, agent by agent: Q of the taken move; y = r + γ(1−terminated)·Q'(o', a*)
    # with a* the target's best move, or (double) the online network's
    q_taken, y, other_picks = torch.empty(3, 16), torch.empty(3, 16), 0
    for i in range(3):

        def pick(params, x, i=i):
            return dqn.q(x.transpose(0, 1), params)[i].detach()

        q_taken[i] = pick(None, batch.obs)[torch.arange(16), batch.actions[:, i]]
        next_target = pick(target, batch.next_obs)
        chooser = pick(None, batch.next_obs) if double else next_target
        best = next_target[torch.arange(16), chooser.argmax(dim=1)]
        y[i] = batch.rewards[:, i] + 0.9 * (~batch.terminated).float() * best
        other_picks += int((chooser.argmax(dim=1) != next_target.argmax(dim=1)).sum())
    assert (other_picks > 0) == double  # the two targets really differ here
    error = (q_taken - y).abs()
    huber = torch.where(error < 1, 0.5 * error**2, error - 0.5).mean(dim=1)
    handed = []  # the gradient the optimiser is handed, recorded at its step
    step = dqn.optimizer.step
    dqn.optimizer.step = lambda: (handed.append(dqn.q.params.grad.clone()), step())[1]
    info = dqn.update(batch)
    torch.testing.assert_close(info["loss"], huber)
    torch.testing.assert_close(dqn.q_target, 0.75 * target + 0.25 * dqn.q.params.detach())

    # the step: g = autograd gradient of the Huber loss above at agent i's old weights,
    # clipped to norm 0.5 per agent; Adam's first step (lr 1e-3, ε 1e-8, zero moments, so
    # m̂ = g and v̂ = g²) moves each weight by exactly −lr·g/(|g| + ε): down the gradient
    for i in range(3):
        row = online[i].clone().requires_grad_()
        params = torch.cat([online[:i], row[None], online[i + 1 :]])
        q = dqn.q(batch.obs.transpose(0, 1), params)[i][torch.arange(16), batch.actions[:, i]]
        e = (q - y[i]).abs()
        (g,) = torch.autograd.grad(torch.where(e < 1, 0.5 * e**2, e - 0.5).mean(), row)
        g = g * min(1.0, 0.5 / g.norm().item())
        assert (g.abs() > 1e-5).sum() > 100
        torch.testing.assert_close(handed[0][i], g, rtol=1e-3, atol=1e-7)
        moved = dqn.q.params[i].detach() - online[i]
        torch.testing.assert_close(moved, -1e-3 * g / (g.abs() + 1e-8), rtol=0, atol=1e-6)


def test_hard_target_copy_every_k_updates():
    dqn = _dqn(DQNConfig(target_update_every=2))
    start = dqn.q_target.clone()
    generator = torch.Generator().manual_seed(1)
    dqn.update(_batch(generator))
    assert torch.equal(dqn.q_target, start)
    dqn.update(_batch(generator))
    assert torch.equal(dqn.q_target, dqn.q.params.detach())


def test_greedy_moves_map_to_the_env_discrete_mode_as_spec_says():
    """Make each agent's Q-network prefer one move (zero last-layer weights, one-hot bias), act,
    step a static world from rest: the velocity change is 5 · move · 0.1 with the moves of SPEC
    §1 in the order stay, +x, −x, +y, −y."""
    env = TrackingEnv("paper-n5-a1", contacts=False, target="static", actions="discrete")
    dqn = DQN(env.topology, env.obs_sizes, env.obs_dim, generator=torch.Generator())
    (_, _), (_, _), (weight, bias) = dqn.q.layers()
    with torch.no_grad():
        weight.zero_()
        bias.zero_()
        for i, move in enumerate([0, 1, 2, 3, 4]):
            bias[i, 0, move] = 1.0
    env.reset(seed=0)
    env.vel[:] = 0.0
    actions = dqn.act(env.observe())
    assert actions.tolist() == [[0, 1, 2, 3, 4]] and actions.dtype == torch.long
    env.step(actions)
    expected = [[0.5 * x for x in move] for move in DISCRETE_MOVES]
    assert DISCRETE_MOVES == ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))
    np.testing.assert_allclose(env.vel[0, :5].numpy(), expected, atol=1e-7)


def test_epsilon_greedy_schedule_and_exploration():
    dqn = _dqn(DQNConfig(epsilon_start=1.0, epsilon_final=0.1, epsilon_fraction=0.5))
    assert dqn.exploration(0.0) == 1.0
    assert dqn.exploration(0.25) == pytest.approx(0.55)
    assert dqn.exploration(0.5) == pytest.approx(0.1) and dqn.exploration(0.9) == pytest.approx(0.1)
    obs = torch.randn(2000, 3, 8, generator=torch.Generator().manual_seed(2))
    greedy = dqn.act(obs)
    explored = dqn.act(obs, 0.5, torch.Generator().manual_seed(3))
    # half the moves random, a fifth of those equal the greedy one by chance: 60% agree
    assert (explored == greedy).float().mean().item() == pytest.approx(0.6, abs=0.03)
    assert torch.equal(
        dqn.act(obs, 1.0, torch.Generator().manual_seed(3)).unique(), torch.arange(5)
    )


def test_state_dict_round_trip_includes_the_optimiser():
    a = _dqn()
    a.update(_batch(torch.Generator().manual_seed(1)))
    b = _dqn(seed=4)
    b.load_state_dict(_saved_and_loaded(a.state_dict()))  # as a checkpoint is
    assert torch.equal(a.q_target, b.q_target) and b.updates == 1
    obs = torch.randn(5, 3, 8, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a.act(obs), b.act(obs))
    more = _batch(torch.Generator().manual_seed(2))
    a.update(more)
    b.update(more)  # the same Adam moments give the same step
    assert torch.equal(a.q.params, b.q.params)


def _saved_and_loaded(state: dict) -> dict:
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer)
