"""The conditional CNF in torch: sampling z -> q and the two training objectives.

State lives in normalized joint space ([-1, 1] per joint by its limits); time
runs from t = 0 (latent, z ~ N(0, s²I)) to t = 1 (joints). The base
distribution of both objectives is N(0, I).

- :func:`fm_loss`: conditional flow matching on the straight path
  z_t = (1 - t) z + t q, whose velocity is q - z. One network evaluation per
  sample, no ODE solve.
- :func:`log_prob` / :func:`ml_loss`: maximum likelihood as in FFJORD: the
  state and the running log-density change are integrated together from
  q (t = 1) back to z (t = 0) with the fixed-step integrator, which gradients
  flow through.
"""

from __future__ import annotations

import math

import torch

from .choices import PROBES, TIME_SAMPLINGS, TRACES
from .integrators import odeint
from .network import Dynamics


def sample(net: Dynamics, cond: torch.Tensor, z0: torch.Tensor, steps: int = 8,
           method: str = "rk4") -> torch.Tensor:
    """Integrate latents to normalized joints with the torch reference integrator.

    Args:
        net: the dynamics network.
        cond: (N, cond_dim) condition features of the targets.
        z0: (N, dof) latents.
        steps, method: fixed-step integration (see :func:`tinode.integrators.odeint`).
    Returns:
        (N, dof) normalized joint values (not clamped).
    """
    conditioned = net.condition(cond)
    return odeint(lambda t, z: net.dynamics(t, z, conditioned), z0, 0.0, 1.0, steps, method)


def sample_times(n: int, like: torch.Tensor, time_sampling: str = "uniform",
                 generator: torch.Generator | None = None) -> torch.Tensor:
    """(n, 1) training times in (0, 1) on ``like``'s device and dtype.

    'uniform': t ~ U(0, 1). 'logit-normal': t = sigmoid(u), u ~ N(0, 1), which
    puts more weight on the middle of the path, where the velocity target is
    most ambiguous (Esser et al. 2024 found it helps rectified flows).
    """
    if time_sampling == "uniform":
        return torch.rand(n, 1, generator=generator, device=like.device, dtype=like.dtype)
    if time_sampling == "logit-normal":
        u = torch.randn(n, 1, generator=generator, device=like.device, dtype=like.dtype)
        return torch.sigmoid(u)
    raise ValueError(f"time_sampling must be one of {', '.join(TIME_SAMPLINGS)}, got {time_sampling!r}")


def fm_loss(net: Dynamics, q: torch.Tensor, cond: torch.Tensor, generator: torch.Generator | None = None,
            time_sampling: str = "uniform", z: torch.Tensor | None = None) -> torch.Tensor:
    """Conditional flow-matching loss (scalar): mean over samples of |h(z_t, c, t) - (q - z)|².

    Args:
        net: the dynamics network.
        q: (N, dof) normalized joints (the t = 1 end).
        cond: (N, cond_dim) condition features of q's poses.
        generator: torch RNG for z ~ N(0, I) and t (on q's device).
        time_sampling: how t is drawn, see :func:`sample_times`.
        z: (N, dof) latents paired with q, e.g. the ones another flow carried to q
            (a distillation, :class:`tinode.trainingdata.DistilledPairs`); default
            drawn from N(0, I), independent of q.
    """
    if z is None:
        z = torch.randn(q.shape, generator=generator, device=q.device, dtype=q.dtype)
    t = sample_times(q.shape[0], q, time_sampling, generator)
    zt = (1 - t) * z + t * q
    residual = net(t, zt, cond) - (q - z)
    return residual.square().sum(dim=1).mean()


def _divergence_exact(h: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """(N,) trace of dh/dz from one vector-Jacobian product per coordinate."""
    div = torch.zeros(h.shape[0], device=h.device, dtype=h.dtype)
    for i in range(h.shape[1]):
        (row,) = torch.autograd.grad(h[:, i].sum(), z, create_graph=True)
        div = div + row[:, i]
    return div


def _divergence_hutchinson(h: torch.Tensor, z: torch.Tensor, probe: torch.Tensor) -> torch.Tensor:
    """(N,) unbiased trace estimate eᵀ (dh/dz) e from one vector-Jacobian product."""
    (vjp,) = torch.autograd.grad(h, z, probe, create_graph=True)
    return (vjp * probe).sum(dim=1)


def draw_probe(like: torch.Tensor, kind: str = "rademacher",
               generator: torch.Generator | None = None) -> torch.Tensor:
    """A Hutchinson probe shaped like ``like``: Rademacher ±1 or standard Gaussian entries."""
    if kind == "rademacher":
        bits = torch.randint(0, 2, like.shape, generator=generator, device=like.device)
        return (2 * bits - 1).to(like.dtype)
    if kind == "gaussian":
        return torch.randn(like.shape, generator=generator, device=like.device, dtype=like.dtype)
    raise ValueError(f"probe must be one of {', '.join(PROBES)}, got {kind!r}")


def log_prob(net: Dynamics, q: torch.Tensor, cond: torch.Tensor, steps: int = 8, method: str = "rk4",
             trace: str = "hutchinson", generator: torch.Generator | None = None,
             probe: str = "rademacher") -> torch.Tensor:
    """log p(q | c) of normalized joints under the flow, FFJORD-style.

    The augmented state [z, a] runs from [q, 0] at t = 1 back to t = 0 with
    da/dt = div h(z, c, t), so a(0) = -∫₀¹ div h dt and
    log p(q | c) = log N(z(0); 0, I) + a(0). Gradients flow through every step.

    Args:
        net: the dynamics network.
        q: (N, dof) normalized joints.
        cond: (N, cond_dim) condition features.
        steps, method: fixed-step integration (see :func:`tinode.integrators.odeint`).
        trace: 'hutchinson' (one vjp per evaluation, one probe per sample held
            fixed over the whole solve, unbiased) or 'exact' (dof vjps).
        generator: torch RNG for the probe.
        probe: 'rademacher' or 'gaussian' Hutchinson probe.
    Returns:
        (N,) log densities in normalized joint space [nats].
    """
    if trace not in TRACES:
        raise ValueError(f"trace must be one of {', '.join(TRACES)}, got {trace!r}")
    dof = q.shape[1]
    conditioned = net.condition(cond)
    eps = draw_probe(q, probe, generator) if trace == "hutchinson" else None

    def field(t: float, state: torch.Tensor) -> torch.Tensor:
        with torch.enable_grad():
            z = state[:, :dof]
            if not z.requires_grad:
                z = z.detach().requires_grad_(True)
            h = net.dynamics(t, z, conditioned)
            div = _divergence_exact(h, z) if eps is None else _divergence_hutchinson(h, z, eps)
        return torch.cat([h, div[:, None]], dim=1)

    state1 = torch.cat([q, torch.zeros_like(q[:, :1])], dim=1)
    state0 = odeint(field, state1, 1.0, 0.0, steps, method)
    z0, a0 = state0[:, :dof], state0[:, dof]
    log_base = -0.5 * z0.square().sum(dim=1) - 0.5 * dof * math.log(2 * math.pi)
    return log_base + a0


def ml_loss(net: Dynamics, q: torch.Tensor, cond: torch.Tensor, steps: int = 8, method: str = "rk4",
            trace: str = "hutchinson", generator: torch.Generator | None = None,
            probe: str = "rademacher") -> torch.Tensor:
    """Maximum-likelihood loss (scalar): -mean log p(q | c), arguments as :func:`log_prob`."""
    return -log_prob(net, q, cond, steps, method, trace, generator, probe).mean()
