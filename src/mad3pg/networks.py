"""Per-agent networks stacked along a leading agent dimension.

Every agent has its own weights, but the N agents' layers are one tensor ``[N, in, out]``, so a
single batched matmul (``baddbmm``) serves all of them. All of a network's weights and biases
live in one parameter ``[N, P]`` (each layer is a view of it): the optimiser, the per-agent
gradient clipping and the Polyak average then each touch one tensor instead of six.

Which inputs an agent uses is data: ``input_mask  # [N, in]``. Unused inputs (an actor's
padding, the agents outside a critic's view) have zero weights whose gradient is masked out
(so they stay zero), and each agent is initialised as if its first layer had its true fan-in,
the number of inputs it uses.

Two initialisations: ``torch`` (``nn.Linear``'s default, U(±1/√fan_in) for weights and biases)
and ``glorot`` (Glorot-uniform weights and zero biases, the default of the TensorFlow layers the
MADDPG reference code is built from).
"""

from __future__ import annotations

import torch
from torch import nn


class StackedMLP(nn.Module):
    """N ReLU MLPs with two hidden layers (64 units each by default, the paper's Table 2).

    ``forward`` maps ``x  # [N, B, in]`` to ``[N, B, out]``; ``forward_with_preactivation``
    also returns the last layer's input to ``tanh`` (for the actor's ``1e-3·mean(pre²)``
    regulariser). Both take optional ``params  # [N, P]`` in place of the module's own, which
    is how target networks (plain tensors of the same layout) are evaluated.
    """

    def __init__(
        self,
        input_mask: torch.Tensor,
        out_features: int,
        *,
        hidden: int = 64,
        tanh_output: bool = False,
        init: str = "torch",
        generator: torch.Generator | None = None,
        layer_norm: bool = False,
    ) -> None:
        super().__init__()
        self.layer_norm = layer_norm  # normalise each hidden layer's units (no learned scale)
        if init not in INITS:
            raise ValueError(f"init must be one of {', '.join(INITS)}, got {init!r}")
        input_mask = torch.as_tensor(input_mask, dtype=torch.bool).cpu()
        if input_mask.ndim != 2 or not input_mask.any(dim=1).all():
            raise ValueError(
                "input_mask must be [N, in] booleans with at least one used input per agent, "
                f"got shape {tuple(input_mask.shape)}"
            )
        num_agents, in_features = input_mask.shape
        dims = [in_features, hidden, hidden, out_features]
        self.shapes = list(zip(dims[:-1], dims[1:]))  # (in, out) per layer
        self.num_agents, self.tanh_output = num_agents, tanh_output
        blocks = []
        for index, (fan_in_max, fan_out) in enumerate(self.shapes):
            fan_in = input_mask.sum(dim=1) if index == 0 else torch.full((num_agents,), fan_in_max)
            fan_in = fan_in.float()[:, None, None]  # [N, 1, 1]
            unit = torch.rand(num_agents, fan_in_max + 1, fan_out, generator=generator)
            if init == "torch":  # U(±1/√fan_in) for weights and biases
                values = (2 * unit - 1) * fan_in.rsqrt()
            else:  # glorot: U(±√(6 / (fan_in + fan_out))) weights, zero biases
                values = (2 * unit - 1) * (6 / (fan_in + fan_out)).sqrt()
                values[:, -1] = 0.0
            if index == 0:
                values[:, :-1] *= input_mask[:, :, None]
            blocks.append(values.reshape(num_agents, -1))
        self.params = nn.Parameter(torch.cat(blocks, dim=1))  # [N, P]
        self.register_buffer("input_mask", input_mask[:, :, None].float())  # [N, in, 1]
        # 1 where a parameter is in use: the first layer's rows of unused inputs are 0 here
        params_mask = torch.ones_like(self.params, dtype=torch.bool)
        params_mask[:, : in_features * hidden] = (
            input_mask[:, :, None].expand(-1, -1, hidden).reshape(num_agents, -1)
        )
        self.register_buffer("params_mask", params_mask.float())  # [N, P]
        # which tensor (layer's weight or bias: 0..5) each entry of the [N, P] layout belongs to
        segments = []
        for index, (fan_in, fan_out) in enumerate(self.shapes):
            segments.append(torch.full((fan_in * fan_out,), 2 * index))
            segments.append(torch.full((fan_out,), 2 * index + 1))
        self.register_buffer("tensor_index", torch.cat(segments))  # [P]
        self.num_tensors = 2 * len(self.shapes)
        self.params.register_hook(self._mask_gradient)

    def _mask_gradient(self, grad: torch.Tensor) -> torch.Tensor:
        """Unused weights get no gradient, so they stay exactly zero under any optimiser."""
        return grad * self.params_mask

    @property
    def in_features(self) -> int:
        return self.shapes[0][0]

    def layers(self, params: torch.Tensor | None = None) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """``(weight [N, in, out], bias [N, 1, out])`` views of ``params`` for each layer."""
        params = self.params if params is None else params
        layers, offset = [], 0
        for fan_in, fan_out in self.shapes:
            size = (fan_in + 1) * fan_out
            block = params[:, offset : offset + size].view(self.num_agents, fan_in + 1, fan_out)
            layers.append((block[:, :fan_in], block[:, fan_in:]))
            offset += size
        return layers

    def forward_with_preactivation(
        self, x: torch.Tensor, params: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """x [N, B, in] -> (output, pre-activation) [N, B, out] each"""
        *hidden_layers, (weight, bias) = self.layers(params)
        hidden = x
        for w, b in hidden_layers:
            # in place on the product: one fresh [N, B, hidden] tensor per layer, not three
            hidden = torch.bmm(hidden, w).add_(b)
            if self.layer_norm:
                hidden = nn.functional.layer_norm(hidden, hidden.shape[-1:])
            hidden = hidden.relu_()
        pre = torch.baddbmm(bias, hidden, weight)
        return (torch.tanh(pre) if self.tanh_output else pre), pre

    def forward(self, x: torch.Tensor, params: torch.Tensor | None = None) -> torch.Tensor:
        return self.forward_with_preactivation(x, params)[0]


def prefix_mask(sizes: list[int], width: int) -> torch.Tensor:
    """``[N, width]`` mask using the first ``sizes[i]`` inputs of agent i (zero padding after)."""
    if not all(0 < size <= width for size in sizes):
        raise ValueError(f"input sizes must be in 1..{width}, got {sizes}")
    return torch.arange(width)[None, :] < torch.tensor(sizes)[:, None]


INITS = ("torch", "glorot")
CLIP_SCOPES = ("network", "tensor")


def per_tensor_clip_(
    grad: torch.Tensor, tensor_index: torch.Tensor, num_tensors: int, max_norm: float
) -> torch.Tensor:
    """Scale each agent's gradient of each weight matrix and bias (``tensor_index  # [P]``
    names it, one of ``num_tensors``: given, not read off the index, so a GPU update never
    waits for the host) to norm ≤ max_norm, in place, as the MADDPG code's
    ``minimize_and_clip`` does (``tf.clip_by_norm`` per variable); returns the norms before.
    grad [N, P] -> [N, T]

    The sums run in index order: a one-hot matmul doing the same is twice as fast (40 against
    90 µs a call) but rounds differently, and one rounding apart a 25,000-episode run ends
    elsewhere (seed 0: −0.0080 against −0.0228), so that change waits for a rerun of
    results/ddpg_settings.md."""
    squares = grad.new_zeros(grad.shape[0], num_tensors).index_add_(1, tensor_index, grad.square())
    norms = squares.sqrt_()
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)  # [N, T]
    grad.mul_(scale.index_select(1, tensor_index))
    return norms


def per_agent_clip_(grad: torch.Tensor, max_norm: float) -> torch.Tensor:
    """Scale each agent's row of ``grad  # [N, P]`` to norm ≤ max_norm, in place, as
    ``torch.nn.utils.clip_grad_norm_`` does for one network; returns the norms before.  # [N]"""
    norms = grad.norm(dim=1)
    grad.mul_((max_norm / (norms + 1e-6)).clamp(max=1.0)[:, None])
    return norms
