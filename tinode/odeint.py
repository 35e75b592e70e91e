"""Fixed-step ODE integration in torch: the reference the Taichi integrator is tested against.

    z1 = odeint(f, z0, t0=0.0, t1=1.0, steps=8, method="rk4")

``f(t, z)`` takes a Python float time and a tensor state and returns dz/dt of
the same shape. Integration may run backwards (t1 < t0), which maximum
likelihood training uses to map joints back to latents. Gradients flow through
every step.
"""

from __future__ import annotations

from typing import Callable

import torch

from . import choices

Field = Callable[[float, torch.Tensor], torch.Tensor]


class Euler:
    """z + dt f(t, z): one evaluation per step, first order."""

    evaluations = 1

    @staticmethod
    def step(f: Field, t: float, dt: float, z: torch.Tensor) -> torch.Tensor:
        return z + dt * f(t, z)


class Midpoint:
    """Explicit midpoint rule: two evaluations per step, second order."""

    evaluations = 2

    @staticmethod
    def step(f: Field, t: float, dt: float, z: torch.Tensor) -> torch.Tensor:
        k1 = f(t, z)
        return z + dt * f(t + dt / 2, z + (dt / 2) * k1)


class RK4:
    """Classical Runge-Kutta: four evaluations per step, fourth order."""

    evaluations = 4

    @staticmethod
    def step(f: Field, t: float, dt: float, z: torch.Tensor) -> torch.Tensor:
        k1 = f(t, z)
        k2 = f(t + dt / 2, z + (dt / 2) * k1)
        k3 = f(t + dt / 2, z + (dt / 2) * k2)
        k4 = f(t + dt, z + dt * k3)
        return z + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)


METHODS = dict(zip(choices.METHODS, (Euler, Midpoint, RK4)))


def odeint(f: Field, z0: torch.Tensor, t0: float = 0.0, t1: float = 1.0, steps: int = 8,
           method: str = "rk4") -> torch.Tensor:
    """Integrate dz/dt = f(t, z) from t0 to t1 in ``steps`` equal steps.

    Args:
        f: the field, f(t: float, z: Tensor) -> Tensor shaped like z.
        z0: initial state, any shape.
        t0, t1: start and end time (t1 < t0 integrates backwards).
        steps: number of fixed steps (>= 1).
        method: 'euler', 'midpoint' or 'rk4'.
    Returns:
        the state at t1, shaped like z0.
    """
    solver = METHODS.get(method)
    if solver is None:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if steps < 1:
        raise ValueError(f"steps must be at least 1, got {steps}")
    dt = (t1 - t0) / steps
    z = z0
    for k in range(steps):
        z = solver.step(f, t0 + k * dt, dt, z)
    return z
