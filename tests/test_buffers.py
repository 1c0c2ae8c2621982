import pytest
import torch

from mad3pg.buffers import ReplayBuffer, Transitions
from mad3pg.env.tracking import TrackingEnv


def batch(start: int, count: int, n: int = 2, d: int = 3) -> Transitions:
    """Transitions whose every field encodes its own number, start..start+count-1."""
    ids = torch.arange(start, start + count, dtype=torch.float32)
    return Transitions(
        obs=ids[:, None, None].expand(count, n, d).clone(),
        actions=ids[:, None, None].expand(count, n, 2).clone(),
        rewards=-ids[:, None].expand(count, n).clone(),
        next_obs=(ids + 0.5)[:, None, None].expand(count, n, d).clone(),
        terminated=(ids % 2 == 0),
        truncated=(ids % 3 == 0),
    )


def test_fifo_wrap_around_overwrites_the_oldest_first():
    buffer = ReplayBuffer(5, num_agents=2, obs_shape=(2, 3))
    buffer.add(batch(0, 3))
    assert len(buffer) == 3 and buffer.position == 3
    buffer.add(batch(3, 4))  # 3, 4 fill the end; 5, 6 overwrite 0, 1
    assert len(buffer) == 5 and buffer.position == 2
    assert buffer.storage.obs[:, 0, 0].tolist() == [5, 6, 2, 3, 4]
    assert buffer.storage.terminated.tolist() == [False, True, True, False, True]
    assert buffer.storage.truncated.tolist() == [False, True, False, True, False]


def test_samples_share_indices_across_fields_and_agents():
    buffer = ReplayBuffer(100, num_agents=2, obs_shape=(2, 3))
    buffer.add(batch(0, 40))
    sample = buffer.sample(256, torch.Generator().manual_seed(0))
    assert sample.obs.shape == (256, 2, 3) and sample.actions.shape == (256, 2, 2)
    assert sample.rewards.shape == (256, 2) and sample.terminated.shape == (256,)
    ids = sample.obs[:, 0, 0]
    assert (ids < 40).all() and len(ids.unique()) > 30  # only filled slots, spread out
    torch.testing.assert_close(sample.obs[:, 1, 2], ids)
    torch.testing.assert_close(sample.rewards[:, 1], -ids)
    torch.testing.assert_close(sample.next_obs[:, 0, 0], ids + 0.5)
    assert torch.equal(sample.terminated, ids % 2 == 0)
    assert torch.equal(sample.truncated, ids % 3 == 0)


def test_sampling_is_reproducible_from_the_generator_seed():
    buffer = ReplayBuffer(50, num_agents=2, obs_shape=(2, 3))
    buffer.add(batch(0, 50))
    a = buffer.sample(32, torch.Generator().manual_seed(7)).obs
    b = buffer.sample(32, torch.Generator().manual_seed(7)).obs
    c = buffer.sample(32, torch.Generator().manual_seed(8)).obs
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_state_dict_round_trip_resumes_the_write_position():
    buffer = ReplayBuffer(5, num_agents=2, obs_shape=(2, 3))
    buffer.add(batch(0, 3))
    buffer.add(batch(3, 4))
    restored = ReplayBuffer(5, num_agents=2, obs_shape=(2, 3))
    restored.load_state_dict(buffer.state_dict())
    restored.add(batch(7, 1))
    buffer.add(batch(7, 1))
    assert torch.equal(restored.storage.obs, buffer.storage.obs)
    assert restored.position == buffer.position == 3


def test_bad_input_is_refused():
    buffer = ReplayBuffer(4, num_agents=2, obs_shape=(2, 3))
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(1, torch.Generator())
    with pytest.raises(ValueError, match="obs must have shape"):
        buffer.add(batch(0, 2, d=4))
    with pytest.raises(ValueError, match="cannot add 5"):
        buffer.add(batch(0, 5))
    assert len(buffer) == 0
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(0, num_agents=2, obs_shape=(2, 3))


def test_state_replay_at_n100_returns_exactly_what_the_env_returned_across_the_wrap():
    """The training loop's layout: env states stored, eq. (8) rebuilt on sampling. After the
    FIFO wrapped, every sampled obs and next_obs is bit for bit the env's own output for that
    transition (found by its action, unique per transition)."""
    env = TrackingEnv("grid-10x10", num_envs=4)
    buffer = ReplayBuffer(
        10, env.num_agents, (env.num_agents + 1, 4), decode=env.observe_states
    )  # 10 = 2.5 steps of 4 copies: the ring wraps every few steps
    assert buffer.bytes_per_transition == 2 * 101 * 4 * 4 + 100 * 2 * 4 + 100 * 4 + 2  # 4,434
    generator = torch.Generator().manual_seed(0)
    obs, state, expected = env.reset(seed=3), env.physical_state(), {}
    for _ in range(7):
        actions = torch.rand(4, 100, 2, generator=generator) * 2 - 1
        next_obs, rewards, terminated, truncated, _ = env.step(actions)
        next_state = env.physical_state()
        buffer.add(Transitions(state, actions, rewards, next_state, terminated, truncated))
        for e in range(4):
            expected[actions[e, 0, 0].item()] = (obs[e].clone(), next_obs[e].clone())
        obs, state = next_obs, next_state
    assert buffer.position != 0 and len(buffer) == 10
    sample = buffer.sample(64, torch.Generator().manual_seed(1))
    assert sample.obs.shape == (64, 100, 20)
    for b in range(64):
        stored_obs, stored_next = expected[sample.actions[b, 0, 0].item()]
        assert torch.equal(sample.obs[b], stored_obs) and torch.equal(
            sample.next_obs[b], stored_next
        )


def test_a_buffer_larger_than_memory_is_refused_before_allocating():
    with pytest.raises(MemoryError, match=r"10,000,000,000 transitions × 4,434 bytes"):
        ReplayBuffer(10**10, 100, (101, 4))


def test_a_checkpoint_of_another_layout_is_refused_by_name():
    old = ReplayBuffer(5, num_agents=2, obs_shape=(2, 3))
    old.add(batch(0, 3))
    with pytest.raises(ValueError, match="obs has entries of shape \\(2, 3\\).*\\(3, 4\\)"):
        ReplayBuffer(5, num_agents=2, obs_shape=(3, 4)).load_state_dict(old.state_dict())


REPLAYS = [{"algo": "mad3pg"}, {"algo": "mad3pg", "n_step": 3}, {"algo": "dqn"},
           {"algo": "mad3pg", "link_failure": 0.2}]  # fmt: skip


@pytest.mark.parametrize("options", REPLAYS)
def test_the_memory_estimate_counts_the_replay_the_trainer_allocates(tmp_path, options):
    from mad3pg.training import build_learner
    from mad3pg.training.budget import memory_estimate
    from mad3pg.training.config import config_from_options
    from mad3pg.training.schedule import make_schedule

    config = config_from_options({**options, "buffer_size": 1000, "batch_size": 64, "num_envs": 2})
    env = config.task.make_env(config.num_envs)
    schedule = make_schedule(config, env, build_learner(config), torch.Generator())
    assert memory_estimate(config)["replay"] == 1000 * schedule.buffer.bytes_per_transition


@pytest.mark.parametrize(
    "options",
    [{}, {"link_shape": (3, 2), "discounts": True},
     {"action_shape": (), "action_dtype": torch.long, "link_shape": (3, 1)}],
)  # fmt: skip
def test_the_bytes_per_transition_are_the_bytes_the_storage_holds(options):
    """The memory budget's figure against the tensors themselves (mutation testing changed
    its link and γ^m terms, and the flags' dtypes, unnoticed)."""
    buffer = ReplayBuffer(10, 3, (4, 2), **options)
    held = sum(t.element_size() * t[0].numel() for t in buffer.storage if t is not None)
    assert buffer.bytes_per_transition == held
    assert buffer.storage.terminated.dtype == buffer.storage.truncated.dtype == torch.bool
    if "link_shape" in options:
        assert buffer.storage.links.dtype == buffer.storage.next_links.dtype == torch.bool
    assert (buffer.storage.discount is not None) == options.get("discounts", False)
    assert ReplayBuffer.transition_bytes(3, (4, 2), (2,), torch.float32) == 4 * (16 + 6 + 3) + 2


def test_a_replay_larger_than_memory_names_its_sizes(monkeypatch):
    import mad3pg.buffers as buffers

    monkeypatch.setattr(buffers, "available_memory", lambda: 2**28)
    with pytest.raises(MemoryError) as error:
        ReplayBuffer(2**24, 3, (12,))
    per = ReplayBuffer.transition_bytes(3, (12,), (2,), torch.float32)
    assert str(error.value) == (
        f"a replay buffer of 16,777,216 transitions × {per:,} bytes needs "
        f"{per / 2**6:.1f} GiB, more than the 0.2 GiB available: lower buffer_size"
    )
    monkeypatch.setattr(buffers, "available_memory", lambda: 2**24)
    ReplayBuffer(2**24 // per, 3, (12,))  # all the budget: it fits
