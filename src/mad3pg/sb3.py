"""A Stable-Baselines3 ``VecEnv`` over the batched tracking env (extra ``mad3pg[sb3]``).

SB3 trains one policy on many single-agent environments. Here the E·N trackers of E copies are
those environments, so one SB3 policy is shared by every agent (parameter sharing): sub-env
``e·N + i`` is tracker i of copy e. Each sees its eq. (8) observation zero-padded to the largest
size D, optionally followed by a one-hot agent id so a shared policy can still tell the agents
apart, and gets its reward under the chosen scheme (eq. 9: private r_i or the shared mean).

All copies end their episodes together after ``episode_length`` steps; the env then resets
itself, as SB3 expects, and hands the final observation in ``info["terminal_observation"]``
with ``info["TimeLimit.truncated"] = True`` (the task never terminates early).

Seeding: ``venv.seed(s)`` makes the next reset ``mad3pg.TrackingEnv.reset(seed=s)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from mad3pg.env.tracking import DISCRETE_MOVES, TrackingEnv
from mad3pg.topology import Topology

__all__ = ["TrackingVecEnv", "vec_env"]


def vec_env(
    topology: str | Path | Topology = "paper-n3",
    num_envs: int = 1,
    *,
    agent_id: bool = True,
    device: str | torch.device = "cpu",
    **options,
) -> TrackingVecEnv:
    """A ``VecEnv`` of ``num_envs`` copies × N trackers sub-environments; ``options`` are those
    of ``mad3pg.TrackingEnv`` (reward, actions, target, episode_length, ...)."""
    return TrackingVecEnv(TrackingEnv(topology, num_envs=num_envs, device=device, **options),
                          agent_id=agent_id)  # fmt: skip


class TrackingVecEnv(VecEnv):
    """SB3's ``VecEnv`` contract over one ``TrackingEnv``; build it with ``vec_env``."""

    render_mode = None

    def __init__(self, env: TrackingEnv, agent_id: bool = True) -> None:
        self.env = env
        self.agent_id = agent_id
        n = env.num_agents
        size = env.obs_dim + (n if agent_id else 0)
        observation_space = spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)
        if env.discrete:
            action_space: spaces.Space = spaces.Discrete(len(DISCRETE_MOVES))
        else:
            action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._ids = torch.eye(n, device=env.device).expand(env.num_envs, n, n)
        self._actions: np.ndarray | None = None
        super().__init__(env.num_envs * n, observation_space, action_space)

    # -- the stepping contract ---------------------------------------------------------
    def reset(self) -> np.ndarray:
        seed = self._seeds[0]
        obs = self.env.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._flat(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() needs a step_async(actions) first")
        shape = self.env.action_shape
        actions = torch.as_tensor(self._actions, device=self.env.device)
        if actions.numel() != int(np.prod(shape)):
            raise ValueError(
                f"actions must hold one action per sub-env ({self.num_envs} × "
                f"{self.action_space.shape or 'one integer'}), got shape {tuple(actions.shape)}"
            )
        self._actions = None
        obs, rewards, terminated, truncated, info = self.env.step(actions.reshape(shape))
        flat_obs = self._flat(obs)
        rewards = rewards.reshape(-1).cpu().numpy().astype(np.float32)
        distance = info["distance"].reshape(-1).tolist()
        private = info["private_reward"].reshape(-1).tolist()
        infos: list[dict[str, Any]] = [
            {"distance": d, "private_reward": r} for d, r in zip(distance, private)
        ]
        done = bool(terminated.any() or truncated.any())  # all copies end together
        dones = np.full(self.num_envs, done)
        if done:
            for index, info_i in enumerate(infos):
                info_i["terminal_observation"] = flat_obs[index]
                info_i["TimeLimit.truncated"] = not bool(terminated.any())
            flat_obs = self._flat(self.env.reset())  # next episode of every copy's stream
        return flat_obs, rewards, dones, infos

    def close(self) -> None:
        pass

    # -- attribute access (one shared world: every sub-env answers for it) -----------------
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        if attr_name == "render_mode":
            return [None] * len(self._indices(indices))
        return [getattr(self.env, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(
            f"cannot set {attr_name!r}: the sub-envs share one batched TrackingEnv; "
            "build a new vec_env with the option instead"
        )

    def env_method(self, method_name: str, *args, indices: VecEnvIndices = None, **kwargs):
        raise AttributeError(
            f"cannot call {method_name!r} per sub-env: the sub-envs share one batched "
            "TrackingEnv (reach it as venv.env)"
        )

    def env_is_wrapped(self, wrapper_class, indices: VecEnvIndices = None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs

    # -- helpers -------------------------------------------------------------------------
    def _indices(self, indices: VecEnvIndices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def _flat(self, obs: torch.Tensor) -> np.ndarray:
        """[E, N, D] -> [E·N, D (+ N)] float32, copy-major."""
        if self.agent_id:
            obs = torch.cat([obs, self._ids], dim=-1)
        return obs.reshape(self.num_envs, -1).cpu().numpy()
