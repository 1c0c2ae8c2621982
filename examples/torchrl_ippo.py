"""IPPO on the tracking task with TorchRL's own pieces: ``mad3pg.torchrl.TrackingEnv``, a
``Collector``, ``MultiAgentMLP`` actors and critics (one network per agent, stacked),
GAE and ``ClipPPOLoss``. It ends by scoring the trained policy against a uniform random one on
the same evaluation episodes (mean private reward r_i of eq. 9 per agent and step).

    pip install -e '.[torchrl]'
    python examples/torchrl_ippo.py                      # paper-n3, about 3 minutes on 2 cores
    python examples/torchrl_ippo.py --topology paper-n5-a2 --iterations 80
"""

from __future__ import annotations

import argparse
import time

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from mad3pg.torchrl import TrackingEnv

EVAL_SEED = 1_000_000  # the evaluation episodes are the same for both policies


def build_policy(env: TrackingEnv, hidden: int) -> ProbabilisticActor:
    net = torch.nn.Sequential(
        MultiAgentMLP(
            n_agent_inputs=env.env.obs_dim,
            n_agent_outputs=2 * 2,  # loc and scale of a 2-d action
            n_agents=env.n_agents,
            centralised=False,
            share_params=False,  # agents differ (only some see the target): one net each
            depth=2,
            num_cells=hidden,
            activation_class=torch.nn.Tanh,
        ),
        NormalParamExtractor(),
    )
    module = TensorDictModule(
        net, in_keys=[("agents", "observation")], out_keys=[("agents", "loc"), ("agents", "scale")]
    )
    return ProbabilisticActor(
        module,
        spec=env.full_action_spec_unbatched,
        in_keys=[("agents", "loc"), ("agents", "scale")],
        out_keys=[("agents", "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=True,
    )


def build_critic(env: TrackingEnv, hidden: int) -> TensorDictModule:
    net = MultiAgentMLP(
        n_agent_inputs=env.env.obs_dim,
        n_agent_outputs=1,
        n_agents=env.n_agents,
        centralised=False,  # IPPO: each critic sees its own observation
        share_params=False,
        depth=2,
        num_cells=hidden,
        activation_class=torch.nn.Tanh,
    )
    return TensorDictModule(
        net, in_keys=[("agents", "observation")], out_keys=[("agents", "state_value")]
    )


def tracking_reward(topology: str, policy, episodes: int) -> float:
    """Mean r_i per agent and step over ``episodes`` evaluation episodes (None: random)."""
    env = TrackingEnv(topology, num_envs=episodes)
    env.set_seed(EVAL_SEED)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(env.env.episode_length, policy=policy)
    return rollout["next", "agents", "info", "private_reward"].mean().item()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--topology", default="paper-n3")
    parser.add_argument("--iterations", type=int, default=60, help="collector batches")
    parser.add_argument("--num-envs", type=int, default=50, help="env copies (E)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=100)
    args = parser.parse_args()
    torch.manual_seed(args.seed)

    env = TrackingEnv(args.topology, num_envs=args.num_envs)
    env.set_seed(args.seed)
    frames_per_batch = args.num_envs * env.env.episode_length  # one episode per copy
    policy, critic = build_policy(env, 64), build_critic(env, 64)
    collector = Collector(
        env, policy, frames_per_batch=frames_per_batch,
        total_frames=frames_per_batch * args.iterations, auto_register_policy_transforms=False,
    )  # fmt: skip
    loss = ClipPPOLoss(
        actor_network=policy,
        critic_network=critic,
        clip_epsilon=0.2,
        entropy_coeff=0.01,
        normalize_advantage=False,  # normalising would mix the agents' advantages
    )
    loss.set_keys(
        reward=("agents", "reward"),
        action=("agents", "action"),
        value=("agents", "state_value"),
        done=("agents", "done"),
        terminated=("agents", "terminated"),
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-4)

    random_score = tracking_reward(args.topology, None, args.eval_episodes)
    started = time.perf_counter()
    for iteration, batch in enumerate(collector, start=1):
        shape = batch.get(("next", "agents", "reward")).shape  # [E, T, N, 1]
        for key in ("done", "terminated"):  # the shared flags, once per agent
            batch.set(("next", "agents", key), batch.get(("next", key)).unsqueeze(-1).expand(shape))
        with torch.no_grad():
            loss.value_estimator(batch, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)  # fmt: skip
        flat = batch.reshape(-1)
        for _ in range(4):  # epochs
            for index in torch.randperm(flat.numel()).chunk(4):  # minibatches
                terms = loss(flat[index])
                total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
                optimizer.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 0.5)
                optimizer.step()
        collector.update_policy_weights_()
        if iteration % 10 == 0 or iteration == args.iterations:
            reward = batch.get(("next", "agents", "info", "private_reward")).mean().item()
            print(f"iteration {iteration}/{args.iterations}: training-episode reward "
                  f"{reward:.4f}, {time.perf_counter() - started:.0f} s")  # fmt: skip
    collector.shutdown()
    trained_score = tracking_reward(args.topology, policy, args.eval_episodes)
    print(
        f"{args.topology}: trained IPPO {trained_score:.4f} vs uniform random {random_score:.4f} "
        f"(mean r_i over {args.eval_episodes} evaluation episodes); "
        f"training {time.perf_counter() - started:.0f} s"
    )


if __name__ == "__main__":
    main()
