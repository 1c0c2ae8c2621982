"""Shared-parameter learners (``--share-params``) and κ-hop critics (``--critic-hops``): the
set encoder's invariances, the views on a hand-drawn graph, critics blind outside their view,
one update against Algorithm 1 written out, a killed run resumed, and a policy on other graphs.
"""

import copy
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from mad3pg.algorithms.critic_views import hop_view
from mad3pg.algorithms.ddpg_family import DDPGConfig, DDPGFamily
from mad3pg.algorithms.learner import LearnerSpec
from mad3pg.algorithms.ppo import PPOConfig
from mad3pg.algorithms.set_encoders import SetEncoder, SharedActor, SlotLayout
from mad3pg.algorithms.shared_ddpg import SharedDDPG
from mad3pg.algorithms.shared_ppo import SharedPPO
from mad3pg.buffers import Transitions
from mad3pg.cli import main
from mad3pg.env.tracking import TrackingEnv
from mad3pg.topology import Topology
from mad3pg.training import RunFolderError, load_policy, train
from mad3pg.training.config import config_from_options

# 0 → 1 → 2 → 3 → 4 and 5 → 2 (α_ij > 0: i listens to j); 0 sees the target
SIX = Topology(
    [[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 1],
     [0, 0, 1, 0, 0, 0], [0, 0, 0, 1, 0, 0], [1, 0, 0, 0, 0, 0]],
    [1, 0, 0, 0, 0, 0], name="six",
)  # fmt: skip


def test_the_k_hop_views_of_a_hand_drawn_graph():
    def viewed(hops):
        view = hop_view(SIX, hops)
        return [sorted(view[i].nonzero().flatten().tolist()) for i in range(6)]

    assert viewed(0) == [[0], [1], [2], [3], [4], [5]]  # DDPG: itself
    assert viewed(1) == [[0], [0, 1], [1, 2, 5], [2, 3], [3, 4], [0, 5]]  # MAD3PG
    assert viewed(2) == [[0], [0, 1], [0, 1, 2, 5], [1, 2, 3, 5], [2, 3, 4], [0, 5]]
    assert viewed("all") == [list(range(6))] * 6  # MADDPG
    assert viewed(9) == [[0], [0, 1], [0, 1, 2, 5], [0, 1, 2, 3, 5], [0, 1, 2, 3, 4, 5], [0, 5]]


def _encoder_and_layout(topology: Topology):
    torch.manual_seed(0)
    return SetEncoder(4, 16), SlotLayout.build(topology)


def test_the_encoder_ignores_the_order_of_the_neighbour_slots_and_a_masked_slot():
    # agent 2 listens to 1 and 3 with the same weight; the target is agent 0's alone
    graph = Topology([[0, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 1], [1, 0, 0, 0]], [1, 0, 0, 0])
    encoder, layout = _encoder_and_layout(graph)
    obs = TrackingEnv(graph, num_envs=3).reset(seed=1)  # [3, 4, D], D = 4 + 4·2
    assert layout.neighbour[2].tolist() == [True, True]
    swapped = obs.clone()
    swapped[:, 2, 4:8], swapped[:, 2, 8:12] = obs[:, 2, 8:12], obs[:, 2, 4:8]
    torch.testing.assert_close(encoder(swapped, layout)[:, 2], encoder(obs, layout)[:, 2])
    # one more slot, padding (no neighbour, no target): whatever it holds changes nothing
    padded = torch.cat([obs, torch.randn(3, 4, 4)], dim=2)
    wider = SlotLayout(
        torch.cat([layout.neighbour, torch.zeros(4, 1, dtype=torch.bool)], dim=1),
        torch.cat([layout.target, torch.zeros(4, 1, dtype=torch.bool)], dim=1),
        torch.cat([layout.weight, torch.zeros(4, 1)], dim=1),
        4,
    )
    torch.testing.assert_close(encoder(padded, wider), encoder(obs, layout))


def test_the_encoder_is_its_formula_written_out_agent_by_agent():
    """h_i = ReLU(W [X_i, Σ_j α_ij X̃_j, β_i X̃_T, β_i, d_i, mean_j φ(α_ij X̃_j, α_ij)]) on a
    weighted graph where the slots are drawn by hand: 0 sees the target alone, 1 one
    neighbour, 2 two, 3 a neighbour and the target."""
    graph = Topology([[0, 0, 0, 0], [0.5, 0, 0, 0], [0, 0.3, 0, 0.7], [1, 0, 0, 0]],
                     [0.8, 0, 0, 0.4])  # fmt: skip
    encoder, layout = _encoder_and_layout(graph)
    obs = TrackingEnv(graph, num_envs=3).reset(seed=1)  # [3, 4, 4 + 4·2]
    slot = [obs[..., 4:8], obs[..., 8:12]]  # each [3, 4, 4]: the first and second slot
    zero = torch.zeros(3, 4)

    def phi(agent, k, alpha):
        weight = torch.full((3, 1), alpha)
        return torch.relu(encoder.slot(torch.cat([slot[k][:, agent], weight], dim=-1)))

    #          Σ α X̃_j,                  β X̃_T,         β,   d, mean φ
    by_hand = [(zero, slot[0][:, 0], 0.8, 0, torch.zeros(3, 16)),
               (slot[0][:, 1], zero, 0.0, 1, phi(1, 0, 0.5)),
               (slot[0][:, 2] + slot[1][:, 2], zero, 0.0, 2, (phi(2, 0, 0.3) + phi(2, 1, 0.7)) / 2),
               (slot[0][:, 3], slot[1][:, 3], 0.4, 1, phi(3, 0, 1.0))]  # fmt: skip
    got = encoder(obs, layout)
    for i, (summed, target, beta, degree, pooled) in enumerate(by_hand):
        scalars = torch.tensor([[beta, float(degree)]]).expand(3, 2)
        features = torch.cat([obs[:, i, :4], summed, target, scalars, pooled], dim=-1)
        torch.testing.assert_close(got[:, i], torch.relu(encoder.merge(features)), msg=f"{i}")


def test_one_actor_reads_every_graph():
    actor = SharedActor(4, 16)
    for name in ("paper-n3", "tree-10", "grid-4x5", "chain-20"):
        env = TrackingEnv(name, num_envs=2)
        actions = actor(env.reset(seed=0), SlotLayout.build(env.topology))
        assert actions.shape == (2, env.num_agents, 2) and actions.abs().max() <= 1


def _batch(env: TrackingEnv, steps: int, generator: torch.Generator) -> Transitions:
    obs = env.reset(seed=0)
    rows = []
    for _ in range(steps):
        actions = torch.rand(env.num_envs, env.num_agents, 2, generator=generator) * 2 - 1
        next_obs, rewards, terminated, truncated, _ = env.step(actions)
        rows.append((obs, actions, rewards, next_obs, terminated, truncated))
        obs = next_obs
    return Transitions(*(torch.cat(field) for field in zip(*rows)))


@pytest.mark.parametrize("hops", [1, 2])
def test_a_critic_is_blind_outside_its_view_after_updates(hops):
    config = DDPGConfig(critic_hops=hops, batch_size=8)
    env = TrackingEnv(SIX, num_envs=4)
    spec = LearnerSpec(SIX, tuple(env.obs_sizes), env.obs_dim, critic_view="neighbours")
    generator = torch.Generator().manual_seed(0)
    batch = _batch(env, 3, generator)
    shared = SharedDDPG.from_spec(spec, config, generator=generator)
    per_agent = DDPGFamily(SIX, list(env.obs_sizes), env.obs_dim, "neighbours", config)
    for learner in (shared, per_agent):
        for _ in range(hops):
            learner.update(batch)
        outside = ~hop_view(SIX, hops)  # outside[i, j]: j is not in critic i's view
        for i, j in outside.nonzero().tolist():
            changed = batch._replace(obs=batch.obs.clone(), actions=batch.actions.clone())
            changed.obs[:, j] += 3.0
            changed.actions[:, j] = -changed.actions[:, j]
            before, after = (_q(learner, b)[:, i] for b in (batch, changed))
            torch.testing.assert_close(after, before, msg=f"critic {i} saw agent {j}")


def _q(learner, batch: Transitions) -> torch.Tensor:
    """Every critic's Q on the batch's own actions.  -> [B, N]"""
    with torch.no_grad():
        if isinstance(learner, SharedDDPG):
            return learner._q(learner.critic, batch.obs, batch.actions, batch.actions, None)
        return learner.critic(learner.critic_input(batch.obs, batch.actions)).squeeze(-1).T


def test_one_update_is_algorithm_1_written_out():
    """One agent: the critic step minimises mean (y − Q)², y = r + γ·Q'(o', μ'(o')), with one
    clipped Adam step; the actor step ascends Q(o, μ(o)) less 1e-3·mean(pre²)."""
    graph = Topology([[0.0]], [1.0], name="one")
    env = TrackingEnv(graph, num_envs=8)
    config = DDPGConfig(batch_size=8, tau=0.25)
    spec = LearnerSpec(graph, tuple(env.obs_sizes), env.obs_dim, critic_view="self")
    learner = SharedDDPG.from_spec(spec, config, generator=torch.Generator().manual_seed(1))
    batch = _batch(env, 2, torch.Generator().manual_seed(2))
    critic = {k: v.clone() for k, v in learner.critic.state_dict().items()}
    actor = {k: v.clone() for k, v in learner.actor.state_dict().items()}

    def q(params, obs, actions):
        net = learner.critic
        view, others = learner.critic_index, learner.others[None]
        args = (obs, actions, actions, view, others, learner.layout)
        return torch.func.functional_call(net, params, args)

    with torch.no_grad():
        mu = torch.func.functional_call(learner.actor, actor, (batch.next_obs, learner.layout))
        y = batch.rewards + config.gamma * q(critic, batch.next_obs, mu)  # no terminal steps
    params = {k: v.clone().requires_grad_() for k, v in critic.items()}
    loss = (y - q(params, batch.obs, batch.actions)).square().mean()
    grads = torch.autograd.grad(loss, list(params.values()))
    expected = _adam_step(list(params.values()), grads, config.lr_critic, config.grad_clip)
    learner.update(batch)
    for (name, value), want in zip(learner.critic.state_dict().items(), expected):
        torch.testing.assert_close(value, want, msg=name)
    # the critic target moved a quarter of the way (τ = 0.25) towards the updated critic
    for name, value in learner.targets["critic"].items():
        now = learner.critic.state_dict()[name]
        torch.testing.assert_close(value, 0.75 * critic[name] + 0.25 * now)


def test_the_shared_td_target_is_td3s_written_out():
    """y_i = r_i + γ^m·(1 − terminal)·min_k Q'_k,i(o', ã'), ã' = clip(μ'(o') + clip(σ·ε, ±c),
    ±1): twin target critics, target noise from the learner's own generator (σ and c such
    that both clips act), an m-step discount and terminal steps, critics viewing neighbours."""
    env = TrackingEnv("tree-10", num_envs=8)
    config = DDPGConfig(twin_critics=True, target_noise=2.0, target_noise_clip=0.9, tau=0.5)
    spec = LearnerSpec(env.topology, tuple(env.obs_sizes), env.obs_dim, critic_view="neighbours")
    learner = SharedDDPG.from_spec(spec, config, generator=torch.Generator().manual_seed(1))
    learner.update(_batch(env, 1, torch.Generator().manual_seed(2)))  # targets ≠ critics
    terminated = torch.arange(8) % 2 == 1
    discount = torch.linspace(0.5, 0.99, 8)
    batch = _batch(env, 1, torch.Generator().manual_seed(3))
    batch = batch._replace(terminated=terminated, discount=discount)
    noise = torch.Generator().set_state(learner.noise_generator.get_state())

    with torch.no_grad():
        mu = torch.func.functional_call(learner.actor, learner.targets["actor"],
                                        (batch.next_obs, learner.layout))  # fmt: skip
        epsilon = torch.randn(mu.shape, generator=noise)
        smoothed = mu + (2.0 * epsilon).clamp(-0.9, 0.9)
        actions = smoothed.clamp(-1.0, 1.0)
        # somewhere each clip decides: the noise's within the action bound, and the bound
        assert ((2.0 * epsilon).abs() > 0.9)[smoothed.abs() < 1].any()
        assert (smoothed.abs() > 1).any()

        def q(name):
            args = (batch.next_obs, actions, actions, learner.critic_index, learner.others[None],
                    learner.layout)  # fmt: skip
            net = learner.critic if name == "critic" else learner.critic2
            return torch.func.functional_call(net, learner.targets[name], args)

        twins = q("critic"), q("critic2")
        assert not torch.equal(*twins)
        bootstrap = (discount * (~terminated).float())[:, None] * torch.minimum(*twins)
    torch.testing.assert_close(learner.td_target(batch), batch.rewards + bootstrap)


def _flat(tensors: dict) -> torch.Tensor:
    return torch.cat([v.flatten() for v in tensors.values()])


@pytest.mark.parametrize("delay", [1, 2])
def test_the_shared_critic_warms_up_alone_then_the_policy_delay_counts_from_there(delay):
    env = TrackingEnv("paper-n3", num_envs=8)
    config = DDPGConfig(critic_warmup=2, policy_delay=delay, batch_size=8)
    spec = LearnerSpec(env.topology, tuple(env.obs_sizes), env.obs_dim, critic_view="neighbours")
    learner = SharedDDPG.from_spec(spec, config, generator=torch.Generator().manual_seed(1))
    batch = _batch(env, 1, torch.Generator().manual_seed(2))
    moved = []
    for _ in range(5):
        actor, actor_target = _flat(learner.actor.state_dict()), _flat(learner.targets["actor"])
        critic_target = _flat(learner.targets["critic"])
        learner.update(batch)
        after = (_flat(learner.actor.state_dict()), _flat(learner.targets["actor"]),
                 _flat(learner.targets["critic"]))  # fmt: skip
        moved.append(tuple(not torch.equal(*pair) for pair in
                           zip((actor, actor_target, critic_target), after)))  # fmt: skip
    # warm-up: the critic target follows, the actor waits; then an actor step every
    # ``delay`` updates from the third
    warm, step, wait = (False, False, True), (True, True, True), (False, False, False)
    assert moved == [warm, warm, step, step if delay == 1 else wait, step]


def test_layer_norm_makes_the_shared_critic_blind_to_its_hidden_layers_scale():
    """LN(c·x) = LN(x) for c > 0 (up to LN's ε): with ``critic_layer_norm`` doubling the
    hidden layer's weights and bias leaves Q as it was; without it, Q changes."""
    env = TrackingEnv("tree-10", num_envs=8)
    batch = _batch(env, 1, torch.Generator().manual_seed(2))
    spec = LearnerSpec(env.topology, tuple(env.obs_sizes), env.obs_dim, critic_view="neighbours")
    for layer_norm in (True, False):
        config = DDPGConfig(critic_layer_norm=layer_norm)
        learner = SharedDDPG.from_spec(spec, config, generator=torch.Generator().manual_seed(1))
        q = learner._q(learner.critic, batch.obs, batch.actions, batch.actions, None)
        with torch.no_grad():
            for param in learner.critic.hidden.parameters():
                param.mul_(2.0)
        doubled = learner._q(learner.critic, batch.obs, batch.actions, batch.actions, None)
        # LN's ε (1e-5) under the hidden layer's variance leaves ~5e-4; without LN, ~0.07
        assert ((doubled - q).abs().max() < 0.005) == layer_norm


@pytest.mark.parametrize("grad_clip", [100.0, 0.01], ids=["unclipped", "clipped"])
def test_one_shared_ppo_step_is_the_pooled_ppo_loss_written_out(grad_clip):
    """epochs = minibatches = 1 on a one-step rollout (ratio 1): the gradient the optimiser
    receives is that of the PPO loss over every agent's steps pooled, written out with
    torch.distributions: A = r + γ·(1 − terminated)·V(o') − V(o) normalised over all agents and
    steps, one log σ, and each network's whole gradient clipped to its norm limit (actor with
    log σ), here a limit that no gradient reaches and one that every gradient passes."""
    env = TrackingEnv("tree-10", num_envs=16)  # degrees 1 to 4: the slots differ by agent
    config = PPOConfig(epochs=1, minibatches=1, gamma=0.9, entropy_coef=0.05, value_coef=0.5,
                       hidden=16, grad_clip=grad_clip)  # fmt: skip
    learner = SharedPPO(env.topology, config, generator=torch.Generator().manual_seed(0))
    step = _batch(env, 1, torch.Generator().manual_seed(3))
    terminated = torch.arange(16) % 2 == 0  # half the envs end at a terminal step
    rollout = step._replace(terminated=terminated, truncated=~terminated)
    rollout = Transitions(*(field[None] for field in rollout[:6]))  # [T = 1, E, ...]
    before = copy.deepcopy(learner)
    captured = {}

    def record():
        captured.update(actor=[p.grad.clone() for p in learner.actor.parameters()],
                        log_std=learner.log_std.grad.clone(),
                        critic=[p.grad.clone() for p in learner.critic.parameters()])  # fmt: skip

    learner.optimizer.step = record
    learner.learn(rollout, torch.Generator().manual_seed(1))

    layout = before.layout
    value = before.critic(step.obs, layout)  # [E, N]
    with torch.no_grad():
        bootstrap = 0.9 * (~terminated).float()[:, None] * before.critic(step.next_obs, layout)
    advantage = (step.rewards + bootstrap - value).detach()
    returns = advantage + value.detach()
    normalised = (advantage - advantage.mean()) / (advantage.std() + 1e-8)
    dist = torch.distributions.Normal(before.actor(step.obs, layout), before.log_std.exp())
    log_prob = dist.log_prob(step.actions).sum(-1)
    ratio = torch.exp(log_prob - log_prob.detach())
    policy_loss = -torch.minimum(ratio * normalised, ratio.clamp(0.8, 1.2) * normalised).mean()
    entropy = dist.entropy().sum(-1).mean()
    loss = policy_loss + 0.5 * 0.5 * (value - returns).square().mean() - 0.05 * entropy
    loss.backward()

    def clipped(grads):
        norm = torch.cat([g.flatten() for g in grads]).norm().item()
        assert (norm > grad_clip) == (grad_clip < 1)
        return [g * min(1.0, grad_clip / (norm + 1e-6)) for g in grads]

    actor = clipped([*(p.grad for p in before.actor.parameters()), before.log_std.grad])
    for got, want in zip([*captured["actor"], captured["log_std"]], actor, strict=True):
        torch.testing.assert_close(got, want)
    critic = clipped([p.grad for p in before.critic.parameters()])
    for got, want in zip(captured["critic"], critic, strict=True):
        torch.testing.assert_close(got, want)


@pytest.mark.parametrize("neighbourhood", [False, True])
def test_the_actor_step_follows_its_own_critic_or_every_critic_that_reads_it(neighbourhood):
    """The actor's first step descends −mean_{b,j} Q_j(o, a_view, μ(o_j)) + 1e-3·mean(pre²) on
    the critic just updated, a_view the viewed agents' actions: the buffer's, or with
    ``neighbourhood_actor`` the policy's, so a_i is pushed by Q_i and by the critics of the
    agents that observe i."""
    config = DDPGConfig(batch_size=24, share_params=True, neighbourhood_actor=neighbourhood)
    env = TrackingEnv(SIX, num_envs=4)
    spec = LearnerSpec(SIX, tuple(env.obs_sizes), env.obs_dim, critic_view="neighbours")
    learner = SharedDDPG.from_spec(spec, config, generator=torch.Generator().manual_seed(1))
    batch = _batch(env, 1, torch.Generator().manual_seed(2))
    start = copy.deepcopy(learner.actor)
    learner.update(batch)
    params = list(start.parameters())
    actions, pre = start.forward_with_preactivation(batch.obs, learner.layout)
    viewed = actions if neighbourhood else batch.actions
    q = learner._q(learner.critic, batch.obs, viewed, actions, None)
    loss = -q.mean() + config.actor_reg * pre.square().mean()
    grads = torch.autograd.grad(loss, params, retain_graph=True)
    expected = _adam_step(params, grads, config.lr_actor, config.grad_clip)
    for (name, value), want in zip(learner.actor.state_dict().items(), expected):
        torch.testing.assert_close(value, want, msg=name)
    # and the two objectives differ: critics 1 and 5 read agent 0's action, 2 reads 1's and 5's
    other = learner._q(learner.critic, batch.obs, batch.actions if neighbourhood else actions,
                       actions, None)  # fmt: skip
    other_grads = torch.autograd.grad(-other.mean() + config.actor_reg * pre.square().mean(),
                                      params)  # fmt: skip
    assert any(not torch.allclose(a, b) for a, b in zip(grads, other_grads))


def test_the_neighbourhood_actor_needs_shared_parameters():
    with pytest.raises(ValueError, match="neighbourhood_actor needs share_params"):
        DDPGConfig(neighbourhood_actor=True)


def _adam_step(params, grads, lr: float, clip: float) -> list[torch.Tensor]:
    """Adam's first step (bias-corrected: a step of lr·g/(|g| + ε)) after clipping the whole
    gradient to norm ``clip``."""
    norm = torch.sqrt(sum(g.square().sum() for g in grads))
    scale = min(1.0, clip / (float(norm) + 1e-6))
    return [
        (p - lr * (g * scale) / ((g * scale).abs() + 1e-8)).detach() for p, g in zip(params, grads)
    ]


TINY = {"algo": "mad3pg", "share_params": True, "episodes": 20, "num_envs": 5, "batch_size": 32,
        "buffer_size": 800, "learning_starts": 300, "update_every": 50, "checkpoint_every": 10,
        "eval_every": 0, "final_eval_episodes": 10}  # fmt: skip


PPO_TINY = {"algo": "ppo", "share_params": True, "episodes": 20, "num_envs": 5,
            "checkpoint_every": 10, "eval_every": 0, "final_eval_episodes": 10}  # fmt: skip
DQN_TINY = {**TINY, "algo": "dqn"}
MESSAGES_TINY = {**PPO_TINY, "message_rounds": 2}
SHARED = pytest.mark.parametrize("tiny", [TINY, PPO_TINY, DQN_TINY, MESSAGES_TINY],
                                 ids=["mad3pg", "ppo", "dqn", "ppo-messages"])  # fmt: skip


@SHARED
def test_a_shared_run_killed_after_its_checkpoint_resumes_bit_identically(tmp_path, tiny):
    whole = train(config_from_options(tiny), tmp_path / "whole", progress=False)
    options = [f"--{k.replace('_', '-')}={v}" for k, v in tiny.items() if k != "share_params"]
    command = [sys.executable, "-m", "mad3pg.cli", "train", "--share-params", *options,
               "--threads", "1", "--no-progress", "--out", str(tmp_path / "killed")]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    checkpoint = tmp_path / "killed" / "checkpoint.pt"
    while process.poll() is None and not checkpoint.exists():
        time.sleep(0.02)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    if (tmp_path / "killed" / "eval.json").exists():
        pytest.skip("the run finished before it could be killed")
    assert main(["train", "--resume", "--out", str(tmp_path / "killed"), "--no-progress"]) == 0
    a, b = (json.loads((run / "eval.json").read_text()) for run in (whole, tmp_path / "killed"))
    assert a["episode_rewards"] == b["episode_rewards"]
    strip = [line.rsplit(",", 1)[0] for line in (whole / "metrics.csv").read_text().split()]
    again = (tmp_path / "killed" / "metrics.csv").read_text().split()
    assert [line.rsplit(",", 1)[0] for line in again] == strip  # wall seconds left out


@SHARED
def test_a_shared_policy_runs_on_other_graphs_and_a_per_agent_one_is_refused(
    tmp_path, capsys, tiny
):
    shared = train(config_from_options({**tiny, "topology": "tree-10"}), tmp_path / "s",
                   progress=False)  # fmt: skip
    for graph in ("chain-20", "grid-4x5"):
        out = tmp_path / f"{graph}.json"
        assert main(["evaluate", str(shared), "--topology", graph, "--out", str(out),
                     "--episodes", "4"]) == 0  # fmt: skip
        result = json.loads(out.read_text())
        assert result["topology"] == graph and len(result["per_agent"]) == int(
            graph.split("-")[1].replace("4x5", "20")
        )
    alone = {k: v for k, v in tiny.items() if k != "message_rounds"}  # a shared actor's option
    per_agent = train(config_from_options({**alone, "topology": "tree-10", "share_params": False}),
                      tmp_path / "p", progress=False)  # fmt: skip
    assert main(["evaluate", str(per_agent), "--topology", "chain-20", "--out",
                 str(tmp_path / "x.json")]) == 2  # fmt: skip
    error = capsys.readouterr().err
    assert "10 per-agent actors" in error and "chain-20 has 20 agents" in error
    # as many agents, other observation sizes: refused too
    assert main(["evaluate", str(per_agent), "--topology", "grid-2x5", "--out",
                 str(tmp_path / "x.json")]) == 2  # fmt: skip
    assert "grid-2x5 has 10 agents with sizes [16, 16, 16, 16, 12" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()
    snapshot = sorted((shared / "policies").glob("episode_*.pt"))[-1]  # after episode 20
    with pytest.raises(RunFolderError, match="holds the policy after episode 20"):
        load_policy(snapshot, episode=10)
    assert main(["evaluate", str(shared), "--topology", "chain-20"]) == 2  # eval.json is its own
    assert "needs --out" in capsys.readouterr().err


def test_a_law_runs_on_any_graph_as_the_same_law_there(tmp_path):
    """A fixed controller has nothing fitted to its graph: a linear law's run folder from
    tree-10 evaluates on grid-4x5 exactly as those gains do when run there."""
    from mad3pg.algorithms.consensus import linear_local_action
    from mad3pg.env.physics import ContactModel
    from mad3pg.env.tracking import SlotLayout, TrackingConfig
    from mad3pg.evaluation import evaluate_policy
    from mad3pg.topology import resolve_topology

    gains = (2.0, 0.5, 3.0, 1.0, -0.1, 0.5, 0.1, 1.0)
    law = ["--algo", "consensus", "--linear-gains", ",".join(map(str, gains))]
    run = tmp_path / "law"
    short = ["--episodes", "2", "--eval-every", "0", "--final-eval-episodes", "4"]
    assert main(["train", *law, "--topology", "tree-10", *short, "--out", str(run)]) == 0
    out = tmp_path / "grid.json"
    assert main(["evaluate", str(run), "--topology", "grid-4x5", "--episodes", "6", "--out",
                 str(out)]) == 0  # fmt: skip
    grid, config = resolve_topology("grid-4x5"), TrackingConfig()
    layout, contact = SlotLayout.build(grid), ContactModel.of(config)
    there = evaluate_policy(lambda obs: linear_local_action(obs, gains, layout, contact), grid,
                            config, 6, json.loads(out.read_text())["seed"])  # fmt: skip
    assert json.loads(out.read_text())["episode_rewards"] == there["episode_rewards"]


def test_the_mpc_moves_to_another_graph_and_per_agent_actors_do_not():
    from mad3pg.training.policy import on_graph

    mpc = on_graph(config_from_options({"algo": "mpc", "topology": "paper-n3"}), "paper-n5-a1")
    assert mpc.graph.num_agents == 5 and mpc.algo == "mpc"
    with pytest.raises(ValueError, match="3 per-agent actors"):
        on_graph(config_from_options({"algo": "ppo", "topology": "paper-n3"}), "paper-n5-a1")


@pytest.mark.parametrize("tiny", [TINY, PPO_TINY], ids=["mad3pg", "ppo"])
def test_a_residual_actor_starts_at_the_consensus_law_and_learns_away_from_it(tmp_path, tiny):
    """--residual-law: the untrained actor is the law (on a tree, and with link flags), and
    a short run moves it; without --share-params the option is refused by name."""
    from mad3pg.algorithms.consensus import consensus_action
    from mad3pg.training.policy import build_learner, load_policy

    for graph, links in (("tree-10", {}), ("grid-4x5", {"link_failure": 0.3})):
        config = config_from_options({**tiny, "residual_law": True, "topology": graph, **links})
        env = TrackingEnv(graph, num_envs=6, **links)
        obs = env.reset(seed=3)
        law = consensus_action(obs, 4.0, 1.0, slot_width=5 if links else 4)
        assert torch.equal(build_learner(config).act(obs), law), graph
    config = config_from_options({**tiny, "residual_law": True, "topology": "paper-n3"})
    run = train(config, tmp_path / "run", progress=False)
    obs = TrackingEnv("paper-n3", num_envs=6).reset(seed=3)
    trained = load_policy(run)(obs)
    assert not torch.equal(trained, consensus_action(obs, 4.0, 1.0))
    assert (trained - consensus_action(obs, 4.0, 1.0)).abs().max() < 1.0  # a correction
    with pytest.raises(ValueError, match="option residual_law needs share_params"):
        config_from_options({**tiny, "share_params": False, "residual_law": True})


@pytest.mark.parametrize("tiny", [TINY, PPO_TINY], ids=["mad3pg", "ppo"])
def test_a_residual_actor_starts_at_the_law_with_the_gains_it_is_given(tiny):
    """--law-gain-p/-d: the untrained residual actor is the law at those gains (a graph's
    tuned ones), not at the defaults; the gains are refused without --residual-law."""
    from mad3pg.algorithms.consensus import consensus_action
    from mad3pg.training.policy import build_learner

    gains = {"residual_law": True, "law_gain_p": 2.5, "law_gain_d": 0.6, "topology": "grid-4x5"}
    obs = TrackingEnv("grid-4x5", num_envs=6).reset(seed=3)
    action = build_learner(config_from_options({**tiny, **gains})).act(obs)
    assert torch.equal(action, consensus_action(obs, 2.5, 0.6))
    assert not torch.equal(action, consensus_action(obs, 4.0, 1.0))
    only_p = build_learner(config_from_options({**tiny, **gains, "law_gain_d": None})).act(obs)
    assert torch.equal(only_p, consensus_action(obs, 2.5, 1.0))  # the law's own K_d
    with pytest.raises(ValueError, match="option law_gain_p needs residual_law"):
        config_from_options({**tiny, "law_gain_p": 2.5})
    with pytest.raises(ValueError, match="option law_gain_d must be non-negative"):
        config_from_options({**tiny, **gains, "law_gain_d": -1.0})


def test_a_saturated_residual_is_clipped_to_the_action_bound():
    """a_i = clip(u_i + tanh(pre), −1, 1): with the correction pinned at +1 (a large output
    bias) the action is the law's plus one, clipped where that passes the bound."""
    from mad3pg.algorithms.consensus import consensus_action

    obs = TrackingEnv("grid-4x5", num_envs=6).reset(seed=3)
    actor = SharedActor(4, 16, law_gains=(4.0, 1.0))
    with torch.no_grad():
        actor.out.bias.fill_(20.0)  # tanh(pre) = 1 to float precision
    law = consensus_action(obs, 4.0, 1.0)
    assert (law > 0).any()  # where the law plus one passes the bound
    action = actor(obs, SlotLayout.build(TrackingEnv("grid-4x5").topology))
    torch.testing.assert_close(action, (law + 1.0).clamp(-1.0, 1.0))


@pytest.mark.parametrize("tiny", [TINY, PPO_TINY], ids=["mad3pg", "ppo"])
def test_a_residual_actor_starts_at_the_law_that_answers_the_contacts(tiny):
    """--law-contact-compensation: the untrained residual actor is the consensus law with
    that contact_compensation (a policy file rebuilds it from its config); the option is
    refused without --residual-law."""
    from mad3pg.algorithms.consensus import Consensus, ConsensusConfig, consensus_action
    from mad3pg.algorithms.learner import LearnerSpec
    from mad3pg.env.physics import ContactModel
    from mad3pg.training.policy import build_learner

    options = {"residual_law": True, "law_gain_p": 1.5, "law_gain_d": 0.125,
               "law_contact_compensation": 1.0, "topology": "grid-4x5"}  # fmt: skip
    env = TrackingEnv("grid-4x5", num_envs=6)
    obs = env.reset(seed=3)
    for _ in range(30):  # until some trackers touch
        obs = env.step(consensus_action(obs, 4.0, 1.0))[0]
    spec = LearnerSpec(env.topology, tuple(env.obs_sizes), env.obs_dim,
                       contact=ContactModel.of(env.config))  # fmt: skip
    law = Consensus.from_spec(spec, ConsensusConfig(1.5, 0.125, contact_compensation=1.0))
    action = build_learner(config_from_options({**tiny, **options})).act(obs)
    torch.testing.assert_close(action, law.act(obs))
    assert not torch.allclose(action, consensus_action(obs, 1.5, 0.125))
    with pytest.raises(ValueError, match="option law_contact_compensation needs residual_law"):
        config_from_options({**tiny, "law_contact_compensation": 1.0})


@pytest.mark.parametrize("tiny", [TINY, PPO_TINY], ids=["mad3pg", "ppo"])
def test_a_residual_actor_starts_at_the_linear_law_it_is_given(tiny):
    """--law-linear-gains: the untrained residual actor is the linear local law at those
    gains, its eighth on the observed contacts (here where trackers touch); the consensus
    law's gains are that law's first four, so (1.5, 0.125, 1.5, 0.125, 0, 0, 0, 1) is the law
    answering the contacts. A wrong count, a second law or no --residual-law is refused."""
    from mad3pg.algorithms.consensus import (
        Consensus,
        ConsensusConfig,
        consensus_action,
        linear_local_action,
    )
    from mad3pg.algorithms.learner import LearnerSpec
    from mad3pg.env.physics import ContactModel
    from mad3pg.training.policy import build_learner

    env = TrackingEnv("grid-4x5", num_envs=6)
    obs = env.reset(seed=3)
    for _ in range(30):  # until some trackers touch
        obs = env.step(consensus_action(obs, 4.0, 1.0))[0]
    layout, contact = SlotLayout.build(env.topology), ContactModel.of(env.config)
    linear = (2.7, 0.24, 1.9, 1.4, 0.36, -0.54, 0.23, 0.78)
    options = {"residual_law": True, "law_linear_gains": linear, "topology": "grid-4x5"}
    action = build_learner(config_from_options({**tiny, **options})).act(obs)
    assert torch.equal(action, linear_local_action(obs, linear, layout, contact))
    assert not torch.allclose(action, linear_local_action(obs, linear[:7], layout))
    spec = LearnerSpec(env.topology, tuple(env.obs_sizes), env.obs_dim, contact=contact)
    law = Consensus.from_spec(spec, ConsensusConfig(1.5, 0.125, contact_compensation=1.0))
    as_linear = (1.5, 0.125, 1.5, 0.125, 0.0, 0.0, 0.0, 1.0)
    torch.testing.assert_close(linear_local_action(obs, as_linear, layout, contact), law.act(obs))
    refused = (
        ({"law_linear_gains": linear}, "option law_linear_gains needs residual_law"),
        ({**options, "law_linear_gains": linear[:6]}, "takes 7 gains, or 8 with c, got 6"),
        ({**options, "law_gain_p": 2.0}, "law_linear_gains replaces law_gain_p"),
    )
    for given, message in refused:
        with pytest.raises(ValueError, match=message):
            config_from_options({**tiny, **given})
