"""A PettingZoo ``ParallelEnv`` view of one copy of the tracking task."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from mad3pg.env.tracking import DISCRETE_MOVES, TrackingEnv
from mad3pg.topology import Topology


class TrackingParallelEnv(ParallelEnv):
    """Agents ``tracker_0`` … ``tracker_{N-1}``; each observation has its agent's true size
    (eq. 8), each action is a ``Box(-1, 1, (2,))`` or, in the discrete mode, ``Discrete(5)``.

    ``pad_observations=True`` gives every agent the same ``Box`` of the largest size D, its
    observation zero-padded as in the batched env (for wrappers that need one space, such as
    SuperSuit's vector envs). ``render_mode="rgb_array"`` draws trackers, target, the graph's
    links and trails.
    """

    metadata = {"name": "mad3pg_tracking_v0", "render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        topology: str | Path | Topology = "paper-n3",
        render_mode: str | None = None,
        device: str | torch.device = "cpu",
        pad_observations: bool = False,
        **options,
    ) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.env = TrackingEnv(topology, num_envs=1, device=device, **options)
        self.pad_observations = bool(pad_observations)
        self.render_mode = render_mode
        self.possible_agents = [f"tracker_{i}" for i in range(self.env.num_agents)]
        self.agents: list[str] = []
        self._index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self._trail: list[np.ndarray] = []
        self._figure = None
        state_size = 4 * (self.env.num_agents + 1)
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(state_size,), dtype=np.float32)

    @functools.cache  # noqa: B019 - PettingZoo requires the same object
    def observation_space(self, agent: str) -> spaces.Box:
        size = self._size(self._index[agent])
        return spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)

    def _size(self, index: int) -> int:
        return self.env.obs_dim if self.pad_observations else self.env.obs_sizes[index]

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Space:
        self._index[agent]  # refuse unknown agents
        if self.env.discrete:
            return spaces.Discrete(len(DISCRETE_MOVES))
        return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def state(self) -> np.ndarray:
        """The global state: (x, y, vx, vy) of every tracker, then the target."""
        return self.env.state[..., 0].reshape(-1).cpu().numpy()

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs = self.env.reset(seed=seed)
        self.agents = list(self.possible_agents)
        self._trail = [self._positions()]
        return self._split(obs), {agent: {} for agent in self.agents}

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("the episode is over: call reset() first")
        missing = [agent for agent in self.agents if agent not in actions]
        unknown = [agent for agent in actions if agent not in self._index]
        if missing or unknown:
            raise ValueError(
                f"actions must name every live agent: missing {missing}, unknown {unknown}"
            )
        batch = np.stack([np.asarray(actions[agent]) for agent in self.possible_agents])[None]
        if not self.env.discrete:
            batch = batch.astype(np.float32)
        obs, rewards, terminated, truncated, info = self.env.step(torch.as_tensor(batch))
        self._trail.append(self._positions())
        reward = rewards[0].tolist()
        distance = info["distance"][0].tolist()
        private = info["private_reward"][0].tolist()
        done_term, done_trunc = bool(terminated[0]), bool(truncated[0])
        agents = self.agents
        infos = {
            a: {"distance": distance[self._index[a]], "private_reward": private[self._index[a]]}
            for a in agents
        }
        result = (
            self._split(obs),
            {a: reward[self._index[a]] for a in agents},
            {a: done_term for a in agents},
            {a: done_trunc for a in agents},
            infos,
        )
        if done_term or done_trunc:
            self.agents = []
        return result

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        from mad3pg.env.render import FrameRenderer

        if self._figure is None:
            self._figure = FrameRenderer(self.env.topology)
        return self._figure.draw(np.stack(self._trail))

    def close(self) -> None:
        if self._figure is not None:
            self._figure.close()
            self._figure = None

    def _positions(self) -> np.ndarray:
        return self.env.pos[0].cpu().numpy().copy()  # [N+1, 2]

    def _split(self, obs: torch.Tensor) -> dict[str, np.ndarray]:
        rows = obs[0].cpu().numpy()
        return {
            agent: rows[self._index[agent], : self._size(self._index[agent])].copy()
            for agent in self.agents
        }


def checked_aec_env(parallel: TrackingParallelEnv):
    """``parallel`` through PettingZoo's ``parallel_to_aec``, with each agent's action checked
    when it is given: the wrapper keeps actions until every agent has acted, so a NaN found
    then would stay in its buffer and fail every later step until ``reset()``."""
    from pettingzoo.utils.conversions import parallel_to_aec_wrapper
    from pettingzoo.utils.wrappers import OrderEnforcingWrapper

    class CheckedAEC(parallel_to_aec_wrapper):
        def step(self, action):
            if action is not None and not np.all(np.isfinite(np.asarray(action, dtype=float))):
                raise ValueError(
                    f"{self.agent_selection}'s action {action!r} is not finite; it was not taken"
                )
            super().step(action)

    return OrderEnforcingWrapper(CheckedAEC(parallel))
