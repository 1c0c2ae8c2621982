"""Stable-Baselines3 PPO on the tracking task, one policy shared by every tracker
(``mad3pg.sb3.vec_env``: the E·N trackers are SB3's sub-environments, each observation padded
and tagged with a one-hot agent id). It ends by scoring the trained policy against a uniform
random one on the same evaluation episodes (mean private reward r_i of eq. 9 per agent and step).

    pip install -e '.[sb3]'
    python examples/sb3_ppo.py                          # paper-n3, about 2 minutes on 2 cores
    python examples/sb3_ppo.py --supersuit              # the same through SuperSuit's wrappers
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.utils import set_random_seed

import mad3pg
from mad3pg.sb3 import vec_env

EVAL_SEED = 1_000_000  # the evaluation episodes are the same for both policies


def tracking_reward(topology: str, model: PPO | None, episodes: int, agent_id: bool) -> float:
    """Mean r_i per agent and step over ``episodes`` evaluation episodes (None: random)."""
    venv = vec_env(topology, episodes, agent_id=agent_id)
    venv.seed(EVAL_SEED)
    obs, total = venv.reset(), []
    rng = np.random.default_rng(0)
    for _ in range(venv.env.episode_length):
        if model is None:
            actions = rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32)
        else:
            actions, _ = model.predict(obs, deterministic=True)
        obs, _, _, infos = venv.step(actions)
        total.append([info["private_reward"] for info in infos])
    return float(np.mean(total))


def supersuit_env(topology: str, num_envs: int):
    """The SuperSuit route: PettingZoo's parallel env with one padded Box for every agent,
    turned into an SB3 VecEnv (no agent id: SuperSuit does not add one)."""
    import supersuit as ss

    env = ss.pettingzoo_env_to_vec_env_v1(mad3pg.parallel_env(topology, pad_observations=True))
    return ss.concat_vec_envs_v1(env, num_envs, num_cpus=0, base_class="stable_baselines3")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--topology", default="paper-n3")
    parser.add_argument("--timesteps", type=int, default=300_000, help="agent-steps to train")
    parser.add_argument("--num-envs", type=int, default=16, help="env copies (E)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--supersuit", action="store_true", help="build the env with SuperSuit")
    args = parser.parse_args()

    if args.supersuit:
        venv = supersuit_env(args.topology, args.num_envs)
    else:
        venv = vec_env(args.topology, args.num_envs)
        venv.seed(args.seed)
    # SuperSuit's concatenated env has no seed(), which PPO(seed=...) calls: seed the networks
    # alone there (its envs then draw their first seed at random).
    set_random_seed(args.seed)
    model = PPO("MlpPolicy", venv, n_steps=100, batch_size=400, n_epochs=10, verbose=0)
    agent_id = not args.supersuit
    random_score = tracking_reward(args.topology, None, args.eval_episodes, agent_id)
    started = time.perf_counter()
    model.learn(args.timesteps)
    seconds = time.perf_counter() - started
    trained_score = tracking_reward(args.topology, model, args.eval_episodes, agent_id)
    route = "SuperSuit" if args.supersuit else "mad3pg.sb3.vec_env"
    print(
        f"{args.topology} ({route}): trained PPO {trained_score:.4f} vs uniform random "
        f"{random_score:.4f} (mean r_i over {args.eval_episodes} evaluation episodes); "
        f"training {seconds:.0f} s"
    )


if __name__ == "__main__":
    main()
