"""Stacked per-agent networks against agent-by-agent computations."""

import math

import pytest
import torch

from mad3pg.networks import StackedLinear, StackedMLP


def generator(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_stacked_linear_equals_one_affine_map_per_agent():
    layer = StackedLinear(3, 5, 4, generator=generator())
    x = torch.randn(3, 7, 5, generator=generator(1))
    y = layer(x)
    for i in range(3):
        expected = x[i] @ layer.weight[i] + layer.bias[i]
        torch.testing.assert_close(y[i], expected)


def test_initialisation_uses_each_agents_true_fan_in_and_zero_padding_rows():
    layer = StackedLinear(3, 16, 400, true_in_features=[4, 9, 16], generator=generator())
    for i, fan_in in enumerate([4, 9, 16]):
        bound = 1 / math.sqrt(fan_in)
        used = layer.weight[i, :fan_in]
        assert used.abs().max() <= bound and used.abs().max() > 0.95 * bound
        assert layer.bias[i].abs().max() <= bound
        assert (layer.weight[i, fan_in:] == 0).all()


def test_padding_never_reaches_the_output_and_its_weights_stay_zero():
    net = StackedMLP(2, 6, 2, true_in_features=[4, 6], tanh_output=True, generator=generator())
    x = torch.randn(2, 8, 6, generator=generator(2))
    x[0, :, 4:] = 0.0  # agent 0's padding
    loss = net(x).square().sum()
    loss.backward()
    assert (net.layers[0].weight.grad[0, 4:] == 0).all()
    noisy = x.clone()
    noisy[1] += 1.0  # another agent's input must not move agent 0
    torch.testing.assert_close(net(noisy)[0], net(x)[0])


def test_mlp_shapes_tanh_and_preactivation():
    net = StackedMLP(3, 8, 2, tanh_output=True, generator=generator())
    out, pre = net.forward_with_preactivation(torch.randn(3, 5, 8, generator=generator(3)))
    assert out.shape == pre.shape == (3, 5, 2)
    torch.testing.assert_close(out, torch.tanh(pre))
    assert len(net.layers) == 3 and net.layers[1].weight.shape == (3, 64, 64)


def test_same_generator_seed_same_weights():
    a = StackedMLP(2, 4, 1, generator=generator(5))
    b = StackedMLP(2, 4, 1, generator=generator(5))
    c = StackedMLP(2, 4, 1, generator=generator(6))
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters()))
    assert not torch.equal(a.layers[0].weight, c.layers[0].weight)


def test_bad_true_sizes_are_refused():
    with pytest.raises(ValueError, match="true_in_features"):
        StackedLinear(2, 4, 3, true_in_features=[4, 5])
