"""What a run needs of this machine: its device, and memory for the replay (or PPO's
rollout), the env copies and the networks; checked before a run writes anything."""

from __future__ import annotations

import torch

from mad3pg.algorithms.learner import Learner, OffPolicyLearner, OnPolicyLearner
from mad3pg.buffers import ReplayBuffer
from mad3pg.env.tracking import step_memory_bytes
from mad3pg.memory import available_memory
from mad3pg.options import check_device
from mad3pg.training.config import TrainConfig
from mad3pg.training.policy import build_learner


def check_runnable(config: TrainConfig, learner: Learner | None = None) -> None:
    """What a valid config can still lack on this machine: its device, and the memory of the
    replay, the env copies and the networks together (``learner``: the run's, if built)."""
    check_device(config.device)
    needed = memory_estimate(config, learner)
    available = available_memory() if config.device == "cpu" else None
    total = sum(needed.values())
    if available is not None and total > available:
        parts = ", ".join(f"{name} {size / 2**30:.2f}" for name, size in needed.items())
        raise MemoryError(
            f"the run needs about {total / 2**30:.1f} GiB ({parts} GiB), more than the "
            f"{available / 2**30:.1f} GiB available: lower buffer_size or num_envs"
        )


def memory_estimate(config: TrainConfig, learner: Learner | None = None) -> dict[str, int]:
    """Bytes the run's largest parts take: replay (or PPO's rollout), one step of the widest
    env batch (training or evaluation), and the networks with their gradients, Adam moments
    and targets. ``learner``: the run's, if already built."""
    graph, env, layout = config.graph, config.env, config.task.layout
    n, agents = graph.num_agents, learner or build_learner(config)
    copies = max(config.num_envs, config.eval_episodes, config.final_eval_episodes)
    parts = {"env": step_memory_bytes(n, layout.obs_dim, copies, env.contacts)}
    if isinstance(agents, OffPolicyLearner):
        replay = config.learner.replay
        per_transition = ReplayBuffer.transition_bytes(
            n, layout.replay_obs_shape, layout.action_shape, layout.action_dtype,
            layout.link_shape, replay.n_step > 1,
        )  # fmt: skip
        parts["replay"] = replay.buffer_size * per_transition
        parts["minibatch"] = agents.minibatch_bytes(replay.batch_size)
    elif isinstance(agents, OnPolicyLearner):
        per_step = 4 * n * (2 * layout.obs_dim + 2 + 4)  # obs, next obs, action, reward, ...
        parts["rollout"] = config.num_envs * env.episode_length * per_step
    weights = _numel(agents.state_dict())  # networks and their targets
    parts["networks"] = 4 * 4 * weights  # + gradients and two Adam moments
    return parts


def _numel(state: object) -> int:
    if isinstance(state, torch.Tensor):
        return state.numel()
    if isinstance(state, dict):
        return sum(_numel(value) for value in state.values())
    if isinstance(state, (list, tuple)):
        return sum(_numel(value) for value in state)
    return 0
