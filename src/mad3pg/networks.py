"""Per-agent networks stacked along a leading agent dimension (SPEC §5).

Every agent has its own weights, but the N agents' layers are one tensor ``[N, in, out]``, so a
single batched matmul (``baddbmm``) serves all of them. Agents whose inputs are shorter than the
widest one get zero-padded inputs; their weight rows for the padding are zero and are
initialised as if the layer had the agent's true fan-in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


class StackedLinear(nn.Module):
    """N independent affine maps: ``y_i = x_i W_i + b_i``.  x [N, B, in] -> y [N, B, out]"""

    def __init__(
        self,
        num_agents: int,
        in_features: int,
        out_features: int,
        *,
        true_in_features: Sequence[int] | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        fan_in = list(true_in_features or [in_features] * num_agents)
        if len(fan_in) != num_agents or not all(0 < f <= in_features for f in fan_in):
            raise ValueError(
                f"true_in_features must list {num_agents} sizes in 1..{in_features}, got {fan_in}"
            )
        self.true_in_features = tuple(fan_in)
        # nn.Linear's default init, U(−1/√fan_in, 1/√fan_in) for weights and biases, per agent
        bound = torch.tensor([1.0 / math.sqrt(f) for f in fan_in])[:, None, None]  # [N, 1, 1]
        unit = torch.rand(num_agents, in_features + 1, out_features, generator=generator)
        values = (2 * unit - 1) * bound
        rows = torch.arange(in_features)[None, :, None]  # [1, in, 1]
        mask = (rows < torch.tensor(fan_in)[:, None, None]).float()  # [N, in, 1]
        self.weight = nn.Parameter(values[:, :in_features] * mask)  # [N, in, out]
        self.bias = nn.Parameter(values[:, in_features:])  # [N, 1, out]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class StackedMLP(nn.Module):
    """N two-hidden-layer ReLU MLPs (64 units each by default, the paper's Table 2).

    ``forward`` returns the output; ``forward_with_preactivation`` also the last layer's input
    to ``tanh`` (for the actor's ``1e-3·mean(pre-activation²)`` regulariser).
    """

    def __init__(
        self,
        num_agents: int,
        in_features: int,
        out_features: int,
        *,
        hidden: int = 64,
        true_in_features: Sequence[int] | None = None,
        tanh_output: bool = False,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            [
                StackedLinear(
                    num_agents,
                    in_features,
                    hidden,
                    true_in_features=true_in_features,
                    generator=generator,
                ),
                StackedLinear(num_agents, hidden, hidden, generator=generator),
                StackedLinear(num_agents, hidden, out_features, generator=generator),
            ]
        )
        self.tanh_output = tanh_output

    def forward_with_preactivation(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x [N, B, in] -> (output, pre-activation) [N, B, out] each"""
        hidden = x
        for layer in self.layers[:-1]:
            hidden = torch.relu(layer(hidden))
        pre = self.layers[-1](hidden)
        return (torch.tanh(pre) if self.tanh_output else pre), pre

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_with_preactivation(x)[0]
