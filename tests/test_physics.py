"""Physics against hand-computed steps and a loop-by-loop transcription of MPE's rules."""

import math

import numpy as np
import pytest
import torch

from mad3pg import TrackingEnv
from mad3pg.env import physics


def place(env: TrackingEnv, pos, vel) -> None:
    env.pos[0] = torch.tensor(pos, dtype=torch.float32)
    env.vel[0] = torch.tensor(vel, dtype=torch.float32)


@pytest.mark.parametrize("mass", [1.0, 2.0])
def test_one_step_by_hand(mass):
    env = TrackingEnv("paper-n3", contacts=False, target="static", mass=mass)
    env.reset(seed=0)
    place(
        env,
        [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [2.0, 2.0]],
        [[0.4, -0.2], [0.0, 0.0], [-1.0, 1.0], [0.0, 0.0]],
    )
    u = torch.tensor([[[1.0, 0.5], [0.0, -1.0], [0.2, 0.2]]])
    env.step(u)
    # v' = v·(1 − 0.25) + (5·u / m)·0.1 ;  p' = p + v'·0.1
    k = 0.5 / mass
    v_expected = [[0.4 * 0.75 + k, -0.2 * 0.75 + 0.5 * k], [0.0, -k],
                  [-0.75 + 0.2 * k, 0.75 + 0.2 * k]]  # fmt: skip
    p_expected = [
        [0.0 + 0.1 * v_expected[0][0], 0.0 + 0.1 * v_expected[0][1]],
        [1.0 + 0.1 * v_expected[1][0], 0.0 + 0.1 * v_expected[1][1]],
        [0.0 + 0.1 * v_expected[2][0], 1.0 + 0.1 * v_expected[2][1]],
    ]
    np.testing.assert_allclose(env.vel[0, :3].numpy(), v_expected, atol=1e-6)
    np.testing.assert_allclose(env.pos[0, :3].numpy(), p_expected, atol=1e-6)
    assert env.pos[0, 3].tolist() == [2.0, 2.0]  # the static target stays


def test_max_speed_clamps_the_velocity_before_the_position_update():
    env = TrackingEnv("paper-n3", contacts=False, target="static", max_speed=0.3)
    env.reset(seed=0)
    place(env, [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [2.0, 2.0]], [[0.0, 0.0]] * 4)
    env.step(torch.tensor([[[1.0, 0.0], [0.0, 0.1], [0.0, 0.0]]]))
    # tracker 0: v = 0.5 > 0.3 -> 0.3 ; tracker 1: v = 0.05 stays
    assert env.vel[0, 0].tolist() == pytest.approx([0.3, 0.0], abs=1e-6)
    assert env.vel[0, 1].tolist() == pytest.approx([0.0, 0.05], abs=1e-6)
    assert env.pos[0, 0].tolist() == pytest.approx([0.03, 0.0], abs=1e-6)


def test_contact_force_of_two_overlapping_trackers_by_hand():
    env = TrackingEnv("paper-n3", target="static")
    env.reset(seed=0)
    place(env, [[0.0, 0.0], [0.08, 0.0], [5.0, 5.0], [9.0, 9.0]], [[0.0, 0.0]] * 4)
    env.step(torch.zeros(1, 3, 2))
    # sizes 0.05 + 0.05 = 0.1 > 0.08: penetration = 1e-3·log(1 + exp(0.02/1e-3))
    penetration = 1e-3 * math.log1p(math.exp(0.02 / 1e-3))
    force = 100.0 * penetration  # along (p_0 − p_1)/d = (−1, 0) for tracker 0
    dv = force * 0.1
    np.testing.assert_allclose(env.vel[0, 0].numpy(), [-dv, 0.0], rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(env.vel[0, 1].numpy(), [dv, 0.0], rtol=1e-5, atol=1e-9)
    assert env.vel[0, 2].abs().max().item() < 1e-9  # far from everyone


def mpe_contact_forces(pos: np.ndarray, size: float, strength=100.0, margin=1e-3) -> np.ndarray:
    """MPE's World.apply_environment_force / get_collision_force, transcribed loop by loop."""
    force = np.zeros_like(pos, dtype=np.float64)
    for a in range(len(pos)):
        for b in range(a + 1, len(pos)):
            delta = pos[a] - pos[b]
            dist = np.sqrt(np.sum(np.square(delta)))
            penetration = np.logaddexp(0, -(dist - 2 * size) / margin) * margin
            f = strength * delta / dist * penetration
            force[a] += f
            force[b] -= f
    return force


@pytest.mark.parametrize("n", [2, 3, 5])
def test_contact_force_matches_mpe_reference(n):
    rng = np.random.default_rng(n)
    pos = rng.uniform(-0.12, 0.12, size=(64, n, 2))  # crowded: many pairs in contact
    state = torch.zeros(n + 1, 4, 64)
    state[:n, :2] = torch.tensor(pos, dtype=torch.float32).permute(1, 2, 0)
    pairs = physics.ContactPairs.build(n)
    ours = physics.contact_force(state, pairs, 0.05, 100.0, 1e-3).permute(2, 0, 1).numpy()
    reference = np.stack(
        [mpe_contact_forces(p.astype(np.float32).astype(np.float64), 0.05) for p in pos]
    )
    assert np.abs(reference).max() > 1.0  # the test exercises real contacts
    np.testing.assert_allclose(ours, reference, rtol=1e-4, atol=1e-5)


def test_the_push_one_tracker_reads_from_relative_positions_is_the_contact_force():
    """physics.push_from, the force on tracker 0 from the others' relative positions, equals
    contact_force's (MPE's) on the same world; a masked tracker adds nothing."""
    pos = torch.tensor([[0.0, 0.0], [0.07, 0.03], [-0.02, -0.08], [1.0, 1.0]])  # trackers
    state = torch.zeros(5, 4, 1)
    state[:4, :2, 0] = pos
    model = physics.ContactModel(size=0.05, strength=100.0, margin=1e-3, sensitivity=5.0)
    pairs = physics.ContactPairs.build(4)
    reference = physics.contact_force(state, pairs, 0.05, 100.0, 1e-3)[:, :, 0]  # [N, 2]
    relative = pos[1:] - pos[0]  # [K, 2]
    pushed = physics.push_from(relative, torch.ones(3), model)
    torch.testing.assert_close(pushed, reference[0], rtol=1e-5, atol=1e-7)
    alone = physics.push_from(relative, torch.tensor([1.0, 0.0, 0.0]), model)
    assert torch.linalg.vector_norm(alone - pushed) > 0.1  # tracker 2 overlapped
