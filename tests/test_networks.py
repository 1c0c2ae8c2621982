"""Stacked per-agent networks against agent-by-agent computations."""

import math

import pytest
import torch

from mad3pg.networks import StackedMLP, prefix_mask


def generator(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_each_agent_is_its_own_mlp():
    net = StackedMLP(prefix_mask([5, 5, 5], 5), 4, hidden=8, generator=generator())
    x = torch.randn(3, 7, 5, generator=generator(1))
    y = net(x)
    for i in range(3):
        h = x[i]
        for index, (w, b) in enumerate(net.layers()):
            h = h @ w[i] + b[i]
            if index < 2:
                h = torch.relu(h)
        torch.testing.assert_close(y[i], h)


def test_initialisation_uses_each_agents_true_fan_in_and_zero_unused_rows():
    net = StackedMLP(prefix_mask([4, 9, 16], 16), 1, hidden=400, generator=generator())
    weight, bias = net.layers()[0]
    for i, fan_in in enumerate([4, 9, 16]):
        bound = 1 / math.sqrt(fan_in)
        used = weight[i, :fan_in]
        assert used.abs().max() <= bound and used.abs().max() > 0.95 * bound
        assert bias[i].abs().max() <= bound
        assert (weight[i, fan_in:] == 0).all()
    hidden_weight, _ = net.layers()[1]
    assert hidden_weight.abs().max() <= 1 / math.sqrt(400)


def test_unused_inputs_never_reach_the_output_and_their_weights_stay_zero():
    mask = torch.tensor([[1, 1, 0, 1], [0, 1, 1, 1]], dtype=torch.bool)  # not just a prefix
    net = StackedMLP(mask, 2, tanh_output=True, generator=generator())
    x = torch.randn(2, 8, 4, generator=generator(2))
    optimizer = torch.optim.Adam(net.parameters(), lr=0.1)
    for _ in range(3):
        optimizer.zero_grad()
        net(x).square().sum().backward()
        optimizer.step()
    weight = net.layers()[0][0]
    assert (weight[0, 2] == 0).all() and (weight[1, 0] == 0).all()
    assert (weight[0, 0] != 0).any()
    moved = x.clone()
    moved[0, :, 2] += 5.0  # an input agent 0 does not use
    moved[1] += 1.0  # another agent's input
    torch.testing.assert_close(net(moved)[0], net(x)[0])


def test_shapes_tanh_preactivation_and_external_params():
    net = StackedMLP(prefix_mask([8, 8, 8], 8), 2, tanh_output=True, generator=generator())
    x = torch.randn(3, 5, 8, generator=generator(3))
    out, pre = net.forward_with_preactivation(x)
    assert out.shape == pre.shape == (3, 5, 2)
    torch.testing.assert_close(out, torch.tanh(pre))
    assert net.layers()[1][0].shape == (3, 64, 64)
    target = net.params.detach().clone() * 0.5  # a target network is just another [N, P]
    assert not torch.allclose(net(x, target), out)


def test_same_generator_seed_same_weights():
    mask = prefix_mask([4, 4], 4)
    a = StackedMLP(mask, 1, generator=generator(5))
    b = StackedMLP(mask, 1, generator=generator(5))
    c = StackedMLP(mask, 1, generator=generator(6))
    assert torch.equal(a.params, b.params) and not torch.equal(a.params, c.params)


def test_bad_masks_are_refused():
    with pytest.raises(ValueError, match="input sizes"):
        prefix_mask([4, 5], 4)
    with pytest.raises(ValueError, match="at least one used input"):
        StackedMLP(torch.tensor([[1, 0], [0, 0]], dtype=torch.bool), 1)


def test_glorot_initialisation_bounds_and_zero_biases():
    net = StackedMLP(prefix_mask([4, 16], 16), 2, hidden=400, init="glorot", generator=generator())
    fan_outs = [400, 400, 2]
    for index, (weight, bias) in enumerate(net.layers()):
        assert (bias == 0).all()
        for i, fan_in in enumerate([4, 16] if index == 0 else [400, 400]):
            bound = math.sqrt(6 / (fan_in + fan_outs[index]))
            used = weight[i, :fan_in]
            assert used.abs().max() <= bound and used.abs().max() > 0.95 * bound
    assert (net.layers()[0][0][0, 4:] == 0).all()
    with pytest.raises(ValueError, match="init must be one of torch, glorot"):
        StackedMLP(prefix_mask([4], 4), 1, init="xavier")


def test_per_tensor_clip_bounds_each_weight_and_bias_of_each_agent_apart():
    from mad3pg.networks import per_tensor_clip_

    net = StackedMLP(prefix_mask([3, 2], 3), 1, hidden=2, generator=generator())
    # layout per agent: W1 (3×2) b1 (2) W2 (2×2) b2 (2) W3 (2×1) b3 (1)
    assert net.tensor_index.tolist() == [0] * 6 + [1] * 2 + [2] * 4 + [3] * 2 + [4] * 2 + [5]
    grad = torch.zeros(2, 17)
    grad[0, 6:8] = torch.tensor([3.0, 4.0])  # agent 0's b1: norm 5, scaled to 0.5
    grad[0, 16] = 0.2  # agent 0's b3: under the limit, untouched
    grad[1, :6] = 1.0  # agent 1's W1: norm √6
    norms = per_tensor_clip_(grad, net.tensor_index, net.num_tensors, 0.5)
    torch.testing.assert_close(norms[0], torch.tensor([0, 5.0, 0, 0, 0, 0.2]))
    torch.testing.assert_close(grad[0, 6:8], torch.tensor([0.3, 0.4]), atol=1e-6, rtol=0)
    assert grad[0, 16] == pytest.approx(0.2)
    torch.testing.assert_close(grad[1, :6], torch.full((6,), 0.5 / math.sqrt(6)), atol=1e-6, rtol=0)
    assert (grad[1, 6:] == 0).all()
