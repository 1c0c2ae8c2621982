"""evaluate_policy's figures (SPEC §4, §6) against a manual loop over the same episode starts.

Evaluation episode e starts from the env seeded with (seed, e), copy e of a batch reset with
the int ``seed`` (TrackingEnv.reset). The manual loop below plays each episode on its own
(copy e of a batch of e + 1 copies, so the batch size differs from the evaluator's) and
computes eq. (9), the tracking reward, E(r), D(r) and the final distance by hand in float64
from the positions, not from the env's rewards.
"""

import math

import numpy as np
import pytest
import torch

from mad3pg import Topology, TrackingEnv
from mad3pg.env.tracking import TrackingConfig
from mad3pg.evaluation import episode_positions, evaluate_policy
from mad3pg.topology import resolve_topology


def linear_policy(obs: torch.Tensor) -> torch.Tensor:
    """A fixed deterministic policy, linear in the observation (the env clips it to [-1, 1]):
    towards the first slot (a neighbour or the target), damped by the own velocity."""
    return 1.5 * obs[..., 4:6] + 0.3 * obs[..., 6:8] - 0.2 * obs[..., 2:4]


# 0 ← T (1.5); 1 ← 0 (0.5); 2 ← 1 (2.0), 3 (1.5); 3 ← 0 (0.25), T (0.75)
WEIGHTED = Topology(
    [[0, 0, 0, 0], [0.5, 0, 0, 0], [0, 2.0, 0, 1.5], [0.25, 0, 0, 0]], [1.5, 0, 0, 0.75]
)
CASES = {
    "paper-n3": (resolve_topology("paper-n3"), TrackingConfig()),
    "weighted-n4": (WEIGHTED, TrackingConfig(target="circle", reward_k=0.3, reward_m=0.2)),
}


def private_rewards_by_hand(pos: np.ndarray, topology: Topology, k: float, m: float):
    """Eq. (9): r_i = −k Σ_j α_ij ‖p_i − p_j‖² − m β_i ‖p_i − p_T‖².  pos [N+1, 2] float64"""
    n = topology.num_agents
    rewards = []
    for i in range(n):
        r = 0.0
        for j in range(n):
            r -= k * topology.A[i][j] * float(np.sum((pos[i] - pos[j]) ** 2))
        r -= m * topology.B[i] * float(np.sum((pos[i] - pos[n]) ** 2))
        rewards.append(r)
    return rewards


def manual_episode(topology: Topology, config: TrackingConfig, seed: int, e: int):
    """Episode e played alone: (each agent's mean private reward over the steps, each agent's
    final distance to the target)."""
    env = TrackingEnv(topology, num_envs=e + 1, config=config)
    obs = env.reset(seed=seed)
    n, k, m = topology.num_agents, config.reward_k, config.reward_m
    totals = [0.0] * n
    for _ in range(env.episode_length):
        obs, *_ = env.step(linear_policy(obs))
        pos = env.pos[e].double().numpy()  # [N+1, 2] of copy e
        totals = [a + b for a, b in zip(totals, private_rewards_by_hand(pos, topology, k, m))]
    final = [math.dist(pos[i], pos[n]) for i in range(n)]
    return [t / env.episode_length for t in totals], final


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("scheme", ["private", "shared"])
def test_evaluation_figures_match_a_manual_loop(case, scheme):
    topology, config = CASES[case]
    config = TrackingConfig.from_options(config, reward=scheme)  # evaluation stays private
    episodes, seed = 5, 1234
    result = evaluate_policy(linear_policy, topology, config, episodes, seed)
    per_agent, finals = zip(*(manual_episode(topology, config, seed, e) for e in range(episodes)))
    per_agent, finals = np.array(per_agent), np.array(finals)  # [episodes, N]
    episode_rewards = per_agent.mean(axis=1)  # tracking reward of each episode
    assert result["episode_rewards"] == pytest.approx(episode_rewards.tolist(), rel=1e-5)
    assert result["episode_reward_mean"] == pytest.approx(episode_rewards.mean(), rel=1e-5)
    assert result["tracking_reward"] == result["episode_reward_mean"]
    # D(r): the unbiased variance over episodes, by hand
    deviations = episode_rewards - episode_rewards.mean()
    variance = float(np.sum(deviations**2) / (episodes - 1))
    assert variance == pytest.approx(np.var(episode_rewards, ddof=1))
    assert result["episode_reward_var"] == pytest.approx(variance, rel=1e-4)
    assert result["final_distance_mean"] == pytest.approx(finals.mean(), rel=1e-5)
    assert [a["agent"] for a in result["per_agent"]] == list(range(topology.num_agents))
    for i, agent in enumerate(result["per_agent"]):
        assert agent["tracking_reward"] == pytest.approx(per_agent[:, i].mean(), rel=1e-5)
        assert agent["final_distance_mean"] == pytest.approx(finals[:, i].mean(), rel=1e-5)
    assert result["episodes"] == episodes and result["seed"] == seed
    # the episodes differ (otherwise D(r) would test nothing) and the agents too
    assert variance > 0 and len({round(a["tracking_reward"], 6) for a in result["per_agent"]}) > 1


def test_fewer_evaluation_episodes_are_the_first_ones():
    topology, config = CASES["paper-n3"]
    four = evaluate_policy(linear_policy, topology, config, 4, 77)["episode_rewards"]
    eight = evaluate_policy(linear_policy, topology, config, 8, 77)["episode_rewards"]
    assert len(four) == 4 and len(eight) == 8
    assert four == eight[:4]
    other_seed = evaluate_policy(linear_policy, topology, config, 4, 78)["episode_rewards"]
    assert not set(other_seed) & set(four)


def test_a_single_evaluation_episode_has_zero_variance():
    topology, config = CASES["paper-n3"]
    result = evaluate_policy(linear_policy, topology, config, 1, 5)
    reward, final = manual_episode(topology, config, 5, 0)
    assert result["episode_reward_var"] == 0.0
    assert result["episode_rewards"] == pytest.approx([float(np.mean(reward))], rel=1e-5)
    assert result["final_distance_mean"] == pytest.approx(float(np.mean(final)), rel=1e-5)


def still(obs: torch.Tensor) -> torch.Tensor:
    """Trackers that never move (actions 0), whatever they observe."""
    return torch.zeros(*obs.shape[:2], 2)


def test_with_every_link_down_the_score_is_still_eq_9_over_the_whole_graph():
    # the tracking reward is eq. (9) over every link of the graph, up or down: with every link
    # down and trackers standing still it is the hand-computed reward of the same starts
    # (failures leave the motion alone), not the 0.0 of the terms whose links are up
    topology, config = CASES["weighted-n4"]
    faulty = TrackingConfig.from_options(config, link_failure=1.0)
    episodes, seed = 3, 11
    result = evaluate_policy(still, topology, faulty, episodes, seed)
    env = TrackingEnv(topology, num_envs=episodes, config=config)
    env.reset(seed=seed)
    by_hand = np.zeros((env.episode_length, episodes))
    for t in range(env.episode_length):
        env.step(torch.zeros(episodes, topology.num_agents, 2))
        for e in range(episodes):
            pos = env.pos[e].double().numpy()
            by_hand[t, e] = np.mean(
                private_rewards_by_hand(pos, topology, config.reward_k, config.reward_m)
            )
    assert result["episode_rewards"] == pytest.approx(by_hand.mean(axis=0).tolist(), rel=1e-5)
    assert max(result["episode_rewards"]) < 0
    # the per-step rewards that plots and animations show are the same figures
    _, rewards = episode_positions(still, TrackingEnv(topology, config=faulty), seed)
    assert rewards.mean(dim=1).tolist() == pytest.approx(by_hand[:, 0].tolist(), rel=1e-4)


def test_the_random_policy_is_uniform_on_the_action_square_and_seeded():
    from mad3pg.evaluation import random_policy

    obs = torch.zeros(500, 3, 8)
    actions = random_policy(torch.Generator().manual_seed(4))(obs)
    assert actions.shape == (500, 3, 2) and actions.dtype == torch.float32
    assert actions.min() >= -1 and actions.max() <= 1
    assert actions.min() < -0.99 and actions.max() > 0.99  # the whole square, not [0, 1]
    assert abs(float(actions.mean())) < 0.05 and abs(float(actions.std()) - 3**-0.5) < 0.02
    again = random_policy(torch.Generator().manual_seed(4))(obs)
    assert torch.equal(actions, again)
