"""The fixed-step integrators of the flow's ODE: every method once, in one registry, and the reference that runs them.

    rk = lookup("rk4")                                    # Method: name, order, Butcher tableau
    z1 = odeint(f, z0, t0=0.0, t1=1.0, steps=8, method="rk4")

Each method of :data:`METHODS` is an explicit Runge-Kutta method written as
its Butcher tableau: stage j evaluates ``k_j = f(t + c_j dt, z + dt sum_i
a_ji k_i)`` and the step is ``z + dt sum_j b_j k_j``. Two integrators read
that one tableau, so they cannot drift apart:

- :func:`odeint`, the torch reference (training's likelihood, the torch
  sampling backend, the latents of given joints), runs it as written;
- the Taichi kernels (kernels/concatsquash.py, through tinode.sampler) run
  :attr:`Method.rows`, its (c_j, b_j) pairs, handed to them as data.

The kernels keep three rows of state per sample (z, the running sum of b_j
k_j, the next stage's input), so stage j may use only k_{j-1}, with
``a_j,j-1 = c_j``; :class:`Method` refuses any other tableau when it is
defined. Euler, the midpoint rule and classical RK4 have that form.

The registry lives here, not in kernels/: data flows cli -> tinode ->
kernels and nothing below imports from above, and the kernels take flat
arrays, so they are handed the tableau as they are handed the weights and
know no method by name. This module imports no library (no torch, no Taichi,
no numpy), so the CLI offers the names and settings check them without
loading any of them. :func:`lookup` is the library's one refusal of an unknown
name (the CLI's options and the training settings offer these same names).
The choice of method and steps per factor is tinode.integration's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

# f(t, z) -> dz/dt shaped like z: a tensor in the library, any array with + and scalar * works.
Field = Callable[[float, Any], Any]


@dataclass(frozen=True)
class Method:
    """An explicit Runge-Kutta method of the form the kernels run (module docstring).

    Args:
        name: what ``--method`` and the model file call it.
        order: its global order of accuracy: halving the step divides the error by 2^order.
        c: (stages,) the stages' times within a step, as fractions of it.
        a: stages rows, row j the j weights of k_0 .. k_{j-1} in stage j's input.
        b: (stages,) the weights of the stages' slopes in the step.
    """

    name: str
    order: int
    c: tuple[float, ...]
    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]

    def __post_init__(self):
        shaped = len(self.b) == len(self.c) >= 1 and [len(row) for row in self.a] == list(range(len(self.c)))
        previous_only = shaped and self.c[0] == 0 and all(
            row[-1] == c and not any(row[:-1]) for row, c in zip(self.a[1:], self.c[1:]))
        if not previous_only:
            raise ValueError(f"method {self.name!r}: the kernels run tableaus whose stage j uses k_(j-1) alone, "
                             f"with a[j][j-1] = c[j]; got c {self.c}, a {self.a}, b {self.b}")

    @property
    def stages(self) -> int:
        """Network evaluations per step."""
        return len(self.c)

    @property
    def rows(self) -> tuple[tuple[float, float], ...]:
        """(c_j, b_j) per stage: the whole tableau in the kernels' form."""
        return tuple(zip(self.c, self.b))


# Cheapest first: the order --method lists them in.
METHODS = {m.name: m for m in (
    Method("euler", 1, c=(0.0,), a=((),), b=(1.0,)),
    Method("midpoint", 2, c=(0.0, 0.5), a=((), (0.5,)), b=(0.0, 1.0)),
    Method("rk4", 4, c=(0.0, 0.5, 0.5, 1.0), a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
           b=(1 / 6, 1 / 3, 1 / 3, 1 / 6)),
)}


def lookup(name: str) -> Method:
    """The registered method called ``name``; a one-line ValueError naming the valid ones otherwise."""
    if isinstance(name, str) and name in METHODS:
        return METHODS[name]
    raise ValueError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}")


def odeint(f: Field, z0, t0: float = 0.0, t1: float = 1.0, steps: int = 8, method: str = "rk4"):
    """Integrate dz/dt = f(t, z) from t0 to t1 in ``steps`` equal steps of a registered method.

    Args:
        f: the field, f(t: float, z) -> dz/dt shaped like z.
        z0: the initial state, a tensor of any shape (gradients flow through every step).
        t0, t1: start and end time (t1 < t0 integrates backwards, as the likelihood does).
        steps: number of fixed steps (>= 1).
        method: a name in :data:`METHODS`.
    Returns:
        the state at t1, shaped like z0.
    """
    rk = lookup(method)
    if steps < 1:
        raise ValueError(f"steps must be at least 1, got {steps}")
    dt = (t1 - t0) / steps
    z = z0
    for n in range(steps):
        t = t0 + n * dt
        k = []
        for c_j, a_j in zip(rk.c, rk.a):
            k.append(f(t + c_j * dt, _plus(z, dt, a_j, k)))
        z = _plus(z, dt, rk.b, k)
    return z


def _plus(z, dt: float, weights: tuple[float, ...], k: list):
    """z + dt sum_i w_i k_i; zero weights (most of an explicit tableau) cost nothing."""
    for w, k_i in zip(weights, k):
        if w:
            z = z + (w * dt) * k_i
    return z
