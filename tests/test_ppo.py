"""Independent PPO: GAE with a truncation, the clipped loss, Gaussian scoring, agent isolation."""

import io
import math

import pytest
import torch

from mad3pg.algorithms.ppo import (
    PPO,
    PPOConfig,
    clipped_surrogate_loss,
    gae,
    gaussian_log_prob,
)
from mad3pg.buffers import Transitions
from mad3pg.topology import resolve_topology


def test_gae_and_returns_by_hand_with_a_truncation_and_a_termination():
    gamma, lam = 0.9, 0.8  # γλ = 0.72
    rewards = torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0])
    values = torch.tensor([0.5, 0.4, 0.3, 0.2, 0.1])
    # V of the observation after each step; after step 1 the time limit cut the episode, and
    # 9.0 is the value of its final observation (not of the next episode's first)
    next_values = torch.tensor([0.4, 9.0, 0.2, 0.1, 0.7])
    truncated = torch.tensor([False, True, False, False, False])
    terminated = torch.tensor([False, False, False, True, False])
    advantages, returns = gae(rewards, values, next_values, terminated, truncated, gamma, lam)
    # by hand, backwards:
    a4 = 5 + 0.9 * 0.7 - 0.1  # 5.53, the rollout ends here: bootstrap V(o_5)
    a3 = 4 - 0.2  # 3.8, terminated: no bootstrap, no continuation
    a2 = (3 + 0.9 * 0.2 - 0.3) + 0.72 * a3  # 2.88 + 2.736
    a1 = 2 + 0.9 * 9.0 - 0.4  # 9.7, truncated: bootstrap V(final obs), then stop
    a0 = (1 + 0.9 * 0.4 - 0.5) + 0.72 * a1  # 0.86 + 6.984
    expected = torch.tensor([a0, a1, a2, a3, a4])
    torch.testing.assert_close(advantages, expected)
    torch.testing.assert_close(returns, expected + values)


def test_gae_is_vectorised_over_envs_and_agents():
    generator = torch.Generator().manual_seed(0)
    shape = (6, 4, 3)  # [T, E, N]
    r, v, nv = (torch.randn(shape, generator=generator) for _ in range(3))
    term = torch.rand(shape, generator=generator) < 0.2
    trunc = torch.rand(shape, generator=generator) < 0.2
    advantages, _ = gae(r, v, nv, term, trunc, 0.95, 0.9)
    for e in range(4):
        for i in range(3):
            one, _ = gae(
                r[:, e, i], v[:, e, i], nv[:, e, i], term[:, e, i], trunc[:, e, i], 0.95, 0.9
            )
            torch.testing.assert_close(advantages[:, e, i], one)


def test_clipped_surrogate_loss_by_hand():
    ratio = torch.tensor([[1.5, 0.5, 1.1, 0.7]])
    advantages = torch.tensor([[1.0, 1.0, -1.0, -1.0]])
    old = torch.zeros(1, 4)
    log_prob = ratio.log().requires_grad_()
    loss = clipped_surrogate_loss(log_prob, old, advantages, clip_range=0.2)
    # min(ρA, clip(ρ, 0.8, 1.2)A): 1.2, 0.5, −1.1, −0.8 -> mean −0.05
    torch.testing.assert_close(loss, torch.tensor([0.05]))
    loss.sum().backward()
    # clipped terms carry no gradient; the others d(−ρA/4)/d log π = −ρA/4
    torch.testing.assert_close(log_prob.grad, torch.tensor([[0.0, -0.125, 0.275, 0.0]]))


def test_gaussian_log_prob_matches_torch_distributions():
    generator = torch.Generator().manual_seed(1)
    mean = torch.randn(3, 7, 2, generator=generator)
    log_std = torch.randn(3, 1, 2, generator=generator)
    actions = torch.randn(3, 7, 2, generator=generator)
    expected = torch.distributions.Normal(mean, log_std.exp()).log_prob(actions).sum(-1)
    torch.testing.assert_close(gaussian_log_prob(actions, mean, log_std), expected)


def _rollout(generator, obs_dim, steps=4, envs=8, n=3):
    obs = torch.randn(steps, envs, n, obs_dim, generator=generator)
    truncated = torch.zeros(steps, envs, dtype=torch.bool)
    truncated[-1] = True
    return Transitions(
        obs=obs,
        actions=torch.randn(steps, envs, n, 2, generator=generator),
        rewards=torch.randn(steps, envs, n, generator=generator),
        next_obs=torch.randn(steps, envs, n, obs_dim, generator=generator),
        terminated=torch.zeros(steps, envs, dtype=torch.bool),
        truncated=truncated,
    )


def _ppo(seed=0):
    top = resolve_topology("paper-n3")
    sizes = [8, 8, 8]  # paper-n3: every agent sees one neighbour or the target
    return PPO(
        top,
        sizes,
        8,
        PPOConfig(epochs=2, minibatches=2),
        generator=torch.Generator().manual_seed(seed),
    )


def test_agents_learn_independently():
    """Agent 0's update depends on agent 0's data alone: changing agent 2's observations,
    actions and rewards changes agent 2's networks and leaves agent 0's bit for bit."""
    data = _rollout(torch.Generator().manual_seed(2), 8)
    other = data._replace(
        obs=data.obs.clone(), actions=data.actions.clone(), rewards=data.rewards.clone()
    )
    other.obs[..., 2, :] += 1.0
    other.actions[..., 2, :] *= -1
    other.rewards[..., 2] += 3.0
    a, b = _ppo(), _ppo()
    a.learn(data, torch.Generator().manual_seed(5))
    assert a.updates == 2 * 2  # epochs × minibatches gradient steps, counted by the learner
    b.learn(other, torch.Generator().manual_seed(5))
    for name in ("actor", "critic"):
        pa, pb = getattr(a, name).params.detach(), getattr(b, name).params.detach()
        assert torch.equal(pa[:2], pb[:2])
        assert not torch.equal(pa[2], pb[2])
    assert torch.equal(a.log_std[:2], b.log_std[:2])
    fresh = _ppo()
    assert not torch.equal(fresh.actor.params, a.actor.params)


def test_act_samples_around_the_mean_and_is_deterministic_without_exploration():
    ppo = _ppo()
    obs = torch.randn(4000, 3, 8, generator=torch.Generator().manual_seed(3))
    mean = ppo.act(obs)
    assert mean.abs().max() <= 1.0
    sample = ppo.act(obs, 1.0, torch.Generator().manual_seed(4))
    noise = sample - mean
    assert noise.std().item() == pytest.approx(math.exp(0.0), rel=0.05)
    assert torch.equal(ppo.act(obs), mean)


def test_state_dict_round_trip_includes_the_optimiser():
    a = _ppo()
    a.learn(_rollout(torch.Generator().manual_seed(2), 8), torch.Generator().manual_seed(5))
    b = _ppo(seed=9)
    b.load_state_dict(_saved_and_loaded(a.state_dict()))  # as a checkpoint is
    obs = torch.randn(5, 3, 8, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a.act(obs), b.act(obs))
    assert torch.equal(a.values(obs), b.values(obs))
    more = _rollout(torch.Generator().manual_seed(3), 8)
    a.learn(more, torch.Generator().manual_seed(6))
    b.learn(more, torch.Generator().manual_seed(6))  # the same Adam moments give the same step
    assert torch.equal(a.actor.params, b.actor.params)
    assert torch.equal(a.critic.params, b.critic.params)


def test_one_learn_step_gradients_against_a_per_agent_computation():
    """epochs = minibatches = 1 on a one-step rollout truncated at its end: the gradient the
    optimiser receives equals, agent by agent, that of the PPO loss written out with
    torch.distributions (ratio 1 at the first step), clipped to norm 0.5 per network."""
    cfg = PPOConfig(epochs=1, minibatches=1, gamma=0.9, entropy_coef=0.05, value_coef=0.5)
    ppo = PPO(
        resolve_topology("paper-n3"), [8, 8, 8], 8, cfg, generator=torch.Generator().manual_seed(0)
    )
    data = _rollout(torch.Generator().manual_seed(4), 8, steps=1, envs=16)
    captured = {}

    def record():
        captured.update(
            actor=ppo.actor.params.grad.clone(),
            log_std=ppo.log_std.grad.clone(),
            critic=ppo.critic.params.grad.clone(),
        )

    ppo.optimizer.step = record
    fresh = PPO(
        resolve_topology("paper-n3"), [8, 8, 8], 8, cfg, generator=torch.Generator().manual_seed(0)
    )
    ppo.learn(data, torch.Generator().manual_seed(1))
    for i in range(3):
        actor = fresh.actor.params.detach().clone().requires_grad_()
        log_std = fresh.log_std.detach().clone().requires_grad_()
        critic = fresh.critic.params.detach().clone().requires_grad_()
        obs = data.obs[0, :, i]  # [B, D]

        def one(net, params, x, i=i):  # agent i's network alone on its own inputs
            return net(x.expand(3, -1, -1), params)[i]

        value = one(fresh.critic, critic, obs).squeeze(-1)
        next_value = one(fresh.critic, critic, data.next_obs[0, :, i]).squeeze(-1).detach()
        # one step, truncated: A = r + γ·V(o') − V(o), return = A + V(o)
        advantage = (data.rewards[0, :, i] + 0.9 * next_value - value).detach()
        returns = advantage + value.detach()
        normalised = (advantage - advantage.mean()) / (advantage.std() + 1e-8)
        dist = torch.distributions.Normal(one(fresh.actor, actor, obs), log_std[i].exp())
        log_prob = dist.log_prob(data.actions[0, :, i]).sum(-1)
        ratio = torch.exp(log_prob - log_prob.detach())
        policy_loss = -torch.minimum(ratio * normalised, ratio.clamp(0.8, 1.2) * normalised).mean()
        loss = (
            policy_loss
            + 0.5 * 0.5 * (value - returns).square().mean()
            - 0.05 * dist.entropy().sum(-1).mean()
        )
        loss.backward()
        actor_grad = torch.cat([actor.grad[i], log_std.grad[i]])
        actor_grad *= min(1.0, 0.5 / (actor_grad.norm().item() + 1e-6))
        critic_grad = critic.grad[i] * min(1.0, 0.5 / (critic.grad[i].norm().item() + 1e-6))
        p = actor.shape[1]
        torch.testing.assert_close(captured["actor"][i], actor_grad[:p])
        torch.testing.assert_close(captured["log_std"][i], actor_grad[p:])
        torch.testing.assert_close(captured["critic"][i], critic_grad)


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="gae_lambda"):
        PPOConfig(gae_lambda=1.5)
    with pytest.raises(ValueError, match="minibatches"):
        PPOConfig(minibatches=0)


def _saved_and_loaded(state: dict) -> dict:
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer)
