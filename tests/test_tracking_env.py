"""The batched env: eq. (8) and (9) on worked examples, seeding, batching, validation."""

import math

import numpy as np
import pytest
import torch

from mad3pg import Topology, TrackingEnv
from mad3pg.env.target import TARGET_MOTIONS
from mad3pg.env.tracking import DISCRETE_MOVES, Readouts, observations_rewards_distances
from mad3pg.topology import resolve_topology

# A hand-worked paper-n3 state: 0 ← T, 1 ← 0, 2 ← 1.
POS = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 2.0]]
VEL = [[0.2, 0.0], [0.0, -0.4], [0.0, 0.0], [0.0, 0.0]]


def worked_env(**options) -> TrackingEnv:
    env = TrackingEnv("paper-n3", contacts=False, target="static", **options)
    env.reset(seed=0)
    env.pos[0] = torch.tensor(POS)
    env.vel[0] = torch.tensor(VEL)
    return env


def test_eq8_observations_on_a_worked_paper_n3_state():
    obs = worked_env().observe()[0]
    # o_0 = [p_0, v_0, p_T − p_0, v_T − v_0]
    assert obs[0].tolist() == pytest.approx([0, 0, 0.2, 0, 0, 2, -0.2, 0])
    # o_1 = [p_1, v_1, p_0 − p_1, v_0 − v_1]
    assert obs[1].tolist() == pytest.approx([1, 0, 0, -0.4, -1, 0, 0.2, 0.4])
    # o_2 = [p_2, v_2, p_1 − p_2, v_1 − v_2]
    assert obs[2].tolist() == pytest.approx([1, 1, 0, 0, 0, -1, 0, -0.4])


@pytest.mark.parametrize("scheme", ["private", "shared"])
def test_eq9_rewards_after_a_step_of_the_worked_state(scheme):
    env = worked_env(reward=scheme)
    _, rewards, _, _, info = env.step(torch.zeros(1, 3, 2))
    # zero action, no contacts: p' = p + 0.75·v·0.1
    p0, p1, p2, pt = (0.015, 0.0), (1.0, -0.03), (1.0, 1.0), (0.0, 2.0)

    def sq(a, b):
        return (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2

    private = [-0.1 * sq(p0, pt), -0.1 * sq(p1, p0), -0.1 * sq(p2, p1)]
    assert info["private_reward"][0].tolist() == pytest.approx(private, rel=1e-5)
    expected = private if scheme == "private" else [sum(private) / 3] * 3
    assert rewards[0].tolist() == pytest.approx(expected, rel=1e-5)
    distances = [math.sqrt(sq(p, pt)) for p in (p0, p1, p2)]
    assert info["distance"][0].tolist() == pytest.approx(distances, rel=1e-5)


def test_weights_scale_observation_slots_and_reward_terms():
    # 0 listens to 1 with α = 0.5 and sees the target with β = 2; 1 sees the target with β = 1
    topology = Topology([[0, 0.5], [0, 0]], [2.0, 1.0])
    env = TrackingEnv(topology, contacts=False, target="static", reward_k=0.3, reward_m=0.2)
    env.reset(seed=0)
    env.pos[0] = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 3.0]])
    env.vel[0] = 0.0
    assert env.obs_sizes == (12, 8) and env.obs_dim == 12
    obs = env.observe()[0]
    assert obs[0].tolist() == pytest.approx([0, 0, 0, 0, 0.5, 0, 0, 0, 0, 6, 0, 0])
    assert obs[1].tolist() == pytest.approx([1, 0, 0, 0, -1, 3, 0, 0, 0, 0, 0, 0])  # padded
    _, rewards, _, _, _ = env.step(torch.zeros(1, 2, 2))
    assert rewards[0].tolist() == pytest.approx([-0.3 * 0.5 * 1 - 0.2 * 2 * 9, -0.2 * 1 * 10])


def test_observation_sizes_follow_the_graph():
    assert TrackingEnv("paper-n5-a1").obs_sizes == (8, 8, 8, 8, 8)
    assert TrackingEnv("star-4").obs_sizes == (8, 8, 8, 8)
    env = TrackingEnv("complete-3")
    assert env.obs_sizes == (16, 12, 12) and env.obs_dim == 16


def rollout(env: TrackingEnv, seed, action_seed: int, steps: int):
    generator = torch.Generator().manual_seed(action_seed)
    frames = [env.reset(seed=seed)]
    for _ in range(steps):
        actions = torch.rand(env.action_shape, generator=generator) * 2 - 1
        obs, rewards, _, _, info = env.step(actions)
        frames += [obs, rewards, info["distance"]]
    return frames


@pytest.mark.parametrize("target", list(TARGET_MOTIONS))
def test_batch_of_copies_matches_single_copy_runs(target):
    seeds = [3, 11, 12, 40]
    batch = TrackingEnv("paper-n5-a2", num_envs=4, target=target)
    generator = torch.Generator().manual_seed(0)
    actions = torch.rand(100, 4, 5, 2, generator=generator) * 2 - 1
    batch_obs = [batch.reset(seed=seeds)]
    for t in range(100):
        batch_obs.append(batch.step(actions[t])[0])
    for e, seed in enumerate(seeds):
        single = TrackingEnv("paper-n5-a2", num_envs=1, target=target)
        obs = [single.reset(seed=[seed])]
        for t in range(100):
            obs.append(single.step(actions[t, e : e + 1])[0])
        for t in (0, 1, 50, 100):
            torch.testing.assert_close(obs[t][0], batch_obs[t][e], rtol=1e-5, atol=1e-5)


def test_int_seed_copy_zero_replays_a_single_env():
    batch = TrackingEnv("paper-n3", num_envs=3).reset(seed=9)
    single = TrackingEnv("paper-n3", num_envs=1).reset(seed=9)
    assert torch.equal(batch[0], single[0])
    assert not torch.equal(batch[0], batch[1])  # copies differ


def test_same_seed_same_trajectory_and_different_seed_different():
    a = rollout(TrackingEnv("paper-n3", num_envs=8), 5, 1, 100)
    b = rollout(TrackingEnv("paper-n3", num_envs=8), 5, 1, 100)
    c = rollout(TrackingEnv("paper-n3", num_envs=8), 6, 1, 100)
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert not torch.equal(a[0], c[0]) and not torch.equal(a[-1], c[-1])


def test_unseeded_resets_continue_with_new_episodes_reproducibly():
    first, second = TrackingEnv("paper-n3"), TrackingEnv("paper-n3")
    episodes_a = [first.reset(seed=2), first.reset(), first.reset()]
    episodes_b = [second.reset(seed=2), second.reset(), second.reset()]
    assert all(torch.equal(x, y) for x, y in zip(episodes_a, episodes_b))
    assert not torch.equal(episodes_a[0], episodes_a[1])


def test_episodes_truncate_after_100_steps_and_never_terminate():
    env = TrackingEnv("paper-n3", num_envs=2)
    env.reset(seed=0)
    for t in range(1, 101):
        _, _, terminated, truncated, _ = env.step(torch.zeros(2, 3, 2))
        assert not terminated.any()
        assert truncated.all() == (t == 100) and truncated.shape == (2,)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(torch.zeros(2, 3, 2))
    env.reset()
    env.step(torch.zeros(2, 3, 2))


def test_step_before_reset_is_refused():
    with pytest.raises(RuntimeError, match="reset"):
        TrackingEnv("paper-n3").step(torch.zeros(1, 3, 2))


def test_out_of_range_actions_are_clipped():
    big, unit = worked_env(), worked_env()
    big.step(torch.full((1, 3, 2), 7.0))
    unit.step(torch.ones(1, 3, 2))
    assert torch.equal(big.state, unit.state)


def test_bad_actions_are_refused_and_change_nothing():
    env = worked_env()
    before = env.state.clone()
    with pytest.raises(ValueError, match=r"shape \(1, 3, 2\)"):
        env.step(torch.zeros(1, 3))
    nan_actions = torch.zeros(1, 3, 2)
    nan_actions[0, 1, 0] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step(nan_actions)
    assert torch.equal(env.state, before) and env.t == 0


def test_discrete_actions_move_as_spec_says():
    env = TrackingEnv("paper-n5-a1", contacts=False, target="static", actions="discrete")
    env.reset(seed=0)
    env.vel[:] = 0.0
    env.step(torch.tensor([[0, 1, 2, 3, 4]]))
    # from rest: v = 5·move·0.1
    expected = [[0.5 * x for x in move] for move in DISCRETE_MOVES]
    np.testing.assert_allclose(env.vel[0, :5].numpy(), expected, atol=1e-7)
    with pytest.raises(ValueError, match="0..4"):
        env.step(torch.tensor([[0, 1, 2, 3, 5]]))
    with pytest.raises(ValueError, match="integers"):
        env.step(torch.zeros(1, 5))


def test_unknown_or_invalid_options_are_refused():
    with pytest.raises(ValueError, match="unknown option 'rewards'"):
        TrackingEnv("paper-n3", rewards="shared")
    with pytest.raises(ValueError, match="option reward must be one of private, shared"):
        TrackingEnv("paper-n3", reward="team")
    with pytest.raises(ValueError, match="option target must be one of"):
        TrackingEnv("paper-n3", target="zigzag")
    with pytest.raises(ValueError, match="num_envs"):
        TrackingEnv("paper-n3", num_envs=0)
    with pytest.raises(ValueError, match="one seed per copy"):
        TrackingEnv("paper-n3", num_envs=2).reset(seed=[1, 2, 3])


def _target_track(target: str, steps: int, **options) -> torch.Tensor:
    """The target's positions at t = 0..steps, 16 copies.  # [T+1, 16, 2] float64"""
    env = TrackingEnv("paper-n3", num_envs=16, target=target, target_speed=0.5, **options)
    env.reset(seed=1)
    track = [env.pos[:, 3].clone()]
    for _ in range(steps):
        env.step(torch.zeros(16, 3, 2))
        track.append(env.pos[:, 3].clone())
    return torch.stack(track).double()


def _rotate(vectors: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    cos, sin = angle.cos()[..., None], angle.sin()[..., None]
    x, y = vectors[..., :1], vectors[..., 1:]
    return torch.cat((cos * x - sin * y, sin * x + cos * y), dim=-1)


def test_linear_target_moves_on_its_closed_form():
    track = _target_track("linear", 30)  # p(t) = p0 + t·dt·v, |v| = 0.5
    velocity = (track[1] - track[0]) / 0.1
    speed = velocity.norm(dim=-1)
    torch.testing.assert_close(speed, torch.full_like(speed, 0.5), atol=1e-5, rtol=0)
    t = torch.arange(31, dtype=torch.float64)[:, None, None]
    torch.testing.assert_close(track, track[0] + t * 0.1 * velocity, atol=1e-5, rtol=0)


def test_circle_target_moves_on_its_closed_form():
    radius, steps = 0.5, 30
    track = _target_track("circle", steps, target_radius=radius)
    # p(t) = c + R(±t·v·dt/r)(p0 − c): the turn direction is read off the first step
    chord = track[1] - track[0]
    heading = torch.atan2(chord[:, 1], chord[:, 0])
    angle_step = torch.tensor(0.5 * 0.1 / radius, dtype=torch.float64)
    for turn in (1.0, -1.0):
        # the centre lies a radius away, perpendicular to the mid-chord heading
        centre = track[0] + radius * torch.stack(
            (torch.cos(heading - turn * angle_step / 2 + turn * math.pi / 2),
             torch.sin(heading - turn * angle_step / 2 + turn * math.pi / 2)), dim=-1
        )  # fmt: skip
        t = torch.arange(steps + 1, dtype=torch.float64)[:, None]
        expected = centre + _rotate(track[0] - centre, turn * angle_step * t)
        close = ((expected - track).norm(dim=-1) < 1e-4).all(dim=0)  # [16]
        if turn == 1.0:
            counterclockwise = close
        else:
            assert (counterclockwise ^ close).all()  # each copy follows exactly one circle
    assert counterclockwise.any() and not counterclockwise.all()  # both directions drawn


def test_sine_target_moves_on_its_closed_form():
    amplitude, period, steps = 0.3, 4.0, 60  # 40 steps per sway period
    track = _target_track("sine", steps, target_amplitude=amplitude, target_period=period)
    forward = (track[40] - track[0]) / (0.5 * 4.0)  # after a whole period the sway is 0
    length = forward.norm(dim=-1)
    torch.testing.assert_close(length, torch.ones_like(length), atol=1e-5, rtol=0)
    side = torch.stack((-forward[:, 1], forward[:, 0]), dim=-1)
    t = torch.arange(steps + 1, dtype=torch.float64)[:, None, None]
    sway = amplitude * torch.sin(2 * math.pi * t * 0.1 / period)
    expected = track[0] + 0.5 * 0.1 * t * forward + sway * side
    torch.testing.assert_close(track, expected, atol=1e-5, rtol=0)


def test_maneuvering_target_keeps_its_speed():
    env = TrackingEnv("paper-n3", num_envs=16, target="maneuvering", target_speed=0.5)
    env.reset(seed=1)
    start = env.pos[:, 3].clone()
    for _ in range(30):
        env.step(torch.zeros(16, 3, 2))
    speed = torch.linalg.vector_norm(env.vel[:, 3], dim=-1)
    torch.testing.assert_close(speed, torch.full((16,), 0.5))
    assert ((env.pos[:, 3] - start).norm(dim=-1) > 0.1).all()  # and it moved


def test_maneuvering_target_turns_and_stays_near_the_arena():
    env = TrackingEnv("paper-n3", num_envs=64, episode_length=2000)
    env.reset(seed=3)
    headings, farthest = [], 0.0
    for _ in range(2000):
        env.step(torch.zeros(64, 3, 2))
        headings.append(torch.atan2(env.vel[:, 3, 1], env.vel[:, 3, 0]))
        farthest = max(farthest, env.pos[:, 3].abs().max().item())
    # steered home: at most a U-turn's diameter 2·v/ω = 2·0.5/1.0 beyond the arena
    assert 1.0 < farthest < 1.0 + 1.0
    turning = torch.stack(headings).diff(dim=0).abs()
    assert turning.max() > 0.05 and turning.mean() > 0.01


def test_reset_positions_are_uniform_in_the_unit_square():
    env = TrackingEnv("paper-n3", num_envs=4096)
    env.reset(seed=0)
    pos = env.pos
    assert pos.abs().max() <= 1.0
    assert pos.mean().abs() < 0.02 and abs(pos.var().item() - 1 / 3) < 0.01
    assert env.vel[:, :3].abs().max() == 0


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no GPU")
def test_cuda_matches_cpu():
    cpu = rollout(TrackingEnv("paper-n3", num_envs=8), 4, 0, 50)
    gpu = rollout(TrackingEnv("paper-n3", num_envs=8, device="cuda"), 4, 0, 50)
    for x, y in zip(cpu, gpu):
        torch.testing.assert_close(x, y.cpu(), rtol=1e-4, atol=1e-4)


def lattice_neighbours(i: int, rows: int = 3, columns: int = 3) -> list[int]:
    """Up, down, left, right of cell i on the lattice, worked out from its (row, column)."""
    r, c = divmod(i, columns)
    cells = [(r + dr, c + dc) for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1))]
    return sorted(a * columns + b for a, b in cells if 0 <= a < rows and 0 <= b < columns)


@pytest.mark.parametrize("dense", [True, False])
def test_eq8_eq9_by_hand_on_a_weighted_grid_3x3(dense):
    """grid-3x3 (2 to 4 neighbours each) with a distinct weight per link, α_ij = 1 + i/10 +
    j/100, and β_0 = 2: every slot's place, weight and reward term, by hand, in both forms."""
    grid = resolve_topology("grid-3x3")
    assert [grid.neighbours(i) for i in range(9)] == [lattice_neighbours(i) for i in range(9)]
    alpha = [[(1 + i / 10 + j / 100) * grid.A[i][j] for j in range(9)] for i in range(9)]
    topology = Topology(alpha, [2.0] + [0.0] * 8)
    k, m = 0.1, 0.3
    readouts = Readouts.build(topology, k, m, torch.device("cpu"), dense=dense)
    assert readouts.obs_dim == 4 + 4 * 4  # agent 4 has four neighbours
    pos = [(0.5 * e, 0.1 * e * e - 1) for e in range(9)] + [(2.0, -1.5)]
    vel = [(0.1 * e, -0.2 * e) for e in range(9)] + [(0.3, 0.2)]
    state = torch.tensor([[*p, *v] for p, v in zip(pos, vel)])[:, :, None]  # [10, 4, 1]
    obs, rewards, distance = observations_rewards_distances(state, readouts)

    def minus(a, b):
        return [a[0] - b[0], a[1] - b[1]]

    for i in range(9):
        expected, reward = [*pos[i], *vel[i]], 0.0
        for j in lattice_neighbours(i):
            a = alpha[i][j]
            expected += [a * x for x in minus(pos[j], pos[i]) + minus(vel[j], vel[i])]
            reward -= k * a * sum(x * x for x in minus(pos[i], pos[j]))
        if i == 0:
            expected += [2.0 * x for x in minus(pos[9], pos[0]) + minus(vel[9], vel[0])]
            reward -= m * 2.0 * sum(x * x for x in minus(pos[0], pos[9]))
        expected += [0.0] * (20 - len(expected))
        assert obs[0, i].tolist() == pytest.approx(expected, abs=1e-6), i
        assert rewards[0, i].item() == pytest.approx(reward, rel=1e-5), i
        assert distance[0, i].item() == pytest.approx(math.dist(pos[i], pos[9]), rel=1e-6)


@pytest.mark.parametrize("name", ["paper-n5-a2", "complete-4", "grid-4x4", "geometric-20"])
def test_dense_and_gathered_readouts_agree(name):
    topology = resolve_topology(name)
    n = topology.num_agents
    weights = torch.rand(n, n, generator=torch.Generator().manual_seed(1)) + 0.5
    weighted = Topology((topology.adjacency() * weights).tolist(), topology.B)
    state = torch.randn(n + 1, 4, 64, generator=torch.Generator().manual_seed(2))
    for graph, exact in ((topology, True), (weighted, False)):
        dense, gathered = (
            observations_rewards_distances(state, Readouts.build(graph, 0.1, 0.1, "cpu", form))
            for form in (True, False)
        )
        if exact:  # unit weights: p_j − p_i either way, bit for bit
            assert torch.equal(dense[0], gathered[0])
        for a, b in zip(dense, gathered):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_large_teams_step_and_too_large_batches_are_refused_with_sizes():
    env = TrackingEnv("grid-10x10", num_envs=3)
    obs = env.reset(seed=0)
    assert obs.shape == (3, 100, 20) and env.readouts.step_map is None  # gathered at N = 100
    obs, rewards, *_ = env.step(torch.zeros(3, 100, 2))
    assert torch.isfinite(obs).all() and rewards.shape == (3, 100)
    assert not hasattr(TrackingEnv("chain-200", contacts=False), "_pairs")
    with pytest.raises(MemoryError, match=r"1000 trackers needs about .* GiB .*contacts=False"):
        TrackingEnv("chain-1000", num_envs=100_000)


# A weighted N = 5 graph (rows are receivers): 0 ← 1 (0.5), 3 (2.0), 4 (1.5) and T (0.5);
# 1 ← 2 (0.25); 2 ← 0 (3.0), 4 (0.75); 3 ← T (2.5); 4 ← 3 (1.2) and T (0.4).
WEIGHTED_N5_A = [
    [0, 0.5, 0, 2.0, 1.5],
    [0, 0, 0.25, 0, 0],
    [3.0, 0, 0, 0, 0.75],
    [0, 0, 0, 0, 0],
    [0, 0, 0, 1.2, 0],
]
WEIGHTED_N5_B = [0.5, 0, 0, 2.5, 0.4]
# trackers 0..4, then the target (static: it keeps its position, and the velocity set here)
WEIGHTED_N5_POS = [[0.0, 0.0], [1.0, 0.0], [0.0, -1.0], [1.0, 1.0], [-1.0, 0.5], [0.5, 2.0]]
WEIGHTED_N5_VEL = [[0.2, 0.0], [0.0, -0.4], [0.1, 0.1], [-0.2, 0.0], [0.0, 0.0], [0.3, -0.1]]


@pytest.mark.parametrize("readout", ["dense", "gathered"])
def test_eq8_eq9_by_value_on_a_weighted_n5_graph(readout, monkeypatch):
    """Eq. (8) and (9) with non-0/1 weights and up to three neighbours, against numbers worked
    out by hand; the gathered readout is forced on the same N = 5 graph."""
    from mad3pg.env import tracking

    if readout == "gathered":
        monkeypatch.setattr(tracking, "DENSE_READOUT_MAX_AGENTS", 0)
    topology = Topology(WEIGHTED_N5_A, WEIGHTED_N5_B, name="weighted-n5")
    env = TrackingEnv(
        topology, contacts=False, target="static", reward_k=0.3, reward_m=0.2, reward="shared"
    )
    assert (env.readouts.step_map is None) == (readout == "gathered")
    assert env.obs_sizes == (20, 8, 12, 8, 12) and env.obs_dim == 20
    env.reset(seed=0)
    env.pos[0] = torch.tensor(WEIGHTED_N5_POS)
    env.vel[0] = torch.tensor(WEIGHTED_N5_VEL)
    z8, z12 = [0.0] * 8, [0.0] * 12
    expected = [
        # o_0 = [p_0, v_0, 0.5·X̃_1, 2·X̃_3, 1.5·X̃_4, 0.5·X̃_T]
        # X̃_1 = (1, 0, −0.2, −0.4), X̃_3 = (1, 1, −0.4, 0), X̃_4 = (−1, 0.5, −0.2, 0),
        # X̃_T = (0.5, 2, 0.1, −0.1)
        [0, 0, 0.2, 0, *(0.5, 0, -0.1, -0.2), *(2, 2, -0.8, 0), *(-1.5, 0.75, -0.3, 0)]
        + [0.25, 1, 0.05, -0.05],
        # o_1 = [p_1, v_1, 0.25·X̃_2], X̃_2 = (−1, −1, 0.1, 0.5)
        [1, 0, 0, -0.4, -0.25, -0.25, 0.025, 0.125, *z12],
        # o_2 = [p_2, v_2, 3·X̃_0, 0.75·X̃_4], X̃_0 = (0, 1, 0.1, −0.1), X̃_4 = (−1, 1.5, −0.1, −0.1)
        [0, -1, 0.1, 0.1, 0, 3, 0.3, -0.3, -0.75, 1.125, -0.075, -0.075, *z8],
        # o_3 = [p_3, v_3, 2.5·X̃_T], X̃_T = (−0.5, 1, 0.5, −0.1)
        [1, 1, -0.2, 0, -1.25, 2.5, 1.25, -0.25, *z12],
        # o_4 = [p_4, v_4, 1.2·X̃_3, 0.4·X̃_T], X̃_3 = (2, 0.5, −0.2, 0), X̃_T = (1.5, 1.5, 0.3, −0.1)
        [-1, 0.5, 0, 0, 2.4, 0.6, -0.24, 0, 0.6, 0.6, 0.12, -0.04, *z8],
    ]
    obs = env.observe()[0]
    for i in range(5):
        assert obs[i].tolist() == pytest.approx(expected[i], abs=1e-6), i
    # the replay's decode of the stored state gives the same numbers
    replayed = env.observe_states(env.physical_state())[0]
    for i in range(5):
        assert replayed[i].tolist() == pytest.approx(expected[i], abs=1e-6), i

    obs, rewards, _, _, info = env.step(torch.zeros(1, 5, 2))
    # zero action, no contacts: v' = 0.75·v, p' = p + 0.075·v; the static target stays at
    # (0.5, 2). p'_0 = (0.015, 0), p'_1 = (1, −0.03), p'_2 = (0.0075, −0.9925),
    # p'_3 = (0.985, 1), p'_4 = (−1, 0.5). Squared distances:
    # ‖p0−p1‖² = 0.971125, ‖p0−p3‖² = 1.9409, ‖p0−p4‖² = 1.280225, ‖p0−pT‖² = 4.235225,
    # ‖p1−p2‖² = 1.9114625, ‖p2−p0‖² = 0.9851125, ‖p2−p4‖² = 3.2426125,
    # ‖p3−pT‖² = 1.235225, ‖p4−p3‖² = 4.190225, ‖p4−pT‖² = 4.5
    private = [
        -0.3 * (0.5 * 0.971125 + 2 * 1.9409 + 1.5 * 1.280225) - 0.2 * 0.5 * 4.235225,  # −2.3098325
        -0.3 * 0.25 * 1.9114625,  # −0.1433596875
        -0.3 * (3 * 0.9851125 + 0.75 * 3.2426125),  # −1.6161890625
        -0.2 * 2.5 * 1.235225,  # −0.6176125
        -0.3 * 1.2 * 4.190225 - 0.2 * 0.4 * 4.5,  # −1.868481
    ]
    assert private == pytest.approx(
        [-2.3098325, -0.1433596875, -1.6161890625, -0.6176125, -1.868481]
    )
    assert info["private_reward"][0].tolist() == pytest.approx(private, rel=1e-5)
    assert rewards[0].tolist() == pytest.approx([-1.31109495] * 5, rel=1e-5)  # shared: the mean
    distances = [4.235225**0.5, 4.3709**0.5, 9.1976125**0.5, 1.235225**0.5, 4.5**0.5]
    assert info["distance"][0].tolist() == pytest.approx(distances, rel=1e-6)
    after = [
        [0.015, 0, 0.15, 0, *(0.4925, -0.015, -0.075, -0.15), *(1.94, 2, -0.6, 0)]
        + [-1.5225, 0.75, -0.225, 0, *(0.2425, 1, 0.075, -0.05)],
        [1, -0.03, 0, -0.3, *(-0.248125, -0.240625, 0.01875, 0.09375), *z12],
        [0.0075, -0.9925, 0.075, 0.075, *(0.0225, 2.9775, 0.225, -0.225)]
        + [-0.755625, 1.119375, -0.05625, -0.05625, *z8],
        [0.985, 1, -0.15, 0, *(-1.2125, 2.5, 1.125, -0.25), *z12],
        [-1, 0.5, 0, 0, *(2.382, 0.6, -0.18, 0), *(0.6, 0.6, 0.12, -0.04), *z8],
    ]
    for i in range(5):
        assert obs[0, i].tolist() == pytest.approx(after[i], abs=1e-6), i


def test_the_neighbourhood_reward_averages_r_i_with_the_rewards_of_its_observers():
    """paper-n3 (1 ← T, 2 ← 1, 3 ← 2): agent 1's position enters r_2, agent 2's enters r_3,
    agent 3's no one else's; so they are trained on (r_1 + r_2)/2, (r_2 + r_3)/2 and r_3."""
    env = TrackingEnv("paper-n3", num_envs=3, reward="neighbourhood")
    env.reset(seed=0)
    actions = torch.rand(3, 3, 2, generator=torch.Generator().manual_seed(0)) * 2 - 1
    _, rewards, _, _, info = env.step(actions)
    r = info["private_reward"]
    expected = torch.stack([(r[:, 0] + r[:, 1]) / 2, (r[:, 1] + r[:, 2]) / 2, r[:, 2]], dim=1)
    torch.testing.assert_close(rewards, expected)
    assert not torch.allclose(rewards, r)
    with pytest.raises(ValueError, match="reward"):
        TrackingEnv("paper-n3", reward="neighbours")
