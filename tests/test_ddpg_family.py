"""The DDPG-family learner: critic views against the graph, and the update math of Algorithm 1
against values computed independently here."""

import copy

import pytest
import torch

from mad3pg.algorithms.ddpg_family import DDPGConfig, DDPGFamily, critic_view
from mad3pg.buffers import Transitions
from mad3pg.env.tracking import TrackingEnv
from mad3pg.topology import Topology, resolve_topology

N5 = resolve_topology("paper-n5-a2")  # 1 ← 3, 2 ← 3 ← 4 ← 5 ← T (0-based: 0←2, 1←2, 2←3, 3←4)


def make_learner(view: str, topology=N5, **options) -> DDPGFamily:
    env = TrackingEnv(topology)
    return DDPGFamily(
        topology,
        env.obs_sizes,
        env.obs_dim,
        view,
        DDPGConfig(**options),
        generator=torch.Generator().manual_seed(0),
    )


def random_batch(learner: DDPGFamily, batch: int = 16, seed: int = 1) -> Transitions:
    g = torch.Generator().manual_seed(seed)
    n = learner.view.shape[0]
    d = learner.actor.in_features
    sizes = learner.actor.input_mask[:, :, 0].sum(dim=1).long()
    obs = torch.randn(batch, n, d, generator=g)
    next_obs = torch.randn(batch, n, d, generator=g)
    for i, size in enumerate(sizes.tolist()):  # padding is zero, as the env returns it
        obs[:, i, size:] = 0
        next_obs[:, i, size:] = 0
    return Transitions(
        obs=obs,
        actions=torch.rand(batch, n, 2, generator=g) * 2 - 1,
        rewards=torch.randn(batch, n, generator=g),
        next_obs=next_obs,
        terminated=torch.zeros(batch, dtype=torch.bool),
        truncated=torch.zeros(batch, dtype=torch.bool),
    )


def q_values(learner: DDPGFamily, obs, actions, params=None) -> torch.Tensor:
    return learner.critic(learner.critic_input(obs, actions), params).squeeze(-1)  # [N, B]


def viewed_agents(topology, view: str, i: int) -> list[int]:
    """Whom critic i reads, from the graph: itself, then the others it views in index order."""
    if view == "self":
        return [i]
    others = range(topology.num_agents) if view == "all" else topology.neighbours(i)
    return [i, *(j for j in others if j != i)]


def critic_input_by_hand(learner, topology, view, i, obs, actions) -> torch.Tensor:
    """Critic i's input [o_j, a_j] over its agents, zero-padded to the critic's width.  # [B, ·]"""
    x = torch.cat(
        [torch.cat([obs[:, j], actions[:, j]], dim=1) for j in viewed_agents(topology, view, i)],
        dim=1,
    )
    return torch.nn.functional.pad(x, (0, learner.critic.in_features - x.shape[1]))


@pytest.mark.parametrize("view", ["neighbours", "all", "self"])
def test_each_critic_reacts_exactly_to_the_agents_it_views(view):
    learner = make_learner(view)
    batch = random_batch(learner)
    base = q_values(learner, batch.obs, batch.actions)
    n = N5.num_agents
    for j in range(n):
        obs, actions = batch.obs.clone(), batch.actions.clone()
        size = int(learner.actor.input_mask[j].sum())
        obs[:, j, :size] += 1.0
        moved_by_obs = (q_values(learner, obs, batch.actions) - base).abs().amax(dim=1) > 1e-6
        actions[:, j] = -actions[:, j]
        moved_by_action = (q_values(learner, batch.obs, actions) - base).abs().amax(dim=1) > 1e-6
        for i in range(n):
            if view == "all":
                sees = True
            elif view == "self":
                sees = i == j
            else:  # MAD3PG: i itself and N_i, read off the graph here, not off the learner
                sees = i == j or j in N5.neighbours(i)
            assert bool(moved_by_obs[i]) == sees, (view, i, j)
            assert bool(moved_by_action[i]) == sees, (view, i, j)


def test_views_on_the_paper_graph():
    top = resolve_topology("paper-n3")  # 2 ← 1 ← T: agent 1 hears 0, agent 2 hears 1
    expected = torch.tensor([[1, 0, 0], [1, 1, 0], [0, 1, 1]], dtype=torch.bool)
    assert torch.equal(critic_view(top, "neighbours"), expected)
    assert critic_view(top, "all").all() and torch.equal(
        critic_view(top, "self"), torch.eye(3, dtype=torch.bool)
    )
    with pytest.raises(ValueError, match="critic view"):
        critic_view(top, "everyone")


def agent_mlp(params_row, net, x, agent, with_preactivation=False):
    """One agent's network evaluated by hand from its row of the stacked parameters."""
    layers = net.layers(params_row[None].expand(net.num_agents, -1))
    (w0, b0), (w1, b1), (w2, b2) = [(w[agent], b[agent]) for w, b in layers]
    w0 = w0 * net.input_mask[agent]
    h = torch.relu(x @ w0 + b0)
    h = torch.relu(h @ w1 + b1)
    pre = h @ w2 + b2
    out = torch.tanh(pre) if net.tanh_output else pre
    return (out, pre) if with_preactivation else out


def record_step_gradients(learner: DDPGFamily) -> dict[str, list[torch.Tensor]]:
    """Wrap the actor's and the critic's optimiser ``step`` to record the gradient each one
    is handed (after clipping), so a test sees what ``update()`` really descends."""
    seen = {"actor": [], "critic": []}
    for name, grads in seen.items():
        net, optimizer = getattr(learner, name), getattr(learner, f"{name}_optimizer")

        def step(*args, _step=optimizer.step, _net=net, _grads=grads, **kwargs):
            _grads.append(_net.params.grad.detach().clone())
            return _step(*args, **kwargs)

        optimizer.step = step
    return seen


def clip_by_hand(grad, net, scope: str, max_norm: float) -> torch.Tensor:
    """One agent's gradient row clipped by hand: as one vector (scope ``network``, like
    clip_grad_norm_), or each weight matrix and bias apart (``tensor``, like the MADDPG code's
    clip_by_norm per variable); a row holds each layer's weights, then its bias."""
    if scope == "network":
        pieces = [grad]
    else:
        sizes = [size for fan_in, fan_out in net.shapes for size in (fan_in * fan_out, fan_out)]
        pieces = grad.split(sizes)
    return torch.cat([g * min(1.0, max_norm / max(g.norm().item(), 1e-12)) for g in pieces])


def assert_clipped_first_adam_step(
    loss, row, seen, after, net, scope: str, max_norm: float, lr: float = 0.01, eps: float = 1e-8
) -> None:
    """``seen`` (the gradient update() handed its optimiser for this agent) is the autograd
    gradient of ``loss`` at ``row``, clipped by hand per ``scope``, and ``after`` is ``row``
    after one Adam step on it: from zero moments (m̂ = g, v̂ = g²), θ moves by lr·g/(|g| + ε)."""
    (grad,) = torch.autograd.grad(loss, row)
    assert (grad.abs() > 1e-4).sum() > 100
    clipped = clip_by_hand(grad, net, scope, max_norm)
    assert clipped.norm() < 0.99 * grad.norm()  # the clip binds here ...
    other = clip_by_hand(grad, net, {"tensor": "network", "network": "tensor"}[scope], max_norm)
    assert not torch.allclose(clipped, other, rtol=1e-2)  # ... and the scopes differ
    # rtol 1e-3: the code divides by norm + 1e-6, as clip_grad_norm_ does
    torch.testing.assert_close(seen, clipped, rtol=1e-3, atol=1e-7)
    step = row.detach() - after.detach()
    torch.testing.assert_close(step, lr * clipped / (clipped.abs() + eps), atol=1e-5, rtol=0)


@pytest.mark.parametrize("scope", ["tensor", "network"])
def test_critic_target_terminal_and_truncation_by_hand(scope):
    """The critic loss update() reports and the clipped gradient its optimiser gets equal
    mean_b (Q_i − y_i)² and its autograd gradient, with y_i built here by hand."""
    top = resolve_topology("paper-n3")
    # a limit of 0.2 makes the clip bind for every critic in either scope
    learner = make_learner("neighbours", top, gamma=0.9, grad_clip_scope=scope, grad_clip=0.2)
    batch = random_batch(learner, batch=6)
    terminated = torch.tensor([0, 1, 0, 0, 1, 0], dtype=torch.bool)
    truncated = torch.tensor([0, 0, 1, 0, 0, 1], dtype=torch.bool)
    batch = batch._replace(terminated=terminated, truncated=truncated)
    before = copy.deepcopy(learner)
    seen = record_step_gradients(learner)
    info = learner.update(batch)
    (critic_grad,) = seen["critic"]

    # independent target: target actors of every agent on o', then critic i's target net on
    # the joint (o', μ'(o')) with the agents outside its view having no weight
    for i in range(3):
        next_actions = torch.stack(
            [
                agent_mlp(before.actor_target[j], before.actor, batch.next_obs[:, j], j)
                for j in range(3)
            ],
            dim=1,
        )
        x = critic_input_by_hand(before, top, "neighbours", i, batch.next_obs, next_actions)
        q_next = agent_mlp(before.critic_target[i], before.critic, x, i).squeeze(-1)
        r = batch.rewards[:, i]
        # rows 1 and 4 terminated: y = r; rows 2 and 5 truncated by the time limit: they
        # still bootstrap, like the ordinary rows 0 and 3
        y = r + 0.9 * torch.tensor([1.0, 0.0, 1.0, 1.0, 0.0, 1.0]) * q_next

        critic_row = before.critic.params[i].detach().clone().requires_grad_()
        xa = critic_input_by_hand(before, top, "neighbours", i, batch.obs, batch.actions)
        q = agent_mlp(critic_row, before.critic, xa, i).squeeze(-1)
        # the loss update() regressed onto is mean_b (Q_i − y_i)² with this y, and not with
        # the targets of the two usual mistakes: bootstrapping everywhere, or stopping at
        # truncations too
        loss = (q - y).square().mean()
        torch.testing.assert_close(info["critic_loss"][i], loss.detach())
        for wrong in (r + 0.9 * q_next, r + 0.9 * (~(terminated | truncated)).float() * q_next):
            assert (info["critic_loss"][i] - (q - wrong).square().mean()).abs() > 1e-4
        # and its gradient at the old weights, clipped, is what the critic's optimiser got
        assert_clipped_first_adam_step(
            loss, critic_row, critic_grad[i], learner.critic.params[i], before.critic, scope, 0.2
        )


@pytest.mark.parametrize("scope", ["tensor", "network"])
def test_actor_loss_by_hand_and_no_leak_into_critic_or_other_actors(scope):
    """Actor i's clipped gradient in update() is that of −mean Q_i + 1e-3·mean(pre²) computed
    here through the updated critic, with every other action from the buffer."""
    top = resolve_topology("paper-n3")
    # actor gradients are small here (norms 0.02 to 0.09): a limit of 0.01 makes the clip bind
    learner = make_learner("all", top, grad_clip_scope=scope, grad_clip=0.01)
    batch = random_batch(learner, batch=8)
    before = copy.deepcopy(learner)
    seen = record_step_gradients(learner)
    learner.update(batch)
    (actor_grad,) = seen["actor"]
    critic_after_update = learner.critic.params.detach()
    for i in range(3):
        row = before.actor.params[i].detach().clone().requires_grad_()
        own, pre = agent_mlp(row, before.actor, batch.obs[:, i], i, with_preactivation=True)
        actions = batch.actions.clone()
        actions[:, i] = own  # every other action from the buffer
        x = critic_input_by_hand(learner, top, "all", i, batch.obs, actions)
        # the actor steps through the critic as updated in this same update (MADDPG code)
        q = agent_mlp(critic_after_update[i], learner.critic, x, i).squeeze(-1)
        loss = -q.mean() + 1e-3 * pre.square().mean()
        assert_clipped_first_adam_step(
            loss, row, actor_grad[i], learner.actor.params[i], before.actor, scope, 0.01
        )


def test_actor_step_leaves_the_critics_alone():
    learner = make_learner("neighbours")
    batch = random_batch(learner)
    learner.critic_optimizer.step = lambda: None  # freeze the critic step only
    critic_before = learner.critic.params.detach().clone()
    learner.update(batch)
    assert torch.equal(learner.critic.params.detach(), critic_before)
    assert learner.critic.params.grad is not None


def test_targets_move_by_polyak_tau():
    """θ' ← 0.75·θ' + 0.25·θ (τ = 0.25) for the actor targets and the critic targets."""
    learner = make_learner("self", tau=0.25)
    actor_target, critic_target = learner.actor_target.clone(), learner.critic_target.clone()
    learner.update(random_batch(learner))
    actor, critic = learner.actor.params.detach(), learner.critic.params.detach()
    assert not torch.allclose(critic, critic_target)  # the critics moved, so the test can see
    torch.testing.assert_close(learner.actor_target, 0.75 * actor_target + 0.25 * actor)
    torch.testing.assert_close(learner.critic_target, 0.75 * critic_target + 0.25 * critic)


@pytest.mark.parametrize("view", ["neighbours", "all"])
def test_current_policy_option_by_hand(view):
    """other_actions="current": actor i's step sees the others' current policies (from before
    the update, as the actor step runs before the targets move), with a_i = μ_i(o_i); the
    others' actions are constants, so actor i's gradient comes from critic i alone."""
    # actor gradients are small here (norms 0.01 to 0.1): a limit of 0.003 makes the clip bind
    learner = make_learner(view, other_actions="current", grad_clip=0.003)
    batch = random_batch(learner, batch=8)
    before = copy.deepcopy(learner)
    seen = record_step_gradients(learner)
    learner.update(batch)
    (actor_grad,) = seen["actor"]
    current = torch.stack(
        [agent_mlp(before.actor.params[j], before.actor, batch.obs[:, j], j) for j in range(5)],
        dim=1,
    ).detach()  # [B, N, A]
    for i in range(5):
        row = before.actor.params[i].detach().clone().requires_grad_()
        own, pre = agent_mlp(row, before.actor, batch.obs[:, i], i, with_preactivation=True)
        actions = current.clone()
        actions[:, i] = own
        x = critic_input_by_hand(learner, N5, view, i, batch.obs, actions)
        q = agent_mlp(learner.critic.params[i].detach(), learner.critic, x, i).squeeze(-1)
        loss = -q.mean() + 1e-3 * pre.square().mean()
        assert_clipped_first_adam_step(
            loss, row, actor_grad[i], learner.actor.params[i], before.actor, "tensor", 0.003
        )


def test_gradient_clip_is_per_agent():
    from mad3pg.networks import per_agent_clip_

    grad = torch.tensor([[3.0, 4.0], [0.3, 0.4]])
    norms = per_agent_clip_(grad, 0.5)
    torch.testing.assert_close(norms, torch.tensor([5.0, 0.5]))
    torch.testing.assert_close(grad[0], torch.tensor([0.3, 0.4]), atol=1e-6, rtol=0)
    torch.testing.assert_close(grad[1], torch.tensor([0.3, 0.4]), atol=1e-5, rtol=0)


def test_actions_are_bounded_and_noise_is_seeded():
    learner = make_learner("neighbours")
    obs = random_batch(learner).obs
    clean = learner.act(obs)
    assert clean.shape == (16, 5, 2) and clean.abs().max() <= 1
    a = learner.act(obs, 0.5, torch.Generator().manual_seed(3))
    b = learner.act(obs, 0.5, torch.Generator().manual_seed(3))
    assert torch.equal(a, b) and not torch.equal(a, clean) and a.abs().max() <= 1


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="other_actions"):
        DDPGConfig(other_actions="mine")
    with pytest.raises(ValueError, match="tau"):
        DDPGConfig(tau=0.0)
    with pytest.raises(ValueError, match="option grad_clip_scope must be one of network, tensor"):
        DDPGConfig(grad_clip_scope="layer")
    with pytest.raises(ValueError, match="option init must be one of torch, glorot"):
        DDPGConfig(init="he")


WEIGHTED_N5 = Topology(
    [[0, 0, 0.5, 0, 0], [0, 0, 2.0, 0, 0], [0, 0, 0, 1.5, 0], [0, 0, 0, 0, 0.25], [0] * 5],
    [0, 0, 0, 0, 3.0],
)


@pytest.mark.parametrize("topology", [WEIGHTED_N5, resolve_topology("grid-3x3")])
@pytest.mark.parametrize("view", ["neighbours", "all", "self"])
def test_gathered_critic_equals_the_masked_joint_critic(topology, view):
    """The masked form (every critic over the joint input [o_1..o_N, a_1..a_N], zero weights
    outside its view) with the gathered critic's weights moved to their joint positions gives
    the same Q: the gather drops exactly what the mask zeroed."""
    learner = make_learner(view, topology)
    batch = random_batch(learner, batch=32)
    n, d, a = topology.num_agents, learner.obs_dim, 2
    (w0, b0), *rest = learner.critic.layers()
    joint = torch.cat([batch.obs.reshape(32, -1), batch.actions.reshape(32, -1)], dim=1)
    for i in range(n):
        w_joint = torch.zeros(n * (d + a), w0.shape[2])
        for slot, j in enumerate(viewed_agents(topology, view, i)):
            rows = (
                w0[i, slot * (d + a) : (slot + 1) * (d + a)]
                * learner.critic.input_mask[i, slot * (d + a) : (slot + 1) * (d + a)]
            )
            w_joint[j * d : (j + 1) * d] = rows[:d]  # o_j's place in the joint input
            w_joint[n * d + j * a : n * d + (j + 1) * a] = rows[d:]  # a_j's place
        h = torch.relu(joint @ w_joint + b0[i])
        (w1, b1), (w2, b2) = [(w[i], b[i]) for w, b in rest]
        q_masked = (torch.relu(h @ w1 + b1) @ w2 + b2).squeeze(-1)
        q = q_values(learner, batch.obs, batch.actions)[i]
        torch.testing.assert_close(q, q_masked, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("view", ["neighbours", "all", "self"])
def test_after_training_unseen_agents_still_leave_q_and_target_q_unchanged(view):
    """K updates move every weight a critic has; an agent outside critic i's view still has no
    way into Q_i or Q'_i (exactly), and every agent inside it does."""
    learner = make_learner(view, WEIGHTED_N5)
    for k in range(5):
        learner.update(random_batch(learner, batch=64, seed=10 + k))
    batch = random_batch(learner, batch=16, seed=99)
    for params in (None, learner.critic_target):
        base = q_values(learner, batch.obs, batch.actions, params)
        for j in range(5):
            obs, actions = batch.obs.clone(), batch.actions.clone()
            obs[:, j, :4] += 0.5
            actions[:, j] = -actions[:, j]
            for changed in (q_values(learner, obs, batch.actions, params),
                            q_values(learner, batch.obs, actions, params)):  # fmt: skip
                for i in range(5):
                    sees = j in viewed_agents(WEIGHTED_N5, view, i)
                    assert torch.equal(changed[i], base[i]) != sees, (view, i, j)


# -- varying links: MAD3PG's critic i hears agent j only in the transitions where i ← j was up
COMPLETE_4 = resolve_topology("complete-4")  # every agent hears the 3 others (0 also T)


def linked_learner(**options) -> DDPGFamily:
    """MAD3PG on complete-4 with random link failures: agent i's env slots are its three
    neighbours in increasing order (then the target for agent 0, padding for the others)."""
    env = TrackingEnv(COMPLETE_4, link_failure=0.5)
    return DDPGFamily(COMPLETE_4, env.obs_sizes, env.obs_dim, "neighbours", DDPGConfig(**options),
                      generator=torch.Generator().manual_seed(0),
                      link_slots=env.links.slots)  # fmt: skip


def random_links(batch: int, seed: int) -> torch.Tensor:
    """[B, N, K] link states, each slot up with probability 1/2."""
    return torch.rand(batch, 4, 4, generator=torch.Generator().manual_seed(seed)) < 0.5


def test_each_neighbour_slot_follows_its_own_link_and_the_own_slot_is_always_read():
    # by hand from the two documented layouts: critic i's slots are i, then the other agents
    # in increasing order; env slot s of agent i is its s-th neighbour in increasing order. So
    # critic slot v ≥ 1 holds [o_j, a_j] when links[b, i, s] is up (j the s-th neighbour) and
    # zeros when down, and slot 0 always holds [o_i, a_i]. Agents with 3 neighbours tell the
    # link of slot s of agent i apart from that of slot i of agent s.
    learner = linked_learner()
    batch = random_batch(learner, batch=32)
    links = random_links(32, seed=2)
    inputs = learner.critic_input(batch.obs, batch.actions, links)  # [N, B, V·F]
    per_agent = torch.cat([batch.obs, batch.actions], dim=2)  # [B, N, F]
    width = per_agent.shape[2]
    for i in range(4):
        assert torch.equal(inputs[i, :, :width], per_agent[:, i])  # itself, links or not
        for s, j in enumerate(COMPLETE_4.neighbours(i)):
            v = 1 + s  # the neighbours come in increasing order in both layouts
            expected = per_agent[:, j] * links[:, i, s, None]
            assert torch.equal(inputs[i, :, v * width : (v + 1) * width], expected), (i, j)


def test_with_every_link_down_a_critic_still_reacts_to_its_own_agent_only():
    learner = linked_learner()
    batch = random_batch(learner, batch=16)
    down = torch.zeros(16, 4, 4, dtype=torch.bool)
    base = learner.critic(learner.critic_input(batch.obs, batch.actions, down)).squeeze(-1)
    for j in range(4):
        obs, actions = batch.obs.clone(), batch.actions.clone()
        obs[:, j, :4] += 0.5
        actions[:, j] = -actions[:, j]
        for changed in (learner.critic_input(obs, batch.actions, down),
                        learner.critic_input(batch.obs, actions, down)):  # fmt: skip
            q = learner.critic(changed).squeeze(-1)
            for i in range(4):
                assert torch.equal(q[i], base[i]) == (i != j), (i, j)


def test_the_td_target_masks_the_next_step_by_the_next_links():
    # y_i = r_i + γ·Q'_i(o'_{i∪N_i}, μ'(o')) read through the links at o' (next_links): with
    # every next link down, critic i's next input is [o'_i, μ'_i(o'_i)] then zeros, built by
    # hand here, whatever the links at o were; with every next link up, it is the full input
    learner = linked_learner()
    batch = random_batch(learner, batch=8)
    up, down = torch.ones(8, 4, 4, dtype=torch.bool), torch.zeros(8, 4, 4, dtype=torch.bool)
    next_actions = learner.target_actions(batch.next_obs).transpose(0, 1)  # [B, N, A]
    own = torch.cat([batch.next_obs, next_actions], dim=2).transpose(0, 1)  # [N, B, F]
    alone = torch.cat([own, torch.zeros(4, 8, 3 * own.shape[2])], dim=2)
    full = learner.critic_input(batch.next_obs, next_actions)  # no links: every slot read
    gamma = learner.config.gamma
    for next_links, inputs in ((down, alone), (up, full)):
        q_next = learner.critic(inputs, learner.critic_target).squeeze(-1)
        expected = batch.rewards.T + gamma * q_next
        for links in (up, down):
            got = learner.td_target(batch._replace(links=links, next_links=next_links))
            torch.testing.assert_close(got, expected)
