"""The trainer adapters: TorchRL's EnvBase and Stable-Baselines3's VecEnv over the batched env,
and the SuperSuit route through the padded PettingZoo view."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import mad3pg
from mad3pg import TrackingEnv, resolve_topology

pytest.importorskip("torchrl")
pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO, SAC  # noqa: E402
from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from mad3pg import sb3 as mad3pg_sb3  # noqa: E402
from mad3pg import torchrl as mad3pg_torchrl  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def true_sizes(topology: str) -> list[int]:
    """Eq. (8) by hand: own (x, y, vx, vy), one such block per in-neighbour, one for the target."""
    graph = resolve_topology(topology)
    a, b = np.asarray(graph.A), np.asarray(graph.B)
    return [4 * (1 + int(np.count_nonzero(a[i])) + int(b[i] != 0)) for i in range(len(b))]


# -- TorchRL ----------------------------------------------------------------------------------
@pytest.mark.parametrize("topology", ["paper-n3", "paper-n5-a2"])
@pytest.mark.parametrize("actions", ["continuous", "discrete"])
def test_torchrl_env_passes_check_env_specs(topology, actions):
    check_env_specs(mad3pg_torchrl.TrackingEnv(topology, num_envs=3, actions=actions))


def test_torchrl_mask_marks_each_agents_true_entries():
    env = mad3pg_torchrl.TrackingEnv("paper-n5-a2", num_envs=2)
    td = env.reset()
    mask, obs = td["agents", "observation_mask"], td["agents", "observation"]
    assert mask.shape == obs.shape == (2, 5, max(true_sizes("paper-n5-a2")))
    assert mask.sum(-1)[0].tolist() == true_sizes("paper-n5-a2")
    assert bool((obs[~mask] == 0).all())  # the padding is zeros


@pytest.mark.parametrize("topology", ["paper-n3", "paper-n5-a2"])
def test_torchrl_rollout_replays_the_batched_env_with_the_same_seed(topology):
    env = mad3pg_torchrl.TrackingEnv(topology, num_envs=4)
    env.set_seed(7)
    generator = torch.Generator().manual_seed(0)
    actions = torch.rand(10, 4, env.n_agents, 2, generator=generator) * 2 - 1
    steps = iter(actions)

    def policy(td):
        td["agents", "action"] = next(steps)
        return td

    rollout = env.rollout(10, policy=policy)
    reference = TrackingEnv(topology, num_envs=4)
    assert torch.equal(rollout["agents", "observation"][:, 0], reference.reset(seed=7))
    for t in range(10):
        obs, rewards, _, _, info = reference.step(actions[t])
        assert torch.equal(rollout["next", "agents", "observation"][:, t], obs)
        assert torch.equal(rollout["next", "agents", "reward"][:, t, :, 0], rewards)
        assert torch.equal(rollout["next", "agents", "info", "distance"][:, t], info["distance"])
        expected_state = reference.state.permute(2, 0, 1).reshape(4, -1)
        assert torch.equal(rollout["next", "state"][:, t], expected_state)


def test_torchrl_a_seed_applies_to_the_next_reset_only():
    # set_seed(s) makes the next reset the batched env's reset(seed=s); the resets after it
    # continue the copies' streams (reset() with no seed), so the episodes differ
    env = mad3pg_torchrl.TrackingEnv("paper-n3", num_envs=2)
    reference = TrackingEnv("paper-n3", num_envs=2)
    env.set_seed(5)
    first = env.reset()["agents", "observation"]
    assert torch.equal(first, reference.reset(seed=5))
    for _ in range(2):
        later = env.reset()["agents", "observation"]
        assert torch.equal(later, reference.reset())
        assert not torch.equal(later, first)


def test_torchrl_episodes_end_together_and_reset_on_their_own():
    env = mad3pg_torchrl.TrackingEnv("paper-n3", num_envs=2, episode_length=5)
    rollout = env.rollout(12, break_when_any_done=False)
    done = rollout["next", "done"][..., 0]
    assert done.tolist() == [[t in (4, 9) for t in range(12)]] * 2
    assert bool(rollout["next", "truncated"][..., 0].eq(done).all())
    assert not bool(rollout["next", "terminated"].any())


def test_torchrl_partial_reset_is_refused():
    env = mad3pg_torchrl.TrackingEnv("paper-n3", num_envs=2)
    env.reset()
    from tensordict import TensorDict

    partial = TensorDict({"_reset": torch.tensor([[True], [False]])}, batch_size=[2])
    with pytest.raises(RuntimeError, match="together"):
        env.reset(partial)


# -- Stable-Baselines3 ------------------------------------------------------------------------
def test_sb3_sub_envs_are_the_trackers_copy_major_with_agent_ids():
    venv = mad3pg_sb3.vec_env("paper-n5-a2", 3, reward="shared")
    venv.seed(11)
    obs = venv.reset()
    reference = TrackingEnv("paper-n5-a2", num_envs=3, reward="shared")
    expected = reference.reset(seed=11)
    d = expected.shape[-1]
    assert venv.num_envs == 15 and obs.shape == (15, d + 5)
    assert all(venv.observation_space.contains(row) for row in obs)
    for e in range(3):
        for i in range(5):
            row = obs[5 * e + i]
            assert np.array_equal(row[:d], expected[e, i].numpy())
            assert row[d:].tolist() == [float(j == i) for j in range(5)]
    actions = np.random.default_rng(0).uniform(-1, 1, (15, 2)).astype(np.float32)
    _, rewards, dones, infos = venv.step(actions)
    _, expected_rewards, _, _, info = reference.step(torch.as_tensor(actions).reshape(3, 5, 2))
    assert np.allclose(rewards, expected_rewards.reshape(-1).numpy())
    assert np.allclose(rewards.reshape(3, 5), rewards.reshape(3, 5).mean(1, keepdims=True))
    private = [x["private_reward"] for x in infos]
    assert np.allclose(private, info["private_reward"].reshape(-1).numpy())
    assert not dones.any()


def test_sb3_episode_end_hands_the_final_observation_and_resets():
    venv = mad3pg_sb3.vec_env("paper-n3", 2, agent_id=False, episode_length=3)
    venv.seed(0)
    venv.reset()
    reference = TrackingEnv("paper-n3", num_envs=2, episode_length=3)
    reference.reset(seed=0)
    zeros = np.zeros((6, 2), np.float32)
    for _ in range(3):
        obs, _, dones, infos = venv.step(zeros)
        last, *_ = reference.step(torch.zeros(2, 3, 2))
    assert dones.all()
    assert all(info["TimeLimit.truncated"] for info in infos)
    final = np.stack([info["terminal_observation"] for info in infos])
    assert np.array_equal(final, last.reshape(6, -1).numpy())
    assert np.array_equal(obs, reference.reset().reshape(6, -1).numpy())  # next episode


def test_sb3_refuses_a_wrong_number_of_actions_and_per_env_calls():
    venv = mad3pg_sb3.vec_env("paper-n3", 2)
    venv.reset()
    with pytest.raises(ValueError, match="one action per sub-env"):
        venv.step(np.zeros((5, 2), np.float32))
    with pytest.raises(AttributeError, match="share one batched"):
        venv.env_method("reset")


def test_sb3_ppo_and_sac_run_unmodified_continuous_and_discrete():
    checked = VecMonitor(VecCheckNan(mad3pg_sb3.vec_env("paper-n3", 4), raise_exception=True))
    PPO("MlpPolicy", checked, n_steps=20, batch_size=60, n_epochs=1, seed=0).learn(240)
    SAC("MlpPolicy", mad3pg_sb3.vec_env("paper-n3", 1), learning_starts=10, seed=0).learn(60)
    discrete = mad3pg_sb3.vec_env("paper-n3", 2, actions="discrete")
    PPO("MlpPolicy", discrete, n_steps=20, batch_size=40, n_epochs=1, seed=0).learn(120)


def test_supersuit_route_runs_sb3_ppo_on_the_padded_view():
    ss = pytest.importorskip("supersuit")
    env = ss.pettingzoo_env_to_vec_env_v1(mad3pg.parallel_env("paper-n5-a2", pad_observations=True))
    venv = ss.concat_vec_envs_v1(env, 2, num_cpus=0, base_class="stable_baselines3")
    assert venv.num_envs == 10
    PPO("MlpPolicy", venv, n_steps=20, batch_size=50, n_epochs=1).learn(200)


def _score(model: PPO, seed: int = 123) -> float:
    """Mean private reward of the deterministic policy over 8 evaluation episodes."""
    venv = mad3pg_sb3.vec_env("paper-n3", 8)
    venv.seed(seed)
    obs, rewards = venv.reset(), []
    for _ in range(100):
        obs, _, _, infos = venv.step(model.predict(obs, deterministic=True)[0])
        rewards.append([info["private_reward"] for info in infos])
    return float(np.mean(rewards))


@pytest.mark.slow
def test_sb3_ppo_improves_on_its_untrained_policy():
    venv = mad3pg_sb3.vec_env("paper-n3", 8)
    venv.seed(0)
    model = PPO("MlpPolicy", venv, n_steps=100, batch_size=400, seed=0)
    untrained = _score(model)
    model.learn(24_000)
    trained = _score(model)
    assert trained > untrained + 0.05, (untrained, trained)


@pytest.mark.slow
@pytest.mark.parametrize(
    "script, args",
    [
        ("torchrl_ippo.py", ["--iterations", "2", "--num-envs", "4", "--eval-episodes", "4"]),
        ("sb3_ppo.py", ["--timesteps", "1200", "--num-envs", "2", "--eval-episodes", "4"]),
    ],
)
def test_examples_run_end_to_end(script, args):
    done = subprocess.run(
        [sys.executable, str(ROOT / "examples" / script), *args],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert "vs uniform random" in done.stdout


def test_torchrl_env_answers_what_a_vmas_script_asks():
    """The calls TorchRL's multi-agent examples make of a VmasEnv, with VMAS's meanings."""
    from torchrl.envs.utils import check_env_specs

    from mad3pg.torchrl import TrackingEnv as TorchRLTrackingEnv

    env = TorchRLTrackingEnv("paper-n5-a1", num_envs=4, max_steps=30, continuous_actions=True)
    check_env_specs(env)
    assert env.group_map == {"agents": [f"tracker_{i}" for i in range(5)]}
    assert env.agent_names == env.group_map["agents"] and env.n_agents == 5
    assert (env.num_envs, env.max_steps, env.continuous_actions) == (4, 30, True)
    rollout = env.rollout(max_steps=40, break_when_any_done=True)
    assert rollout.batch_size[1] == 30  # the episode ends after max_steps
    frame = env.render(mode="rgb_array")
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype.name == "uint8"
    moves = TorchRLTrackingEnv("paper-n3", num_envs=2, continuous_actions=False)
    assert not moves.continuous_actions and moves.env.discrete
