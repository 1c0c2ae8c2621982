"""Time-varying communication in the batched env (issue 13): range-limited links, random
failures, delays and switching graphs, checked against hand-worked states and recorded
trajectories."""

import json
import math
import warnings

import pytest
import torch
from pettingzoo.test import parallel_api_test

import mad3pg
from mad3pg import TrackingEnv
from mad3pg.env.links import within_range
from mad3pg.training import train
from mad3pg.training.config import config_from_options


def random_actions(steps: int, shape, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.rand(steps, *shape, generator=generator) * 2 - 1


def test_links_that_are_always_up_give_todays_env():
    plain = TrackingEnv("paper-n5-a2", num_envs=3)
    inert = TrackingEnv("paper-n5-a2", num_envs=3, comm_range=1e6, link_flags=False)
    assert plain.links is None and inert.links is not None
    assert torch.allclose(plain.reset(seed=4), inert.reset(seed=4))
    for actions in random_actions(30, (3, 5, 2)):
        a, b = plain.step(actions), inert.step(actions)
        assert torch.allclose(a[0], b[0], atol=1e-5) and torch.allclose(a[1], b[1], atol=1e-6)
        assert bool(b[4]["link_up"].all())


def test_per_step_failures_match_p_within_a_binomial_tolerance():
    p, copies, steps = 0.3, 200, 50
    env = TrackingEnv("complete-4", num_envs=copies, link_failure=p)
    env.reset(seed=0)
    ups = [env.step(torch.zeros(copies, 4, 2))[4]["link_up"] for _ in range(steps)]
    up = torch.stack(ups).float()  # [T, E, N, K]: K = 4 (agent 0 has 3 neighbours + target)
    real = up[:, :, 1:, :3]  # agents 1-3: their 3 neighbour slots (the 4th is padding)
    trials = real.numel()
    down_rate = 1 - real.mean().item()
    assert abs(down_rate - p) < 4 * math.sqrt(p * (1 - p) / trials), down_rate
    assert not torch.equal(up[0], up[1])  # redrawn every step


def test_per_episode_failures_hold_for_the_whole_episode():
    env = TrackingEnv("complete-4", num_envs=50, link_failure=0.5, failure_scope="episode")
    first_episode = []
    env.reset(seed=1)
    for _ in range(100):
        first_episode.append(env.step(torch.zeros(50, 4, 2))[4]["link_up"])
    assert all(torch.equal(first_episode[0], up) for up in first_episode)
    env.reset()
    second = env.step(torch.zeros(50, 4, 2))[4]["link_up"]
    assert not torch.equal(second, first_episode[0])  # a new episode, a new draw


def test_failures_leave_the_starts_and_the_target_alone():
    plain = TrackingEnv("paper-n3", num_envs=4)
    faulty = TrackingEnv("paper-n3", num_envs=4, link_failure=0.4)
    plain.reset(seed=9), faulty.reset(seed=9)
    for actions in random_actions(20, (4, 3, 2)):
        plain.step(actions), faulty.step(actions)
        assert torch.equal(plain.pos, faulty.pos)  # same physics, same target path


def test_range_switches_exactly_at_the_radius():
    # one copy, two agents (1 listens to 0) and the target, on a line
    state = torch.zeros(3, 4, 1)
    index = torch.tensor([[0], [0]])  # agent 1's slot: agent 0; agent 0's: padding (itself)
    state[1, 0] = 0.5  # agent 1 at x = 0.5, agent 0 at the origin
    assert within_range(state, index, 0.5)[0, 1, 0]  # the boundary counts as in range
    assert not within_range(state, index, 0.5 * (1 - 1e-6))[0, 1, 0]
    state[2, 1] = 2.0  # the target at (0, 2): agent 0's target slot
    target_slot = torch.tensor([[2], [0]])
    assert within_range(state, target_slot, 2.0)[0, 0, 0]
    assert not within_range(state, target_slot, 1.999)[0, 0, 0]


def hand_placed(num_envs: int = 1) -> torch.Tensor:
    """paper-n5-a2 (0 ← 2, 1 ← 2, 2 ← 3, 3 ← 4, 4 ← target) at hand-chosen places: every
    link within 0.5 except 0 ← 2 (0.6 apart) and 3 ← 4 (0.7 apart)."""
    places = [(0.0, 0.0), (0.9, 0.3), (0.6, 0.0), (0.6, 0.4), (0.6, 1.1), (0.3, 1.1)]
    speeds = [(0.1, 0.0), (0.0, 0.2), (-0.1, 0.1), (0.3, 0.0), (0.0, -0.2), (0.5, 0.0)]
    state = torch.tensor([[*p, *v] for p, v in zip(places, speeds)])
    return state.expand(num_envs, -1, -1).clone()


def test_a_down_link_zeroes_its_slot_and_reward_term_and_sets_its_flag():
    k, m = 0.2, 0.05  # apart, so a neighbour's weight cannot stand in for the target's
    env = TrackingEnv("paper-n5-a2", num_envs=1, comm_range=0.5, contacts=False, reward_k=k,
                      reward_m=m)  # fmt: skip
    env.reset(seed=0)
    env.set_state(hand_placed())
    obs, rewards = env.links.readouts(env.state)
    state = hand_placed()[0]
    assert env.obs_dim == 9  # own 4, one slot of 4 + its flag
    for i, j, up in [(0, 2, False), (1, 2, True), (2, 3, True), (3, 4, False), (4, 5, True)]:
        expected_slot = (state[j] - state[i]) if up else torch.zeros(4)
        assert torch.allclose(obs[0, i, :4], state[i])
        assert torch.allclose(obs[0, i, 4:8], expected_slot, atol=1e-6), (i, j)
        assert obs[0, i, 8].item() == float(up)  # the flag: 1 up, 0 down
        weight = m if j == 5 else k
        squared = float(((state[j, :2] - state[i, :2]) ** 2).sum())
        expected_reward = -weight * squared if up else 0.0
        assert rewards[0, i].item() == pytest.approx(expected_reward, abs=1e-7), (i, j)


def test_a_delay_shows_the_neighbours_state_from_k_steps_before():
    delay, steps = 3, 12
    plain = TrackingEnv("paper-n5-a2", num_envs=2)
    late = TrackingEnv("paper-n5-a2", num_envs=2, delay=delay)
    plain.reset(seed=5), late.reset(seed=5)
    assert late.obs_dim == plain.obs_dim  # a delay alone adds no flags
    history = [plain.physical_state()]  # [E, N+1, 4] per step
    for t, actions in enumerate(random_actions(steps, (2, 5, 2)), start=1):
        plain.step(actions)
        obs = late.step(actions)[0]
        history.append(plain.physical_state())
        now, before = history[t], history[max(0, t - delay)]
        for i, j in [(0, 2), (1, 2), (2, 3), (3, 4)]:  # agent slots: the neighbour k steps back
            assert torch.allclose(obs[:, i, 4:8], before[:, j] - now[:, i], atol=1e-5)
        assert torch.allclose(obs[:, 4, 4:8], now[:, 5] - now[:, 4], atol=1e-5)  # target: now


def test_the_graph_switches_at_step_k():
    env = TrackingEnv("paper-n5-a1", num_envs=1, switch_graphs="paper-n5-a1,paper-n5-a2",
                      switch_every=3)  # fmt: skip
    a1, a2 = (mad3pg.resolve_topology(name) for name in ("paper-n5-a1", "paper-n5-a2"))
    index = env.links.slots.index
    env.reset(seed=0)
    seen = []
    for _ in range(8):
        seen.append(env.step(torch.zeros(1, 5, 2))[4]["link_up"][0])
    for t, up in enumerate(seen, start=1):
        graph = a1 if (t // 3) % 2 == 0 else a2
        for i in range(5):
            for s, j in enumerate(index[i].tolist()):
                real = s < env.links.slots.counts[i]
                present = real and (graph.B[i] > 0 if j == 5 else graph.A[i][j] > 0)
                assert bool(up[i, s]) == present, (t, i, j)


def test_set_state_with_a_delay_shows_the_placed_neighbours_not_the_reset_ones():
    # at t = 0 the delay history holds one state, the episode's first: after set_state that
    # is the placed one, so a delayed slot reads the placed neighbour (eq. 8 by hand)
    env = TrackingEnv("paper-n5-a2", num_envs=1, delay=2, contacts=False)
    env.reset(seed=3)
    env.set_state(hand_placed())
    state = hand_placed()[0]
    obs = env.observe()[0]
    for i, j in [(0, 2), (1, 2), (2, 3), (3, 4), (4, 5)]:
        assert torch.allclose(obs[i, 4:8], state[j] - state[i], atol=1e-6), (i, j)
    # and two steps on, the delayed slots still read the placed state (k = 2 steps back)
    env.step(torch.zeros(1, 5, 2))
    obs = env.step(torch.zeros(1, 5, 2))[0][0]
    now = env.physical_state()[0]
    for i, j in [(0, 2), (1, 2), (2, 3), (3, 4)]:
        assert torch.allclose(obs[i, 4:8], state[j] - now[i], atol=1e-6), (i, j)


def test_the_readouts_weight_the_slots_by_the_graph_in_use():
    # A1 (0 ← 1, 1 ← 2, 2 ← 3, 3 ← 4, 4 ← T) at even steps, A2 (0 ← 2, 1 ← 2, ...) at odd ones;
    # agent 0's slots are agent 1 (A1 only), then agent 2 (A2 only). At t = 1 A2 is in use:
    # agent 0 reads agent 2, not agent 1, and its reward is −k‖p_0 − p_2‖² (by hand)
    k, m = 0.3, 0.05
    env = TrackingEnv("paper-n5-a1", num_envs=1, switch_graphs="paper-n5-a1,paper-n5-a2",
                      switch_every=1, contacts=False, reward_k=k, reward_m=m)  # fmt: skip
    env.reset(seed=0)
    env.step(torch.zeros(1, 5, 2))  # t = 1
    places = [[0.0, 0.0, 0.1, 0.0], [0.5, 0.0, 0.0, 0.0], [0.0, 0.4, -0.1, 0.2],
              [0.3, 0.3, 0.0, 0.0], [0.6, 0.6, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]]  # fmt: skip
    env.set_state(torch.tensor([places]))
    obs, rewards = env.links.readouts(env.state)
    assert env.obs_dim == 4 + 2 * 5  # two slots of 4 + a flag
    assert obs[0, 0, 4:9].tolist() == [0.0] * 5  # 0 ← 1 is not in A2: zeros, flag 0
    assert torch.allclose(obs[0, 0, 9:14], torch.tensor([0.0, 0.4, -0.2, 0.2, 1.0]))  # 0 ← 2
    assert rewards[0, 0].item() == pytest.approx(-k * 0.4**2)
    assert rewards[0, 1].item() == pytest.approx(-k * (0.5**2 + 0.4**2))  # 1 ← 2 in both
    assert rewards[0, 4].item() == pytest.approx(-m * (0.4**2 + 0.4**2))  # 4 ← T


@pytest.mark.parametrize(
    "options, message",
    [
        ({"link_failure": 1.5}, r"link_failure must lie in \[0, 1\]"),
        ({"comm_range": 0.0}, "comm_range must be positive"),
        ({"failure_scope": "round"}, "failure_scope"),
        ({"switch_graphs": "paper-n5-a1"}, "go together"),
        ({"switch_every": 5}, "go together"),
        ({"delay": -1}, "delay"),
        ({"comm_base": "complete", "switch_graphs": "paper-n3", "switch_every": 2}, "cannot be"),
    ],
)
def test_bad_link_options_are_refused(options, message):
    with pytest.raises(ValueError, match=message):
        TrackingEnv("paper-n3", **options)


def test_switch_graphs_must_match_the_team_size():
    with pytest.raises(ValueError, match="5 trackers"):
        TrackingEnv("paper-n5-a1", switch_graphs="paper-n5-a2,paper-n3", switch_every=4)


def test_the_complete_base_makes_range_decide_every_link():
    env = TrackingEnv("paper-n3", num_envs=1, comm_base="complete", comm_range=0.5)
    assert env.obs_sizes == (4 + 5 * 3,) * 3  # 2 agents + the target, 5 entries each
    env.reset(seed=0)
    places = [[0.0, 0, 0, 0], [0.4, 0, 0, 0], [2.0, 0, 0, 0], [0.0, 0.3, 0, 0]]  # 3 agents, target
    env.set_state(torch.tensor([places]))
    up = env.links.up[0]  # slots of agent 0: agents 1, 2, then the target
    assert up[0].tolist() == [True, False, True]
    assert up[2].tolist() == [False, False, False]  # agent 2 is 1.6 or more from everyone


def test_the_pettingzoo_view_takes_the_link_options():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(
            mad3pg.parallel_env("paper-n5-a2", link_failure=0.2, comm_range=1.0), num_cycles=50
        )
    env = mad3pg.parallel_env("paper-n3", comm_base="complete", comm_range=0.8)
    observations, _ = env.reset(seed=0)
    assert all(obs.shape == (4 + 5 * 3,) for obs in observations.values())


@pytest.mark.parametrize("algo", ["mad3pg", "ppo"])
def test_training_under_link_failures_runs_and_replays_what_was_observed(tmp_path, algo):
    options = {"algo": algo, "episodes": 8, "num_envs": 4, "eval_every": 4, "eval_episodes": 2,
               "final_eval_episodes": 2, "link_failure": 0.2, "learning_starts": 100}  # fmt: skip
    if algo == "ppo":
        del options["learning_starts"]
    config = config_from_options(options)
    assert config.env.link_failure == 0.2  # recorded in config.json with the task
    run = train(config, tmp_path / "run", progress=False)
    assert (run / "eval.json").exists()


def test_run_names_change_with_a_link_option_and_not_with_a_default_spelled_out():
    from mad3pg.training import run_name

    plain = config_from_options({"algo": "mad3pg"})
    spelled = config_from_options({"algo": "mad3pg", "link_failure": 0.0, "delay": 0})
    faulty = config_from_options({"algo": "mad3pg", "link_failure": 0.1})
    assert run_name(plain) == run_name(spelled) != run_name(faulty)


def test_a_policy_trained_on_the_static_graph_is_evaluated_under_failures(tmp_path, capsys):
    from mad3pg.cli import main

    config = config_from_options({"algo": "ppo", "topology": "paper-n5-a2", "episodes": 8,
                                  "num_envs": 4, "eval_every": 8, "eval_episodes": 4,
                                  "final_eval_episodes": 20})  # fmt: skip
    run = train(config, tmp_path / "run", progress=False)
    static = json.loads((run / "eval.json").read_text())

    assert main(["evaluate", str(run), "--link-failure", "0.5"]) == 2  # eval.json is the run's
    assert "needs --out FILE" in capsys.readouterr().err
    out = tmp_path / "p05.json"
    assert main(["evaluate", str(run), "--link-failure", "0.5", "--out", str(out)]) == 0
    faulty = json.loads(out.read_text())
    assert faulty["communication"]["link_failure"] == 0.5
    assert faulty["communication"]["link_flags"] is False  # read as the policy was trained
    assert faulty["episodes"] == static["episodes"] and faulty["seed"] == static["seed"]
    assert faulty["episode_rewards"] != static["episode_rewards"]
    assert json.loads((run / "eval.json").read_text()) == static  # the run's own untouched

    # p = 0 is the static evaluation again, and a layout the policy cannot read is refused
    same = tmp_path / "p0.json"
    assert main(["evaluate", str(run), "--link-failure", "0", "--out", str(same)]) == 0
    assert json.loads(same.read_text())["episode_rewards"] == static["episode_rewards"]
    flagged = ["evaluate", str(run), "--link-failure", "0.2", "--link-flags", "true",
               "--out", str(tmp_path / "x.json")]  # fmt: skip
    assert main(flagged) == 2
    assert "policy reads observations of sizes" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def _mad3pg_critic_q(env: TrackingEnv, shared: bool):
    """Q [N, B] of a fresh MAD3PG critic, per-agent or shared, at (obs, actions, links)."""
    from mad3pg.algorithms.ddpg_family import DDPGConfig, DDPGFamily
    from mad3pg.algorithms.shared_ddpg import SharedDDPG

    seeded = torch.Generator().manual_seed(0)
    if shared:
        learner = SharedDDPG(env.topology, "neighbours", DDPGConfig(), slot_width=env.slot_width,
                             link_slots=env.links.slots, generator=seeded)  # fmt: skip

        def shared_q(obs, actions, links):
            return learner._q(learner.critic, obs, actions, actions, links).T

        return shared_q
    per_agent = DDPGFamily(env.topology, env.obs_sizes, env.obs_dim, "neighbours",
                           generator=seeded, link_slots=env.links.slots)  # fmt: skip

    def per_agent_q(obs, actions, links):
        return per_agent.critic(per_agent.critic_input(obs, actions, links)).squeeze(-1)

    return per_agent_q


@pytest.mark.parametrize("shared", [False, True], ids=["per-agent", "shared"])
def test_the_mad3pg_critic_ignores_a_neighbour_whose_link_was_down(shared):
    env = TrackingEnv("paper-n3", num_envs=1, link_failure=0.5)  # 1 ← 0, 2 ← 1, 0 ← target
    q = _mad3pg_critic_q(env, shared)
    generator = torch.Generator().manual_seed(1)
    obs = torch.rand(6, 3, env.obs_dim, generator=generator)
    actions = torch.rand(6, 3, 2, generator=generator)
    links = torch.ones(6, 3, 1, dtype=torch.bool)
    links[:3, 1, 0] = False  # in transitions 0-2 the link 1 ← 0 was down
    other_obs, other_actions = obs.clone(), actions.clone()
    other_obs[:, 0] += 1.0  # agent 0's data changes everywhere
    other_actions[:, 0] -= 0.5
    before, after = q(obs, actions, links), q(other_obs, other_actions, links)
    assert torch.equal(before[1, :3], after[1, :3])  # critic 1 did not hear agent 0 there
    assert not torch.allclose(before[1, 3:], after[1, 3:])  # and did where the link was up
    assert torch.equal(before[2], after[2])  # critic 2 never hears agent 0


def test_maddpg_and_ddpg_critics_read_as_before_under_varying_links():
    from mad3pg.algorithms.ddpg_family import DDPGFamily

    env = TrackingEnv("paper-n3", num_envs=1, link_failure=0.5)
    for view in ("all", "self"):
        learner = DDPGFamily(env.topology, env.obs_sizes, env.obs_dim, view,
                             link_slots=env.links.slots)  # fmt: skip
        obs, actions = torch.rand(4, 3, env.obs_dim), torch.rand(4, 3, 2)
        down = torch.zeros(4, 3, 1, dtype=torch.bool)
        assert torch.equal(learner.critic_input(obs, actions, down),
                           learner.critic_input(obs, actions))  # fmt: skip


def test_the_replay_keeps_the_link_state_of_each_transition(tmp_path):
    from mad3pg.buffers import Transitions
    from mad3pg.training import build_learner
    from mad3pg.training.schedule import make_schedule

    config = config_from_options({"algo": "mad3pg", "episodes": 4, "num_envs": 4,
                                  "link_failure": 0.5, "learning_starts": 10_000})  # fmt: skip
    env, learner = config.task.make_env(4), build_learner(config)
    schedule = make_schedule(config, env, learner, torch.Generator())
    obs = env.reset(seed=0)
    schedule.start(obs)
    for _ in range(env.episode_length):  # collect one episode per copy, as the loop does
        actions = learner.act(obs, 0.1, torch.Generator())
        next_obs, rewards, terminated, truncated, info = env.step(actions)
        schedule.collect(Transitions(obs, actions, rewards, next_obs, terminated, truncated), info)
        obs = next_obs
    buffer = schedule.buffer
    assert buffer.storage.links.shape == (buffer.capacity, 3, 1)
    stored = buffer.storage.links[: buffer.size]
    assert 0.3 < stored.float().mean().item() < 0.7  # p = 0.5 of them down
    # next_links of a step is links of the next one (same copy, E = 4 transitions apart)
    assert torch.equal(buffer.storage.next_links[: buffer.size - 4], stored[4:])


def test_the_consensus_law_reads_flagged_slots_and_only_the_links_that_are_up():
    from mad3pg.algorithms.consensus import consensus_action

    env = TrackingEnv("paper-n5-a2", num_envs=1, comm_range=0.5, contacts=False)
    env.reset(seed=0)
    env.set_state(hand_placed())
    obs = env.observe()
    assert env.slot_width == 5
    action = consensus_action(obs, 4.0, 1.0, slot_width=5)
    state = hand_placed()[0]
    for i, j, up in [(0, 2, False), (1, 2, True), (2, 3, True), (3, 4, False), (4, 5, True)]:
        relative = (state[j] - state[i]) if up else torch.zeros(4)
        expected = (4.0 * relative[:2] + 1.0 * relative[2:]).clamp(-1, 1)
        assert torch.allclose(action[0, i], expected, atol=1e-6), (i, j)


def test_the_graph_reward_is_the_objective_over_every_link_up_or_down():
    plain = TrackingEnv("paper-n5-a2", num_envs=3)
    limited = TrackingEnv("paper-n5-a2", num_envs=3, comm_range=0.3)
    plain.reset(seed=2), limited.reset(seed=2)
    dropped = False
    for actions in random_actions(15, (3, 5, 2)):
        _, _, _, _, full = plain.step(actions)
        _, _, _, _, info = limited.step(actions)
        assert torch.allclose(info["graph_reward"], full["private_reward"], atol=1e-7)
        dropped |= not torch.allclose(info["private_reward"], full["private_reward"])
    assert dropped  # the training reward did lose the terms of down links


def test_evaluation_task_keeps_the_trained_task_and_names_an_unknown_option():
    """Mutation testing found both unchecked: an override must change only what it names."""
    from mad3pg.env.links import COMM_OPTIONS, evaluation_task
    from mad3pg.env.tracking import TrackingConfig

    trained = TrackingConfig(reward_k=0.3, reward_m=0.2, link_failure=0.2)
    task = evaluation_task(trained, {"link_failure": 0.5})
    assert (task.reward_k, task.reward_m, task.link_failure) == (0.3, 0.2, 0.5)
    assert task.link_flags is True  # as the policy read its slots in training
    assert evaluation_task(TrackingConfig(), {"link_failure": 0.5}).link_flags is False
    assert evaluation_task(trained, {"link_flags": False}).link_flags is False
    with pytest.raises(ValueError) as error:
        evaluation_task(trained, {"link_failure": 0.5, "zeta": 1, "range": 2})
    assert str(error.value) == (
        f"not a communication option: 'range'; choose from {', '.join(COMM_OPTIONS)}"
    )


def test_combined_faults_each_keep_a_link_down():
    """Range, failures and graph switches combine by 'and': a link is up only where every
    fault lets it be (mutation testing: replacing any '&=' by '=' went unnoticed)."""
    a1, a2 = (mad3pg.resolve_topology(name) for name in ("paper-n5-a1", "paper-n5-a2"))
    env = TrackingEnv("paper-n5-a1", num_envs=4, switch_graphs="paper-n5-a1,paper-n5-a2",
                      switch_every=1, comm_range=1e9)  # fmt: skip
    env.reset(seed=0)
    up = env.step(torch.zeros(4, 5, 2))[4]["link_up"]  # step 1: graph A2, every link in range
    index = env.links.slots.index
    for i in range(5):
        for s, j in enumerate(index[i].tolist()):
            present = bool(a2.B[i] > 0) if j == 5 else bool(a2.A[i][j] > 0) if j < 5 else False
            assert up[:, i, s].tolist() == [present] * 4, (i, j)
    assert any(a1.A[i][j] > 0 and not a2.A[i][j] > 0 for i in range(5) for j in range(5))
    env = TrackingEnv("paper-n5-a1", num_envs=4, comm_range=1e-9, link_failure=0.1)
    env.reset(seed=0)
    assert not env.step(torch.zeros(4, 5, 2))[4]["link_up"].any()  # out of range, failed or not
