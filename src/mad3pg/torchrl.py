"""A TorchRL ``EnvBase`` over the batched tracking env (extra ``mad3pg[torchrl]``).

The E copies are the env's batch, the N trackers one agent group ``"agents"``, and every tensor
stays a torch tensor on the env's device (no copy through numpy). Keys, for batch ``[E]``:

- ``("agents", "observation")``  # [E, N, D] eq. (8), zero-padded to the largest size D
- ``("agents", "observation_mask")``  # [E, N, D] bool, True on each agent's real entries
- ``("agents", "action")``  # [E, N, 2] in [-1, 1] (``actions="discrete"``: [E, N] in 0..4)
- ``("agents", "reward")``  # [E, N, 1] the chosen scheme's reward (eq. 9)
- ``("agents", "info", "distance" | "private_reward")``  # [E, N]
- ``"state"``  # [E, 4(N+1)] (x, y, vx, vy) of every tracker, then the target: for MAPPO critics
- ``"done"``, ``"terminated"``, ``"truncated"``  # [E, 1] shared: all copies end together

Seeding follows the batched env: after ``set_seed(s)`` the next reset is
``mad3pg.TrackingEnv.reset(seed=s)``, so a rollout replays the batched env seeded with s.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from mad3pg.env.tracking import DISCRETE_MOVES
from mad3pg.env.tracking import TrackingEnv as BatchedTrackingEnv
from mad3pg.topology import Topology

__all__ = ["TrackingEnv"]


class TrackingEnv(EnvBase):
    """``TrackingEnv(topology, num_envs, device, **options)``: the options are those of
    ``mad3pg.TrackingEnv`` (reward, actions, target, episode_length, ...). As in VMAS's
    ``VmasEnv``, ``max_steps`` may stand for episode_length and ``continuous_actions`` for the
    action mode, and ``group_map``, ``agent_names``, ``num_envs``, ``max_steps``,
    ``continuous_actions`` and ``render()`` mean what they mean there, so a script written
    for VMAS needs only its import and constructor changed."""

    def __init__(
        self,
        topology: str | Path | Topology = "paper-n3",
        num_envs: int = 1,
        device: str | torch.device = "cpu",
        max_steps: int | None = None,
        continuous_actions: bool | None = None,
        **options,
    ) -> None:
        if max_steps is not None:
            options["episode_length"] = max_steps
        if continuous_actions is not None:
            options["actions"] = "continuous" if continuous_actions else "discrete"
        env = BatchedTrackingEnv(topology, num_envs=num_envs, device=device, **options)
        super().__init__(batch_size=torch.Size([num_envs]), device=env.device)
        self.env = env
        self.n_agents = env.num_agents
        e, n, d = num_envs, env.num_agents, env.obs_dim
        sizes = torch.tensor(env.obs_sizes, device=env.device)
        mask = torch.arange(d, device=env.device) < sizes[:, None]  # [N, D]
        self._mask = mask.expand(e, n, d)
        self._pending_seed: int | None = None
        agents = (e, n)
        self.observation_spec = Composite(
            agents=Composite(
                observation=Unbounded((e, n, d), device=self.device),
                observation_mask=Categorical(2, (e, n, d), dtype=torch.bool, device=self.device),
                info=Composite(
                    distance=Unbounded(agents, device=self.device),
                    private_reward=Unbounded(agents, device=self.device),
                    shape=agents,
                ),
                shape=agents,
            ),
            state=Unbounded((e, 4 * (n + 1)), device=self.device),
            shape=(e,),
        )
        if env.discrete:
            action = Categorical(len(DISCRETE_MOVES), agents, dtype=torch.int64, device=self.device)
        else:
            action = Bounded(-1.0, 1.0, (e, n, 2), device=self.device)
        self.action_spec = Composite(agents=Composite(action=action, shape=agents), shape=(e,))
        self.reward_spec = Composite(
            agents=Composite(reward=Unbounded((e, n, 1), device=self.device), shape=agents),
            shape=(e,),
        )
        flag = Categorical(2, (e, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=(e,)
        )

    @property
    def agent_names(self) -> list[str]:
        return [f"tracker_{i}" for i in range(self.n_agents)]

    @property
    def group_map(self) -> dict[str, list[str]]:
        """VMAS's: the one group ``"agents"`` holds every tracker."""
        return {"agents": self.agent_names}

    @property
    def num_envs(self) -> int:
        return self.env.num_envs

    @property
    def max_steps(self) -> int:
        return self.env.episode_length

    @property
    def continuous_actions(self) -> bool:
        return not self.env.discrete

    def render(self, mode: str = "rgb_array", env_index: int = 0):
        """VMAS's ``render``: an RGB frame [H, W, 3] of copy ``env_index`` as it is now."""
        if mode != "rgb_array":
            raise ValueError(f"render mode must be 'rgb_array', got {mode!r}")
        from mad3pg.env.render import FrameRenderer

        if getattr(self, "_renderer", None) is None:
            self._renderer = FrameRenderer(self.env.topology)
        return self._renderer.draw(self.env.pos[env_index : env_index + 1].cpu().numpy())

    def _set_seed(self, seed: int | None) -> None:
        self._pending_seed = seed

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is not None and "_reset" in tensordict.keys():
            partial = tensordict.get("_reset")
            if bool(partial.any()) and not bool(partial.all()):
                raise RuntimeError(
                    "the tracking env's copies start and end their episodes together: "
                    "reset all of them or none"
                )
        obs = self.env.reset(seed=self._pending_seed)
        self._pending_seed = None
        zeros = torch.zeros(self.batch_size[0], self.n_agents, device=self.device)
        flags = torch.zeros(self.batch_size[0], 1, dtype=torch.bool, device=self.device)
        return self._output(obs, None, zeros, zeros, flags, flags)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs, rewards, terminated, truncated, info = self.env.step(
            tensordict.get(("agents", "action"))
        )
        return self._output(
            obs,
            rewards,
            info["distance"],
            info["private_reward"],
            terminated[:, None],
            truncated[:, None],
        )

    def _output(self, obs, rewards, distance, private, terminated, truncated) -> TensorDict:
        agents = {
            "observation": obs,
            "observation_mask": self._mask.clone(),
            "info": {"distance": distance, "private_reward": private},
        }
        if rewards is not None:
            agents["reward"] = rewards.unsqueeze(-1)
        return TensorDict(
            {
                "agents": TensorDict(agents, batch_size=(self.batch_size[0], self.n_agents)),
                "state": self.env.physical_state().reshape(self.batch_size[0], -1),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
            batch_size=self.batch_size,
            device=self.device,
        )
