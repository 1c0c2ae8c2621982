"""A run's learner, and its trained policy loaded from a run folder or a policy file."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from mad3pg.algorithms import registry
from mad3pg.algorithms.learner import Learner, LearnerSpec
from mad3pg.env.physics import ContactModel
from mad3pg.env.tracking import TrackingEnv
from mad3pg.evaluation import bind_policy
from mad3pg.options import check_device
from mad3pg.paths import repository_root
from mad3pg.topology import Topology
from mad3pg.training.config import TrainConfig
from mad3pg.training.run_folder import RunFolderError, load_run_config, load_trusted


def build_learner(config: TrainConfig) -> Learner:
    """The run's learner with its initial weights (drawn from ``config.seed``)."""
    layout = config.task.layout
    spec = LearnerSpec(config.graph, layout.obs_sizes, layout.obs_dim, layout.slot_width,
                       layout.link_slots, contact=ContactModel.of(config.task.config))  # fmt: skip
    return registry.build(
        config.algo,
        spec,
        config.learner,
        device=config.device,
        generator=torch.Generator().manual_seed(config.seed),
    )


class TrainedPolicy:
    """The deterministic policy of a run (actors ``a_i = μ_i(o_i)``, PPO's means, DQN's greedy
    moves, the consensus law): obs [E, N, D] -> actions [E, N, A] (DQN: [E, N])."""

    def __init__(self, run_dir: str | Path, episode: int | None = None, topology=None) -> None:
        run_dir = Path(run_dir)
        if run_dir.is_file():  # a policy file that carries its run's config
            self._load_file(run_dir, episode, topology)
            return
        self.config = on_graph(load_run_config(run_dir), topology)
        check_device(self.config.device)
        saved = {int(p.stem.split("_")[1]): p for p in (run_dir / "policies").glob("episode_*.pt")}
        if not saved and (run_dir / "actor.pt").exists():  # a compact record: the final one
            saved = {load_trusted(run_dir / "actor.pt", "cpu")["episode"]: run_dir / "actor.pt"}
        wanted = max(saved, default=None) if episode is None else episode
        if wanted not in saved:
            episodes = ", ".join(map(str, sorted(saved))) or "none"
            which = "any" if episode is None else f"episode {episode}'s"
            raise RunFolderError(
                f"{run_dir} has no saved policy ({which} snapshot is missing; saved after "
                f"episodes: {episodes})"
            )
        state = load_trusted(saved[wanted], self.config.device)
        self.episode = state["episode"]
        self.learner = build_learner(self.config)
        self.learner.load_policy_state(state)

    def _load_file(self, path: Path, episode: int | None, topology) -> None:
        state = load_trusted(path, "cpu")
        # a snapshot (RUN/policies/*.pt) or a study's record (RUN/actor.pt) has its run's config
        run_dir = path.parent.parent if path.parent.name == "policies" else path.parent
        if "episode" not in state or not ("config" in state or (run_dir / "config.json").exists()):
            raise RunFolderError(f"{path} is not a policy file (it has no run config or episode)")
        config = TrainConfig.from_dict(state["config"]) if "config" in state else None
        self.config = on_graph(config or load_run_config(run_dir), topology)
        if episode is not None and episode != state["episode"]:
            raise RunFolderError(f"{path} holds the policy after episode {state['episode']}")
        check_device(self.config.device)
        self.episode = state["episode"]
        self.learner = build_learner(self.config)
        self.learner.load_policy_state(state)  # copied onto the learner's device

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        return self.learner.act(obs)

    def bind_env(self, env: TrackingEnv) -> None:
        """Pass the env on to a learner that reads its state (``mad3pg.evaluation.StateReader``)."""
        bind_policy(self.learner, env)


def load_policy(
    run_dir: str | Path, episode: int | None = None, topology: str | Topology | None = None
) -> TrainedPolicy:
    """The run's latest saved actors, or those saved after ``episode`` training episodes;
    ``run_dir`` may also be a policy file (a record's ``actor.pt``, or one of
    ``results/reproduction/policies/*.pt``). ``topology``: run them on another graph
    (``on_graph``)."""
    return TrainedPolicy(run_dir, episode, topology)


def on_graph(config: TrainConfig, topology: str | Topology | None) -> TrainConfig:
    """The run's config with another graph, its other options kept, if its policy can read
    that graph's observations: a shared-parameter policy (``share_params``) reads any graph
    (its slots' width comes from the link options, which stay the run's); per-agent actors
    only the layout they were trained on; a controller that never learns (the consensus law,
    the MPC) has nothing fitted to a graph and runs on any."""
    if topology is None:
        return config
    other = dataclasses.replace(config, topology=topology)
    if not registry.get_algorithm(config.algo).learns:
        return other
    if getattr(config.learner, "share_params", False):
        return other
    trained, now = config.task.layout, other.task.layout
    if (trained.num_agents, trained.obs_sizes) != (now.num_agents, now.obs_sizes):
        raise ValueError(
            f"the policy has {trained.num_agents} per-agent actors reading observations of "
            f"sizes {list(trained.obs_sizes)}; {other.graph.name} has {now.num_agents} agents "
            f"with sizes {list(now.obs_sizes)}. Only a shared-parameter policy "
            "(--share-params) runs on another graph"
        )
    return other


def pretrained_policy(
    graph: str,
    algo: str,
    seed: int = 0,
    reward: str = "private",
    root: str | Path | None = None,
) -> TrainedPolicy:
    """A committed reproduction policy by graph, algorithm and seed (from a clone of the
    repository: ``root/policies/GRAPH__REWARD__ALGO__seedS.pt``); ``algo`` ``mad3pg-tuned``
    and the like name a run of the learner preset ``tuned``. ``root`` None: the clone's
    ``results/reproduction`` (whatever the cwd), else ``results/reproduction`` under the cwd."""
    root = default_reproduction() if root is None else Path(root)
    path = root / "policies" / f"{graph}__{reward}__{algo}__seed{seed}.pt"
    if not path.parent.is_dir():
        raise RunFolderError(
            f"no policy {path}: {path.parent} is not there: pretrained policies come with a "
            "clone of the repository (root= names its results/reproduction)"
        )
    if not path.exists():
        have = sorted(p.stem for p in path.parent.glob("*.pt"))
        raise RunFolderError(f"no policy {path}; {path.parent} has: {', '.join(have) or 'none'}")
    return TrainedPolicy(path)


def default_reproduction() -> Path:
    """The committed reproduction of the clone this package runs from, else the cwd's."""
    root = repository_root()
    if root is not None and (root / "results" / "reproduction").is_dir():
        return root / "results" / "reproduction"
    return Path("results") / "reproduction"
