"""TD3's options for the DDPG family (beside the paper's defaults, issue 12): twin critics with
the clipped double-Q target, target policy smoothing, a policy delay, and layer norm in the
critics; each against a by-hand computation, and resumed bit for bit."""

import copy
import json

import pytest
import torch
from script_loader import load_script
from test_ddpg_family import make_learner, random_batch

from mad3pg.training import train
from mad3pg.training.config import config_from_options

TD3 = {"twin_critics": True, "target_noise": 0.2, "target_noise_clip": 0.5, "policy_delay": 2,
       "critic_layer_norm": True}  # fmt: skip


@pytest.mark.parametrize("view", ["neighbours", "all", "self"])
def test_the_twin_target_is_the_smaller_target_critic(view):
    learner = make_learner(view, twin_critics=True)
    batch = random_batch(learner)
    next_actions = learner.target_actions(batch.next_obs).transpose(0, 1)  # no noise: μ'(o')
    inputs = learner.critic_input(batch.next_obs, next_actions)
    q1 = learner.critic(inputs, learner.critic_target).squeeze(-1)
    q2 = learner.critic2(inputs, learner.critic2_target).squeeze(-1)
    assert not torch.equal(q1, q2)  # two critics, drawn apart
    expected = batch.rewards.T + learner.config.gamma * torch.minimum(q1, q2)
    assert torch.allclose(learner.td_target(batch), expected)


def test_target_smoothing_noise_is_clipped_then_the_actions_are():
    learner = make_learner("neighbours", target_noise=10.0, target_noise_clip=0.3)
    batch = random_batch(learner, batch=256)
    plain = learner.actor(batch.next_obs.transpose(0, 1), learner.actor_target)
    smoothed = learner.target_actions(batch.next_obs)
    inside = (plain.abs() < 0.7) & (smoothed.abs() < 1.0)  # where the final clip cannot act
    deviation = (smoothed - plain)[inside].abs()
    assert deviation.max() <= 0.3 + 1e-6
    assert (deviation > 0.3 - 1e-6).float().mean() > 0.95  # σ ≫ clip: nearly all at the bound
    assert smoothed.abs().max() <= 1.0
    again = learner.target_actions(batch.next_obs)
    assert not torch.equal(again, smoothed)  # fresh noise each call, from its own stream


def test_the_actor_and_targets_move_once_per_policy_delay():
    learner = make_learner("neighbours", policy_delay=2)
    batch = random_batch(learner)
    moved = []
    for _ in range(4):
        actor, target = learner.actor.params.detach().clone(), learner.critic_target.clone()
        critic = learner.critic.params.detach().clone()
        learner.update(batch)
        assert not torch.equal(critic, learner.critic.params)  # the critic moves every time
        moved.append((not torch.equal(actor, learner.actor.params),
                      not torch.equal(target, learner.critic_target)))  # fmt: skip
    assert moved == [(True, True), (False, False), (True, True), (False, False)]


def test_the_critics_warm_up_alone_then_the_policy_delay_counts_from_there():
    learner = make_learner("neighbours", critic_warmup=2, policy_delay=2)
    batch = random_batch(learner)
    moved = []
    for _ in range(5):
        actor, actor_target = learner.actor.params.detach().clone(), learner.actor_target.clone()
        critic_target = learner.critic_target.clone()
        losses = learner.update(batch)
        moved.append((not torch.equal(actor, learner.actor.params),
                      not torch.equal(actor_target, learner.actor_target),
                      not torch.equal(critic_target, learner.critic_target)))  # fmt: skip
        if len(moved) <= 2:  # no actor step yet: its losses.csv values are not numbers
            assert losses["actor_loss"].isnan().all()
    # warm-up: the critic targets follow, the actors wait; then actor steps at 3 and 5
    assert moved == [(False, False, True), (False, False, True), (True, True, True),
                     (False, False, False), (True, True, True)]  # fmt: skip


def test_random_start_acts_uniformly_until_the_actors_first_update():
    learner = make_learner("neighbours", random_start=True, critic_warmup=1)
    obs = random_batch(learner, batch=4000).obs  # [B, N, D] as E environments
    policy = learner.act(obs)
    assert torch.equal(learner.act(obs, 0.0), policy)  # evaluation: always the actors
    g = torch.Generator().manual_seed(3)
    explored = learner.act(obs, 0.1, g)
    assert explored.abs().max() <= 1.0
    # uniform on [-1, 1]: mean 0, variance 1/3, whatever the actors output
    assert abs(explored.mean().item()) < 0.02 and abs(explored.var().item() - 1 / 3) < 0.02
    assert (explored - policy).abs().mean() > 0.3
    batch = random_batch(learner)
    learner.update(batch)  # the warm-up's critic-only update
    assert not learner.actor_has_learnt
    learner.update(batch)  # the actors' first
    assert learner.actor_has_learnt
    noisy = learner.act(obs, 0.1, g)
    assert (noisy - learner.act(obs)).abs().max() <= 0.1 * 6  # the actors plus noise again


def test_critic_layer_norm_reaches_the_learners_critics_and_not_its_actors():
    # the option set on a run's config: each hidden layer of both twin critics (and so of
    # their targets, the same networks with other weights) is normalised over its units, no
    # learned scale, by hand below; the actors stay plain MLPs
    from mad3pg.training import build_learner

    config = config_from_options({"algo": "mad3pg", "critic_layer_norm": True,
                                  "twin_critics": True, "hidden": 8})  # fmt: skip
    learner = build_learner(config)
    ln = torch.nn.functional.layer_norm
    for net, params in ((learner.critic, None), (learner.critic2, None),
                        (learner.critic, learner.critic_target)):  # fmt: skip
        x = torch.randn(3, 4, net.in_features, generator=torch.Generator().manual_seed(0))
        (w1, b1), (w2, b2), (w3, b3) = net.layers(params)
        by_hand = ln(ln(x @ w1 + b1, (8,)).relu() @ w2 + b2, (8,)).relu() @ w3 + b3
        plain = ((x @ w1 + b1).relu() @ w2 + b2).relu() @ w3 + b3
        assert torch.allclose(net(x, params), by_hand, atol=1e-5)
        assert not torch.allclose(by_hand, plain, atol=1e-3)  # the norm changes the output
    x = torch.randn(3, 4, learner.actor.in_features)
    (w1, b1), (w2, b2), (w3, b3) = learner.actor.layers()
    plain = torch.tanh(((x @ w1 + b1).relu() @ w2 + b2).relu() @ w3 + b3)
    assert torch.allclose(learner.actor(x), plain, atol=1e-6)


def test_the_twin_targets_move_by_polyak_tau_each_after_its_own_critic():
    """θ'_2 ← 0.75·θ'_2 + 0.25·θ_2 (τ = 0.25), as critic 1's target follows critic 1; each
    target starts as a copy of its own critic."""
    learner = make_learner("neighbours", twin_critics=True, tau=0.25)
    assert torch.equal(learner.critic2_target, learner.critic2.params)
    assert not torch.equal(learner.critic2.params, learner.critic.params)  # drawn apart
    target1, target2 = learner.critic_target.clone(), learner.critic2_target.clone()
    learner.update(random_batch(learner))
    critic1, critic2 = learner.critic.params.detach(), learner.critic2.params.detach()
    torch.testing.assert_close(learner.critic_target, 0.75 * target1 + 0.25 * critic1)
    torch.testing.assert_close(learner.critic2_target, 0.75 * target2 + 0.25 * critic2)


def test_a_learner_with_every_option_resumes_from_its_state_bit_for_bit():
    learner = make_learner("neighbours", **TD3)
    batch = random_batch(learner)
    learner.update(batch)
    twin = make_learner("neighbours", **TD3)
    twin.load_state_dict(copy.deepcopy(learner.state_dict()))  # as from disk: nothing shared
    for _ in range(3):
        a, b = learner.update(batch), twin.update(batch)
        assert all(torch.equal(a[k], b[k]) for k in a)
    assert torch.equal(learner.critic2.params, twin.critic2.params)


def trained_whole_and_resumed(config, tmp_path, stop_after: int):
    """Train ``config`` once through and once killed after ``stop_after`` episodes and
    resumed; assert both end with the same evaluation. -> (the whole run, its rewards)"""
    whole = train(config, tmp_path / "whole", progress=False)
    train(config, tmp_path / "cut", progress=False, stop_after_episodes=stop_after)
    resumed = train(config, tmp_path / "cut", progress=False, resume=True)
    rewards = [json.loads((r / "eval.json").read_text())["episode_rewards"]
               for r in (whole, resumed)]  # fmt: skip
    assert rewards[0] == rewards[1]
    return whole, rewards[0]


@pytest.mark.parametrize("options", [TD3, {"critic_warmup": 1, "random_start": True}])
def test_a_run_with_options_trains_resumes_and_differs_from_the_default(tmp_path, options):
    plain = {"algo": "mad3pg", "episodes": 20, "num_envs": 4, "eval_every": 8,
               "eval_episodes": 4, "final_eval_episodes": 8, "learning_starts": 300,
               "checkpoint_every": 8, "batch_size": 64}  # fmt: skip
    config = config_from_options({**plain, **options})
    _, rewards = trained_whole_and_resumed(config, tmp_path, stop_after=12)  # after 1 update
    default = train(config_from_options(plain), tmp_path / "plain", progress=False)
    assert json.loads((default / "eval.json").read_text())["episode_rewards"] != rewards


def _study():
    return load_script("experiments/ddpg_tuned.py")


def test_the_tuned_study_changes_only_its_variants_options():
    from mad3pg.reproduce.grid import RunSpec
    from mad3pg.reproduce.runner import run_config

    study = _study()
    base = run_config(RunSpec("maddpg", "paper-n5-a1", "private", 3), 25_000, None, "cpu")
    for variant, (options, _) in study.VARIANTS.items():
        config = study.variant_config(variant, "maddpg", "paper-n5-a1", 3)
        learner = config.learner
        assert {k: getattr(learner, k) for k in options} == options
        changed = {k for k, v in vars(learner).items() if getattr(base.learner, k) != v}
        assert changed == {k for k, v in options.items() if getattr(base.learner, k) != v}
        assert config.to_dict() | {"learner": None} == base.to_dict() | {"learner": None}
    assert study.record("default", "mad3pg", "paper-n3", 0).parent == study.REPRODUCTION


def test_the_curve_check_reads_the_worst_bin_after_the_first_thousand(tmp_path):
    curve = tmp_path / "curve.csv"
    curve.write_text("episode,reward_mean,distance_mean,wall_seconds\n"
                     "500,-0.9,1,1\n1000,-0.8,1,1\n1500,-0.02,1,1\n2000,-0.05,1,1\n")  # fmt: skip
    assert _study().worst_after(curve) == -0.05


def _steps(rewards, terminated=None):
    """One-step transitions of 2 copies × 1 agent: obs = step index, next_obs = index + 1."""
    from mad3pg.buffers import Transitions

    steps = []
    for t, r in enumerate(rewards):
        term = torch.tensor(terminated[t] if terminated else [False, False])
        steps.append(Transitions(
            obs=torch.full((2, 1, 1), float(t)), actions=torch.zeros(2, 1, 2),
            rewards=torch.tensor(r, dtype=torch.float32)[:, None],
            next_obs=torch.full((2, 1, 1), float(t + 1)), terminated=term,
            truncated=torch.tensor([t == len(rewards) - 1] * 2)))  # fmt: skip
    return steps


def test_n_step_returns_by_hand_with_the_episode_end_and_a_termination():
    from mad3pg.buffers import NStepReturns

    g = 0.5
    rewards = [[1.0, 1.0], [2.0, 2.0], [4.0, 4.0], [8.0, 8.0]]
    terminated = [[False, False], [False, True], [False, False], [False, False]]
    returns = NStepReturns(3, g)
    out = []
    for step in _steps(rewards, terminated):
        out += returns.push(step)
    assert len(out) == 2  # steps 0 and 1 are complete after 3 and 4 steps
    out += returns.flush()  # steps 2 and 3: 2 and 1 steps left in the episode
    first = out[0]
    assert first.rewards[:, 0].tolist() == [1 + g * 2 + g * g * 4, 1 + g * 2]  # copy 1 ends
    assert first.terminated.tolist() == [False, True]
    assert first.next_obs[:, 0, 0].tolist() == [3.0, 3.0]
    assert first.discount.tolist() == [g**3, g**3]
    tail = out[-1]
    assert tail.rewards[:, 0].tolist() == [8.0, 8.0] and tail.discount.tolist() == [g, g]
    assert tail.next_obs[:, 0, 0].tolist() == [4.0, 4.0] and bool(tail.truncated.all())
    assert [t.obs[0, 0, 0].item() for t in out] == [0.0, 1.0, 2.0, 3.0]


def test_the_target_discounts_an_m_step_transition_by_its_own_gamma_power():
    learner = make_learner("neighbours")
    batch = random_batch(learner)
    one_step = learner.td_target(batch)
    q_next = (one_step - batch.rewards.T) / learner.config.gamma
    discount = torch.linspace(0.1, 0.9, batch.obs.shape[0])
    n_step = learner.td_target(batch._replace(discount=discount))
    assert torch.allclose(n_step, batch.rewards.T + discount[None, :] * q_next, atol=1e-5)


def test_an_n_step_run_fills_the_replay_with_discounts_and_resumes(tmp_path):
    options = {"algo": "ddpg", "episodes": 12, "num_envs": 4, "eval_every": 4,
               "eval_episodes": 4, "final_eval_episodes": 8, "learning_starts": 300,
               "checkpoint_every": 4, "batch_size": 64, "n_step": 3}  # fmt: skip
    config = config_from_options(options)
    whole, _ = trained_whole_and_resumed(config, tmp_path, stop_after=4)
    state = torch.load(whole / "checkpoint.pt", weights_only=True)
    discounts = next(v for k, v in _flat_items(state) if k.endswith("discount"))
    gamma = config.learner.gamma
    assert torch.allclose(discounts.unique(), torch.tensor([gamma**3, gamma**2, gamma]))


def _flat_items(state, prefix=""):
    for key, value in state.items():
        if isinstance(value, dict):
            yield from _flat_items(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value
