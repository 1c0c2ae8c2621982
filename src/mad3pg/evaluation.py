"""Deterministic evaluation of a policy on a fixed set of episode starts.

All evaluation episodes run at once, one env copy each. The figures are those of the paper:
the *tracking reward* (Table 3) is the mean of the private reward r_i of eq. (9) over agents
and steps, whatever reward the policy was trained on; Table 4's E(r) and D(r) are the mean and
the variance over episodes of each episode's tracking reward.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import torch

from mad3pg.env.tracking import TrackingConfig, TrackingEnv
from mad3pg.options import require_integer
from mad3pg.topology import Topology

Policy = Callable[[torch.Tensor], torch.Tensor]  # obs [E, N, D] -> actions [E, N, A]


@runtime_checkable
class StateReader(Protocol):
    """A policy or learner that acts from the true state of the env it acts in, not from
    eq. (8) alone (the full-information MPC, ``mad3pg.algorithms.mpc``)."""

    def bind_env(self, env: TrackingEnv) -> None:
        """Act in ``env`` from now on: its ``state`` and ``t`` at each call."""
        ...


def bind_policy(policy: object, env: TrackingEnv) -> None:
    """Tell a ``StateReader`` which env it acts in; any other policy is left as it is.
    Whoever makes an env for a policy to act in calls it (the training loop each round,
    ``evaluate_policy``, ``episode_positions``)."""
    owner = getattr(policy, "__self__", policy)  # a learner's bound ``act`` stands for it
    if isinstance(owner, StateReader):
        owner.bind_env(env)


@torch.no_grad()
def evaluate_policy(
    policy: Policy,
    topology: Topology,
    env_config: TrackingConfig,
    episodes: int,
    seed: int,
    device: str | torch.device = "cpu",
) -> dict:
    """Run ``episodes`` episodes, episode e from the env seeded with (seed, e), and summarise.

    Returns the ``eval.json`` layout: ``tracking_reward``, ``episode_reward_mean``,
    ``episode_reward_var`` (unbiased, over episodes), ``final_distance_mean`` (each tracker's
    distance to the target after the last step, averaged), ``per_agent``, the settings, and
    ``episode_rewards`` (each episode's tracking reward, for statistics tools).
    """
    require_integer(episodes, "evaluation episodes")
    env = TrackingEnv(topology, num_envs=episodes, device=device, config=env_config)
    bind_policy(policy, env)
    obs = env.reset(seed=seed)
    reward_sum = torch.zeros(episodes, env.num_agents, device=env.device)  # [E, N]
    for _ in range(env.episode_length):
        obs, _, _, _, info = env.step(policy(obs))
        reward_sum += info["graph_reward"]  # every link of the graph, up or down
    per_step = reward_sum / env.episode_length  # [E, N]: each agent's tracking reward
    episode_reward = per_step.mean(dim=1)  # [E]
    final_distance = info["distance"]  # [E, N]
    mean = episode_reward.mean().item()  # Table 3's tracking reward is Table 4's E(r)
    variance = episode_reward.var().item() if episodes > 1 else 0.0
    return {
        "tracking_reward": mean,
        "episode_reward_mean": mean,
        "episode_reward_var": variance,
        "final_distance_mean": final_distance.mean().item(),
        "per_agent": [
            {
                "agent": i,
                "tracking_reward": per_step[:, i].mean().item(),
                "final_distance_mean": final_distance[:, i].mean().item(),
            }
            for i in range(env.num_agents)
        ],
        "episodes": episodes,
        "seed": seed,
        "episode_rewards": episode_reward.tolist(),
    }


def random_policy(generator: torch.Generator) -> Policy:
    """Uniform actions in [-1, 1]²: the floor every learner must beat."""

    def act(obs: torch.Tensor) -> torch.Tensor:
        shape = (*obs.shape[:2], 2)
        return torch.rand(shape, generator=generator, device=obs.device) * 2 - 1

    return act


@torch.no_grad()
def episode_positions(policy: Policy, env: TrackingEnv, seed: int):
    """One episode of the env's copy 0 from ``reset(seed=seed)``: where the trackers and the
    target are at each step, and each agent's eq. (9) reward (``graph_reward``) per step, for
    plots and animations.  -> positions [T+1, N+1, 2] (CPU), rewards [T, N]"""
    bind_policy(policy, env)
    obs = env.reset(seed=seed)
    trail, rewards = [env.pos[0].cpu().clone()], []
    for _ in range(env.episode_length):
        obs, _, _, _, info = env.step(policy(obs))
        trail.append(env.pos[0].cpu().clone())
        rewards.append(info["graph_reward"][0])
    return torch.stack(trail), torch.stack(rewards)
