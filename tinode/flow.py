"""The conditional CNF in torch: sampling z -> q (and, with training, the objectives).

State lives in normalized joint space ([-1, 1] per joint by its limits); time
runs from t = 0 (latent, z ~ N(0, s²I)) to t = 1 (joints).
"""

from __future__ import annotations

import torch

from .network import Dynamics
from .odeint import odeint


def sample(net: Dynamics, cond: torch.Tensor, z0: torch.Tensor, steps: int = 8,
           method: str = "rk4") -> torch.Tensor:
    """Integrate latents to normalized joints with the torch reference integrator.

    Args:
        net: the dynamics network.
        cond: (N, cond_dim) condition features of the targets.
        z0: (N, dof) latents.
        steps, method: fixed-step integration (see :func:`tinode.odeint.odeint`).
    Returns:
        (N, dof) normalized joint values (not clamped).
    """
    conditioned = net.condition(cond)
    return odeint(lambda t, z: net.dynamics(t, z, conditioned), z0, 0.0, 1.0, steps, method)
