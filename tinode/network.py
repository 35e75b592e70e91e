"""The hidden dynamics h(z, c, t) of the conditional CNF (NODE IK's ConcatSquash MLP).

Every layer is conditioned in affine form on the context k = [t, c]:

    layer(h, k) = (W h + b) ⊙ σ(G k + g) + B k

Because k is t plus a condition that stays fixed while one sample is
integrated, each layer splits into a per-sample constant part (G_c c + g,
B_c c), computed once, and a part linear in t (G_t t, B_t t). ``condition``
returns the constant parts; ``dynamics`` evaluates h from them. The torch and
Taichi integrators both run on this split, so each ODE step costs only the
W h products.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import NamedTuple

import torch
from torch import nn

from . import choices

ACTIVATIONS = dict(zip(choices.ACTIVATIONS, (torch.tanh, nn.functional.silu)))


@dataclass(frozen=True)
class NetworkConfig:
    """Shape of the dynamics network.

    dof: state size (active joints); cond_dim: condition features (9 per end
    effector); width: hidden units per layer; depth: hidden layers;
    activation: 'tanh' or 'silu'.
    """

    dof: int
    cond_dim: int
    width: int = 512
    depth: int = 4
    activation: str = "silu"

    def __post_init__(self):
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {', '.join(ACTIVATIONS)}, got {self.activation!r}")
        for name in ("dof", "cond_dim", "width", "depth"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")

    def to_dict(self) -> dict:
        return asdict(self)


class LayerArrays(NamedTuple):
    """One ConcatSquash layer's parameters as plain float32 tensors, split by what they multiply:
    weight (d_out, d_in) and bias (d_out,) of the linear map; gate_t, shift_t (d_out,) the time
    columns; gate_c, shift_c (d_out, cond_dim) the condition columns; gate_b (d_out,) the gate's bias."""

    weight: torch.Tensor
    bias: torch.Tensor
    gate_t: torch.Tensor
    gate_c: torch.Tensor
    gate_b: torch.Tensor
    shift_t: torch.Tensor
    shift_c: torch.Tensor


class ConcatSquash(nn.Module):
    """One conditioned layer: (W h + b) ⊙ σ(G k + g) + B k with k = [t, c]."""

    def __init__(self, d_in: int, d_out: int, d_cond: int):
        super().__init__()
        self.linear = nn.Linear(d_in, d_out)
        self.gate = nn.Linear(1 + d_cond, d_out)
        self.shift = nn.Linear(1 + d_cond, d_out, bias=False)

    def condition(self, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-sample constants (N, d_out) x 2: G_c c + g and B_c c."""
        gate = nn.functional.linear(cond, self.gate.weight[:, 1:], self.gate.bias)
        shift = nn.functional.linear(cond, self.shift.weight[:, 1:])
        return gate, shift

    def arrays(self) -> LayerArrays:
        """A detached float32 copy of the parameters, for integrators outside torch (kernels/)."""
        with torch.no_grad():
            g, s = self.gate.weight.detach().float(), self.shift.weight.detach().float()
            return LayerArrays(self.linear.weight.detach().float().clone(), self.linear.bias.detach().float().clone(),
                               g[:, 0].clone(), g[:, 1:].clone(), self.gate.bias.detach().float().clone(),
                               s[:, 0].clone(), s[:, 1:].clone())

    def forward(self, h: torch.Tensor, t: torch.Tensor, gate_c: torch.Tensor, shift_c: torch.Tensor):
        """h (N, d_in), t (N, 1) or a scalar, constants from :meth:`condition`; returns (N, d_out)."""
        gate = torch.sigmoid(gate_c + t * self.gate.weight[:, 0])
        return self.linear(h) * gate + shift_c + t * self.shift.weight[:, 0]


class Dynamics(nn.Module):
    """h(z, c, t): (N, dof) state, (N, cond_dim) condition, time in [0, 1] -> (N, dof)."""

    def __init__(self, config: NetworkConfig):
        super().__init__()
        self.config = config
        dims = [config.dof] + [config.width] * config.depth + [config.dof]
        self.layers = nn.ModuleList(ConcatSquash(a, b, config.cond_dim) for a, b in zip(dims[:-1], dims[1:]))
        self.act = ACTIVATIONS[config.activation]

    def condition(self, cond: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Per-layer per-sample constants for (N, cond_dim) conditions (see module docstring)."""
        return [layer.condition(cond) for layer in self.layers]

    def dynamics(self, t, z: torch.Tensor, conditioned: list) -> torch.Tensor:
        """h at time ``t`` (scalar or (N, 1)) for state z (N, dof), given :meth:`condition`'s output."""
        h = z
        last = len(self.layers) - 1
        for k, (layer, (gate_c, shift_c)) in enumerate(zip(self.layers, conditioned)):
            h = layer(h, t, gate_c, shift_c)
            if k < last:
                h = self.act(h)
        return h

    def forward(self, t, z: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """h(z, c, t) in one call: t scalar or (N, 1), z (N, dof), cond (N, cond_dim)."""
        return self.dynamics(t, z, self.condition(cond))

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
