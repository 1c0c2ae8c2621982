"""The PettingZoo view passes PettingZoo's own API and seed tests."""

import warnings

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

import mad3pg
from mad3pg.topology import PRESETS


@pytest.mark.parametrize("actions", ["continuous", "discrete"])
@pytest.mark.parametrize("topology", list(PRESETS))
def test_pettingzoo_api_and_seed_tests(topology, actions):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test reports many problems as warnings
        parallel_api_test(mad3pg.parallel_env(topology, actions=actions), num_cycles=150)
        parallel_seed_test(lambda: mad3pg.parallel_env(topology, actions=actions))


def test_spaces_have_each_agents_true_size():
    env = mad3pg.parallel_env("complete-3")
    observations, _ = env.reset(seed=0)
    assert [env.observation_space(a).shape for a in env.possible_agents] == [(16,), (12,), (12,)]
    for agent, obs in observations.items():
        assert env.observation_space(agent).contains(obs)
    assert env.state().shape == env.state_space.shape == (16,)


def test_rewards_and_infos_per_agent():
    env = mad3pg.parallel_env("paper-n3", reward="shared")
    env.reset(seed=0)
    _, rewards, _, _, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    values = list(rewards.values())
    assert values == pytest.approx([np.mean([infos[a]["private_reward"] for a in infos])] * 3)
    assert all(infos[a]["distance"] > 0 for a in infos)


def test_missing_actions_are_refused():
    env = mad3pg.parallel_env("paper-n3")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="missing"):
        env.step({"tracker_0": np.zeros(2, np.float32)})


def test_rgb_array_render_draws_the_world():
    env = mad3pg.parallel_env("paper-n5-a3", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(5):
        env.step({a: env.action_space(a).sample() for a in env.agents})
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    red = (frame[..., 0] > 200) & (frame[..., 1] < 60) & (frame[..., 2] < 60)
    assert red.sum() > 20  # the target and its trail
    assert mad3pg.parallel_env("paper-n3").render() is None
    with pytest.raises(ValueError, match="render_mode"):
        mad3pg.parallel_env("paper-n3", render_mode="human")


@pytest.mark.parametrize("topology", ["paper-n3", "paper-n5-a2"])
def test_aec_view_passes_the_api_test(topology):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # advice, not an API fault: eq. (8)'s relative positions and velocities are unbounded
        warnings.filterwarnings("ignore", "Agent's m(in|ax)imum observation space value is")
        api_test(mad3pg.aec_env(topology), num_cycles=150)


def test_padded_observations_share_one_space_and_hold_the_true_ones():
    padded = mad3pg.parallel_env("complete-3", pad_observations=True)
    plain = mad3pg.parallel_env("complete-3")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(mad3pg.parallel_env("paper-n5-a2", pad_observations=True), 150)
    first = padded.observation_space("tracker_0")
    assert all(padded.observation_space(a) == first for a in padded.possible_agents)
    assert first.shape == (16,)  # the largest observation, D
    long, _ = padded.reset(seed=3)
    short, _ = plain.reset(seed=3)
    for agent in plain.possible_agents:
        size = short[agent].shape[0]
        assert np.array_equal(long[agent][:size], short[agent])
        assert not long[agent][size:].any()  # zero padding, as in the batched env


def test_a_nan_action_in_the_aec_view_is_refused_and_does_not_wedge_it():
    env = mad3pg.aec_env("paper-n3")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="tracker_0's action .* is not finite"):
        env.step(np.array([np.nan, 0.0], dtype=np.float32))
    for _ in range(6):  # two whole steps of every agent, the first agent's turn again
        env.step(np.zeros(2, dtype=np.float32))
    assert env.agent_selection == "tracker_0"
