"""Batched collision distances of a kinematic tree's geometry, and the refinement's collision term.

The geometry arrives flat (``G`` primitives, ``P`` pairs to check):

- ``geom_int`` (G, 2) int32: the node whose frame carries the primitive (-1: the
  base frame, e.g. a scene obstacle or a link fixed to the base), its shape code
  (:mod:`.distance`).
- ``geom_float`` (G, 16): size (3) in :mod:`.distance`'s layout, the primitive's
  rotation row-major (9) and position (3) in that frame, and the radius of a
  sphere about its origin that holds it (the broad phase).
- ``pairs`` (P, 2) int32: geometry indices.

Node frames come from :func:`.fk.sample_fk` over a chain whose "end
effectors" are the nodes themselves (``frames_chain``), so the joint axes and
origins needed for gradients are the frames' own. The gradient of a pair's
distance is ``n . (v_b - v_a)``, the witness points' velocities per joint
summed over each node's ancestors (``node_parent``).
"""

from typing import NamedTuple

import numpy as np
import taichi as ti

from . import distance as _dist
from . import fk as _fk
from .runtime import ensure_init, is_tensor, ti_func, ti_kernel, torch_module

G_SIZE, G_ROT, G_POS, G_BOUND = 0, 3, 12, 15
GEOM_FLOAT_COLS = 16
# Workers of the standalone kernels: enough to balance a CPU's threads, few enough
# that their per-worker frames and placed primitives stay in cache.
WORKERS = 1024


class CollisionSet(NamedTuple):
    """Geometry and pairs as the kernels take them (see the module docstring).

    frames: a chain over the robot's nodes as its end effectors (kernels.fk.Chain).
    node_parent: (n_nodes,) int32 parent node of each node (-1: on the base).
    """

    frames: _fk.Chain
    node_parent: np.ndarray
    geom_int: np.ndarray
    geom_float: np.ndarray
    pairs: np.ndarray

    @property
    def n_pairs(self) -> int:
        return int(self.pairs.shape[0])


def bounding_radius(shape: int, size) -> float:
    """Radius [m] of the smallest sphere about a primitive's origin that holds it."""
    s = np.asarray(size, dtype=np.float64)
    if shape == _dist.SPHERE:
        return float(s[0])
    if shape == _dist.CAPSULE:
        return float(s[0] + s[1])
    if shape == _dist.BOX:
        return float(np.linalg.norm(s))
    return float(np.hypot(s[0], s[1]))


def geom_row(shape: int, size, rotation, position) -> np.ndarray:
    """One ``geom_float`` row (GEOM_FLOAT_COLS,) from a size (3,), rotation (3, 3) and position (3,)."""
    row = np.zeros(GEOM_FLOAT_COLS)
    row[G_SIZE:G_SIZE + 3] = size
    row[G_ROT:G_ROT + 9] = np.asarray(rotation, dtype=np.float64).reshape(9)
    row[G_POS:G_POS + 3] = position
    row[G_BOUND] = bounding_radius(shape, size)
    return row


@ti_func
def quat_matrix(w, x, y, z):
    """Rotation matrix of a unit quaternion (w first)."""
    return ti.Matrix([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@ti_func
def _node_frame(s, k, frames: ti.template()):
    R = quat_matrix(frames[s, k, 3], frames[s, k, 4], frames[s, k, 5], frames[s, k, 6])
    return R, ti.Vector([frames[s, k, 0], frames[s, k, 1], frames[s, k, 2]])


@ti_func
def place(s, w, frames: ti.template(), geom_int: ti.template(), geom_float: ti.template(),
          placed: ti.template()):
    """World rotation and position of every node-borne primitive of sample ``s`` into ``placed[w]``."""
    for g in range(geom_int.shape[0]):
        k = geom_int[g, 0]
        if k >= 0:
            Rk, pk = _node_frame(s, k, frames)
            Ro = _fk._load_mat(geom_float, g, G_ROT)
            po = ti.Vector([geom_float[g, G_POS + r] for r in ti.static(range(3))])
            R = Rk @ Ro
            p = pk + Rk @ po
            for r, c in ti.static(ti.ndrange(3, 3)):
                placed[w, g, 3 * r + c] = R[r, c]
            for r in ti.static(range(3)):
                placed[w, g, 9 + r] = p[r]


@ti_func
def _placed(w, g, geom_int: ti.template(), geom_float: ti.template(), placed: ti.template()):
    """(R, p) of primitive ``g`` in the base frame: from ``placed[w]`` if a node carries it, else its own."""
    R = _fk._load_mat(geom_float, g, G_ROT)
    p = ti.Vector([geom_float[g, G_POS + r] for r in ti.static(range(3))])
    if geom_int[g, 0] >= 0:
        R = ti.Matrix([[placed[w, g, 3 * r + c] for c in ti.static(range(3))] for r in ti.static(range(3))])
        p = ti.Vector([placed[w, g, 9 + r] for r in ti.static(range(3))])
    return R, p


@ti_func
def _point_velocity_into(s, k, point, scale, frames: ti.template(), node_int: ti.template(),
                         node_float: ti.template(), node_parent: ti.template(), normal,
                         grad: ti.template(), w):
    """grad[w, j] += scale * normal . (velocity of ``point``, carried by node ``k``, per unit of joint j)."""
    m = k
    while m >= 0:
        qidx = node_int[m, _fk.I_QIDX]
        if qidx >= 0:
            Rm, pm = _node_frame(s, m, frames)
            axis = Rm @ ti.Vector([node_float[m, _fk.F_AXIS + r] for r in ti.static(range(3))])
            v = axis
            if node_int[m, _fk.I_TYPE] == _fk.REVOLUTE:
                v = axis.cross(point - pm)
            grad[w, qidx] += scale * node_float[m, _fk.F_MULT] * normal.dot(v)
        m = node_parent[m]


@ti_func
def clearance(s, w, frames: ti.template(), node_int: ti.template(), node_float: ti.template(),
              node_parent: ti.template(), geom_int: ti.template(), geom_float: ti.template(),
              pairs: ti.template(), placed: ti.template(), active, grad: ti.template(),
              hess: ti.template(), rhs: ti.template(), exact_min,
              terms: ti.template()):
    """Smallest signed distance over the pairs of sample ``s`` (frames in ``frames[s]``), and the hinge cost.

    A pair whose bounding spheres lie more than ``active`` [m] apart is skipped
    (with ``exact_min`` non-zero, only once it cannot be the smallest either), so
    the result is exact up to ``active`` and a lower bound beyond it. With
    ``terms``, each pair closer than ``active`` adds its hinge residual
    ``h = active - d`` and gradient ``g = dd/dq`` to the refinement's normal
    equations: ``hess[s] += g g^T`` (lower triangle) and ``rhs[s] += h g``;
    ``grad[w]`` is scratch. Returns (min distance [m], sum of h^2 [m^2]).
    """
    place(s, w, frames, geom_int, geom_float, placed)
    best = active * 0 + 1e30
    cost = active * 0
    n = grad.shape[1]
    if ti.static(terms):
        for a in range(n):
            rhs[s, a] = 0.0
            for b in range(a + 1):
                hess[s, a, b] = 0.0
    n_pairs = pairs.shape[0]
    first = 0
    if exact_min:
        # The pair nearest by its bounding spheres goes first: its distance then lets most
        # others be skipped as farther (branch and bound).
        nearest = active * 0 + 1e30
        for c in range(n_pairs):
            ga, gb = pairs[c, 0], pairs[c, 1]
            _, pa = _placed(w, ga, geom_int, geom_float, placed)
            _, pb = _placed(w, gb, geom_int, geom_float, placed)
            lower = (pb - pa).norm() - geom_float[ga, G_BOUND] - geom_float[gb, G_BOUND]
            if lower < nearest:
                nearest, first = lower, c
    for t in range(n_pairs):
        # Visit order: ``first``, then the others as listed (``first`` takes slot 0's place).
        c = first if t == 0 else (0 if t == first else t)
        ga, gb = pairs[c, 0], pairs[c, 1]
        Ra, pa = _placed(w, ga, geom_int, geom_float, placed)
        Rb, pb = _placed(w, gb, geom_int, geom_float, placed)
        lower = (pb - pa).norm() - geom_float[ga, G_BOUND] - geom_float[gb, G_BOUND]
        skip = lower > active
        if exact_min:
            skip = skip and lower >= best
        if skip:
            best = ti.min(best, lower)
        else:
            sa = ti.Vector([geom_float[ga, G_SIZE + r] for r in ti.static(range(3))])
            sb = ti.Vector([geom_float[gb, G_SIZE + r] for r in ti.static(range(3))])
            d, normal, wa, wb = _dist.signed_distance(geom_int[ga, 1], sa, Ra, pa, geom_int[gb, 1], sb, Rb, pb)
            best = ti.min(best, d)
            if ti.static(terms):
                if d < active:
                    h = active - d
                    cost += h * h
                    for j in range(n):
                        grad[w, j] = 0.0
                    _point_velocity_into(s, geom_int[gb, 0], wb, 1.0, frames, node_int, node_float,
                                         node_parent, normal, grad, w)
                    _point_velocity_into(s, geom_int[ga, 0], wa, -1.0, frames, node_int, node_float,
                                         node_parent, normal, grad, w)
                    for a in range(n):
                        rhs[s, a] += h * grad[w, a]
                        for b in range(a + 1):
                            hess[s, a, b] += grad[w, a] * grad[w, b]
    return best, cost


@ti_kernel
def _clearance_kernel(q: ti.types.ndarray(ndim=2), f_int: ti.types.ndarray(ndim=2),
                      f_float: ti.types.ndarray(ndim=2), f_ee: ti.types.ndarray(ndim=1),
                      f_tip: ti.types.ndarray(ndim=2), scratch: ti.types.ndarray(ndim=3),
                      frames: ti.types.ndarray(ndim=3), jac: ti.types.ndarray(ndim=4),
                      node_parent: ti.types.ndarray(ndim=1), geom_int: ti.types.ndarray(ndim=2),
                      geom_float: ti.types.ndarray(ndim=2), pairs: ti.types.ndarray(ndim=2),
                      placed: ti.types.ndarray(ndim=3), grad: ti.types.ndarray(ndim=2),
                      hess: ti.types.ndarray(ndim=3), rhs: ti.types.ndarray(ndim=2),
                      qbuf: ti.types.ndarray(ndim=2), out: ti.types.ndarray(ndim=1), active: ti.f64,
                      exact_min: ti.i32):
    n_samples = q.shape[0]
    workers = qbuf.shape[0]
    chunk = (n_samples + workers - 1) // workers
    for w in range(workers):
        for i in range(w * chunk, ti.min(n_samples, (w + 1) * chunk)):
            for j in range(q.shape[1]):
                qbuf[w, j] = q[i, j]
            _fk.sample_fk(w, qbuf, f_int, f_float, f_ee, f_tip, scratch, frames, jac, False)
            best, _ = clearance(w, w, frames, f_int, f_float, node_parent, geom_int, geom_float, pairs, placed,
                                active, grad, hess, rhs, exact_min, False)
            out[i] = best


def frame_arrays(cset: CollisionSet) -> tuple:
    """The node-frames chain's arrays as kernel arguments (float64)."""
    return _fk.chain_arrays(cset.frames, np.float64)


def _inputs(cset: CollisionSet, q) -> tuple[np.ndarray, int]:
    q = np.ascontiguousarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != cset.frames.dof:
        raise ValueError(f"q must have shape (N, {cset.frames.dof}), got {q.shape}")
    return q, q.shape[0]


def _work(cset: CollisionSet, n: int) -> tuple:
    """Per-worker scratch of the standalone kernels: (frame scratch, frames, dummy Jacobian, placed, qbuf)."""
    workers = min(n, WORKERS)
    nodes, dof = cset.frames.ee_node.shape[0], cset.frames.dof
    return (_fk.scratch_for(cset.frames, workers, np.float64), np.empty((workers, nodes, 7)),
            np.empty((1, 1, 6, 1)), np.empty((workers, max(len(cset.geom_int), 1), 12)),
            np.empty((workers, dof)))


def min_distance(cset: CollisionSet, q, exact: bool = True, active: float = 0.0) -> np.ndarray:
    """(N,) smallest signed distance [m] over the pairs of each of (N, dof) configurations q
    (+1e30 without pairs). A torch tensor is answered with a float64 tensor on its device
    (computed on the host).

    ``exact=False`` skips every pair whose bounding spheres lie farther apart than
    ``active`` [m]: the answer is then exact up to ``active`` and a lower bound beyond,
    which is all a freedom test against a margin below ``active`` needs, for less work.
    """
    if is_tensor(q):
        return torch_module().from_numpy(min_distance(cset, q.detach().cpu().numpy(), exact, active)).to(q.device)
    ensure_init()
    q, n = _inputs(cset, q)
    out = np.full(n, 1e30)
    if n == 0 or cset.n_pairs == 0:
        return out
    scratch, frames, jac, placed, qbuf = _work(cset, n)
    _clearance_kernel(q, *frame_arrays(cset), scratch, frames, jac, cset.node_parent, cset.geom_int,
                      cset.geom_float, cset.pairs, placed, np.empty((1, cset.frames.dof)),
                      np.empty((1, 1, 1)), np.empty((1, 1)), qbuf, out, float(active), int(bool(exact)))
    return out


def pair_distances(cset: CollisionSet, q) -> np.ndarray:
    """(N, P) signed distance [m] of every pair for (N, dof) configurations q.

    One launch of :func:`min_distance`'s kernel per pair (a pair alone is never
    skipped): one compiled kernel serves both, and Taichi compiles the distance
    code once per kernel that inlines it.
    """
    q, n = _inputs(cset, q)
    out = np.empty((n, cset.n_pairs))
    for c in range(cset.n_pairs):
        out[:, c] = min_distance(cset._replace(pairs=np.ascontiguousarray(cset.pairs[c:c + 1])), q)
    return out
