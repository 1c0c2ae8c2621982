"""experiments/exploration_noise.py: the noise is the same for every policy it compares."""

import torch
from script_loader import load_script


def _script():
    return load_script("experiments/exploration_noise.py")


def test_every_policy_meets_the_same_noise_so_the_differences_are_paired():
    script = _script()
    obs = torch.zeros(3, 4, 12)
    zero, one = (lambda o: torch.zeros(3, 4, 2)), (lambda o: torch.ones(3, 4, 2))
    first, second = script.with_noise(zero, 0.3), script.with_noise(one, 0.3)
    for _ in range(2):  # step by step, the same draws
        assert torch.equal(first(obs) + 1, second(obs))
    noise = script.with_noise(zero, 0.3)(obs)
    assert noise.std() > 0.1 and torch.equal(script.with_noise(one, 0.0)(obs), one(obs))
