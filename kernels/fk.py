"""Batched forward kinematics and geometric Jacobians over a flat kinematic tree.

The tree is a list of *nodes*, one per movable joint, in topological order
(parents first). Fixed joints are folded into the next node's origin or into an
end effector's tip transform by the caller, so the kernel only ever moves
through joints that move. A node's link frame is the frame of its joint's child link.

One generic kernel serves every robot: the structure arrives as the arrays
below, so nothing is compiled per robot. Per node it carries the *axis frame*
F = R U instead of the link frame R, with U a fixed rotation whose third column
is the joint axis: the joint then turns F about its own z axis, which mixes two
columns and needs one sine and one cosine, and F's third column is the joint
axis in the base frame (the Jacobian's angular column). From the parent's axis
frame to the node's at zero joint value is a fixed step, rotation
``G = U_parent^T Ro U`` and translation ``U_parent^T po``, precomposed by
:func:`node_row`, so a node costs one 3x3 product and one rotated vector.

A sample keeps one running frame in registers while the tree is a chain; only
nodes whose children do not follow them directly store their frame in a small
per-sample scratch slot, so a serial arm touches no scratch memory at all.

Array layouts (``dof`` active joints, ``n_ee`` end effectors):

- ``node_int`` (n_nodes, 4 + 2 n_ee) int32: joint type (1 revolute, 2
  prismatic), active index of the joint value (-1: none, the node is held at
  ``offset``), slot to read the parent frame from (-1: the previous node's
  frame, -2: the base frame), slot to store this frame in (-1: none), then one
  0/1 column per end effector telling whether the node lies on its path, then
  one Jacobian mode per end effector (JAC_*, see :func:`set_jacobian_modes`).
- ``node_float`` (n_nodes, 38): the joint as the URDF gives it — axis in the
  link frame (3), origin rotation relative to the parent's link frame
  row-major (9) and translation (3), multiplier and offset: the joint value is
  ``mult * q[qidx] + offset`` (mimic joints reuse their leader's index) — then
  what the kernel reads besides mult and offset: the step's rotation G (9)
  and translation (3), and the node's axis frame U (9), all row-major.
- ``ee_node`` (n_ee,) int32: the node an end effector hangs from (-1: the base).
- ``ee_tip`` (n_ee, 12): tip rotation row-major (9) and translation (3) in
  that node's link frame.
"""


import math
from fractions import Fraction
from typing import NamedTuple

import numpy as np
import taichi as ti

from .runtime import beside, empty, ensure_init, is_tensor, launchable, serial, ti_func, ti_kernel, torch_module

REVOLUTE = 1
PRISMATIC = 2

# Column indices of node_int; the n_ee ancestor columns from I_ANC are followed
# by n_ee Jacobian-mode columns.
I_TYPE, I_QIDX, I_SLOT_IN, I_SLOT_OUT, I_ANC = 0, 1, 2, 3, 4
# Jacobian modes: what a node does to its column of an end effector's Jacobian.
JAC_NONE, JAC_SET, JAC_ADD, JAC_ZERO = 0, 1, 2, 3
# Column offsets of node_float.
F_AXIS, F_ROT, F_POS, F_MULT, F_OFFSET = 0, 3, 12, 15, 16
F_STEP_ROT, F_STEP_POS, F_AXIS_FRAME = 17, 26, 29
NODE_FLOAT_COLS = 38

SLOT_PREVIOUS = -1
SLOT_BASE = -2


class Chain(NamedTuple):
    """A compiled kinematic tree as flat arrays (see the module docstring)."""

    node_int: np.ndarray
    node_float: np.ndarray
    ee_node: np.ndarray
    ee_tip: np.ndarray
    n_slots: int
    dof: int

    @property
    def n_ee(self) -> int:
        return int(self.ee_node.shape[0])


def axis_frame(axis: np.ndarray) -> np.ndarray:
    """(3, 3) rotation whose third column is the unit vector ``axis``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = helper - (helper @ axis) * axis
    u /= np.linalg.norm(u)
    return np.column_stack([u, np.cross(axis, u), axis])


def node_row(origin: np.ndarray, axis: np.ndarray, mult: float, offset: float,
             parent_row: np.ndarray | None) -> np.ndarray:
    """A node's ``node_float`` row (NODE_FLOAT_COLS,) in float64.

    Args:
        origin: (4, 4) joint origin in the parent node's link frame (the base
            frame for a root node), fixed joints before it folded in.
        axis: (3,) unit joint axis in the joint's frame.
        mult, offset: the joint value is ``mult * q[qidx] + offset``.
        parent_row: the parent node's row, None for a root node.
    """
    U = axis_frame(axis)
    Up = np.eye(3) if parent_row is None else parent_row[F_AXIS_FRAME:F_AXIS_FRAME + 9].reshape(3, 3)
    row = np.zeros(NODE_FLOAT_COLS)
    row[F_AXIS:F_AXIS + 3] = axis
    row[F_ROT:F_ROT + 9] = origin[:3, :3].reshape(9)
    row[F_POS:F_POS + 3] = origin[:3, 3]
    row[F_MULT] = mult
    row[F_OFFSET] = offset
    row[F_STEP_ROT:F_STEP_ROT + 9] = (Up.T @ origin[:3, :3] @ U).reshape(9)
    row[F_STEP_POS:F_STEP_POS + 3] = Up.T @ origin[:3, 3]
    row[F_AXIS_FRAME:F_AXIS_FRAME + 9] = U.reshape(9)
    return row


def set_jacobian_modes(node_int: np.ndarray) -> None:
    """Fill the Jacobian-mode columns of ``node_int`` from its qidx and ancestor columns.

    The first node of a column on an end effector's path sets the column, later
    ones (mimic joints) add to it, and one node off the path zeroes each column
    the path does not touch, so no pass zeroes the whole Jacobian first and
    only mimic joints read an entry back before the last pass.
    """
    n_ee = (node_int.shape[1] - I_ANC) // 2
    for e in range(n_ee):
        mode = node_int[:, I_ANC + n_ee + e]
        mode[:] = JAC_NONE
        touched = set()
        for k, col in enumerate(node_int[:, I_QIDX]):
            if col >= 0 and node_int[k, I_ANC + e]:
                mode[k] = JAC_ADD if col in touched else JAC_SET
                touched.add(col)
        for k, col in enumerate(node_int[:, I_QIDX]):
            if col >= 0 and col not in touched:
                mode[k] = JAC_ZERO
                touched.add(col)


# sin/cos without libm: r = x - n pi/2 with |r| <= pi/4, then Taylor polynomials
# in r^2, each stopping where its next term falls below the dtype's rounding at
# |r| = pi/4 (float64: 5e-17 for sin, 2e-18 for cos; float32: 2e-9, 1e-10). The
# reduction uses pi/2 rounded to the dtype, which adds |n| times its rounding
# error (float64: 6e-17 per quadrant, float32: 4e-8): fast-math would fold a
# split constant (Cody-Waite) back into one anyway.
_SIN_COEF = tuple(float(Fraction((-1) ** k, math.factorial(2 * k + 1))) for k in range(1, 8))
_COS_COEF = tuple(float(Fraction((-1) ** k, math.factorial(2 * k))) for k in range(1, 9))


def _real_type(arr) -> tuple:
    """(ti.f64,) or (ti.f32,): the float type of a kernel array, in a form ti.static passes on."""
    return (ti.f64,) if arr.get_type().element_type == ti.f64 else (ti.f32,)


def _sincos_coefficients(dt) -> tuple:
    """Coefficients of r^3, r^5, ... (sin) and of r^2, r^4, ... (cos) for ``dt``."""
    return (_SIN_COEF, _COS_COEF) if dt == ti.f64 else (_SIN_COEF[:4], _COS_COEF[:5])


@ti_func
def _pair(z, coef: ti.template(), j: ti.template(), dt: ti.template()):
    """coef[2j] + coef[2j+1] z, as far as coef reaches (0 past its end)."""
    v = z * 0
    if ti.static(2 * j + 1 < len(coef)):
        v = dt(coef[2 * j]) + dt(coef[2 * j + 1]) * z
    elif ti.static(2 * j < len(coef)):
        v += dt(coef[2 * j])
    return v


@ti_func
def _poly(z, coef: ti.template(), dt: ti.template()):
    """sum_j coef[j] z^j for up to 8 coefficients.

    The long float64 polynomials use Estrin's scheme, a tree of depth 3 instead
    of Horner's chain of 7 dependent multiply-adds; the short float32 ones keep
    Horner's. Each measured faster for its dtype (the compiler packs a float32
    tree into vector lanes and loses more in shuffles than it gains).
    """
    ti.static_assert(len(coef) <= 8)
    v = z * 0
    if ti.static(len(coef) > 5):
        z2 = z * z
        v = (_pair(z, coef, 0, dt) + _pair(z, coef, 1, dt) * z2
             + (_pair(z, coef, 2, dt) + _pair(z, coef, 3, dt) * z2) * (z2 * z2))
    else:
        v += dt(coef[-1])
        for t in ti.static(range(len(coef) - 2, -1, -1)):
            v = v * z + dt(coef[t])
    return v


@ti_func
def sincos(x, dt: ti.template()):
    """(sin x, cos x) in ``dt`` (ti.f32 or ti.f64) without libm or branches.

    Error: the dtype's rounding plus about |x| eps/2 from the reduction
    (float64: 2e-16 at |x| = pi; float32: 4e-8 per quadrant); |x| < 2^30.
    """
    sin_coef, cos_coef = ti.static(_sincos_coefficients(dt))
    k = ti.round(x * dt(2 / math.pi))
    n = ti.cast(k, ti.i32)
    r = x - k * dt(math.pi / 2)
    r2 = r * r
    s = r + r * r2 * _poly(r2, sin_coef, dt)
    c = 1 + r2 * _poly(r2, cos_coef, dt)
    # Quadrant n mod 4: (s, c), (c, -s), (-s, -c), (-c, s).
    swap = (n & 1) != 0
    sin_x = ti.select(swap, c, s)
    cos_x = ti.select(swap, s, c)
    sin_x = ti.select((n & 2) != 0, -sin_x, sin_x)
    cos_x = ti.select(((n + 1) & 2) != 0, -cos_x, cos_x)
    return sin_x, cos_x


@ti_func
def _pick(cond, a, b):
    """``a`` where ``cond`` else ``b``, elementwise over two 4-vectors, without a branch."""
    return ti.Vector([ti.select(cond, a[j], b[j]) for j in ti.static(range(4))])


@ti_func
def matrix_to_quat(R):
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix, without branches.

    Row j of 4 q q^T, read off the matrix, is 4 q_j q: the row with the largest
    diagonal entry (Shepperd's pivot) normalized is q up to sign. Selects instead
    of branches: random poses mispredict a branch on the pivot about half the time.
    """
    one = R[0, 0] * 0 + 1
    d21, d02, d10 = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    s01, s02, s12 = R[0, 1] + R[1, 0], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1]
    t0 = one + R[0, 0] + R[1, 1] + R[2, 2]
    t1 = one + R[0, 0] - R[1, 1] - R[2, 2]
    t2 = one - R[0, 0] + R[1, 1] - R[2, 2]
    t3 = one - R[0, 0] - R[1, 1] + R[2, 2]
    a = _pick(t0 >= t1, ti.Vector([t0, d21, d02, d10]), ti.Vector([d21, t1, s01, s02]))
    ta = ti.max(t0, t1)
    b = _pick(t2 >= t3, ti.Vector([d02, s01, t2, s12]), ti.Vector([d10, s02, s12, t3]))
    tb = ti.max(t2, t3)
    v = _pick(ta >= tb, a, b)
    return v * (ti.select(v[0] < 0, -one, one) / v.norm())


@ti_func
def _load_mat(arr: ti.template(), row, col):
    """3x3 matrix stored row-major from column ``col`` of ``arr[row]``."""
    return ti.Matrix([[arr[row, col + 3 * r + c] for c in ti.static(range(3))]
                      for r in ti.static(range(3))])


@ti_func
def _load_rt(arr: ti.template(), row, col):
    """Rotation (row-major 9) and translation (3) stored from column ``col`` of ``arr[row]``."""
    return _load_mat(arr, row, col), ti.Vector([arr[row, col + 9 + r] for r in ti.static(range(3))])


@ti_func
def _load_slot(scratch: ti.template(), i, slot):
    """Frame (axis-frame rotation, position) stored in ``scratch[i, slot]``."""
    F = ti.Matrix([[scratch[i, slot, 3 * r + c] for c in ti.static(range(3))]
                   for r in ti.static(range(3))])
    return F, ti.Vector([scratch[i, slot, 9 + r] for r in ti.static(range(3))])


@ti_func
def _turn_z(A, s, c):
    """A Rz, Rz the rotation about z with sine ``s`` and cosine ``c``: mixes A's first two columns."""
    return ti.Matrix([[c * A[r, 0] + s * A[r, 1], c * A[r, 1] - s * A[r, 0], A[r, 2]]
                      for r in ti.static(range(3))])


@ti_func
def _joint_value(i, k, q: ti.template(), node_int: ti.template(), node_float: ti.template()):
    """Joint value of node ``k`` for sample ``i`` [rad or m]."""
    value = node_float[k, F_OFFSET]
    qidx = node_int[k, I_QIDX]
    if qidx >= 0:
        value += node_float[k, F_MULT] * q[i, qidx]
    return value


@ti_func
def sample_fk(i, q: ti.template(), node_int: ti.template(), node_float: ti.template(),
              ee_node: ti.template(), ee_tip: ti.template(), scratch: ti.template(),
              pose: ti.template(), jac: ti.template(), with_jac: ti.template()):
    """FK (and, with ``with_jac``, the geometric Jacobian) of sample ``i``.

    Reads ``q[i, :]``; writes ``pose[i, e, 0:7]`` (x, y, z, qw, qx, qy, qz) and
    ``jac[i, e, 0:6, :]`` (linear rows first, base frame). Shared by the FK and
    refinement kernels so both see one definition of the robot.
    """
    dt = ti.static(_real_type(q))[0]
    n_nodes = node_int.shape[0]
    n_ee = ee_node.shape[0]
    zero = q[i, 0] * 0
    one = zero + 1
    F = ti.Matrix([[one, zero, zero], [zero, one, zero], [zero, zero, one]])
    p = ti.Vector([zero, zero, zero])
    for e in range(n_ee):
        if ee_node[e] == -1:
            Rt, pt = _load_rt(ee_tip, e, 0)
            qt = matrix_to_quat(Rt)
            for r in ti.static(range(3)):
                pose[i, e, r] = pt[r]
            for r in ti.static(range(4)):
                pose[i, e, 3 + r] = qt[r]
    # The sine and cosine of the next node's angle are computed one node
    # ahead: they do not depend on the frame, so the CPU overlaps their long
    # dependency chain with this node's matrix products.
    value_next = _joint_value(i, 0, q, node_int, node_float)
    s_next, c_next = sincos(value_next, dt)
    for k in range(n_nodes):
        value, s, c = value_next, s_next, c_next
        if k + 1 < n_nodes:
            value_next = _joint_value(i, k + 1, q, node_int, node_float)
            s_next, c_next = sincos(value_next, dt)
        slot_in = node_int[k, I_SLOT_IN]
        if slot_in == SLOT_BASE:
            F = ti.Matrix([[one, zero, zero], [zero, one, zero], [zero, zero, one]])
            p = ti.Vector([zero, zero, zero])
        elif slot_in >= 0:
            F, p = _load_slot(scratch, i, slot_in)
        G, t = _load_rt(node_float, k, F_STEP_ROT)
        revolute = node_int[k, I_TYPE] == REVOLUTE
        p = p + F @ t
        # F G Rz(angle): the joint turns the axis frame about its z axis. The
        # same product in two orders: each measured faster for its dtype (the
        # compiler vectorizes them differently).
        if ti.static(dt == ti.f32):
            F = F @ G
            if revolute:
                F = _turn_z(F, s, c)
        else:
            if revolute:
                G = _turn_z(G, s, c)
            F = F @ G
        w = ti.Vector([F[0, 2], F[1, 2], F[2, 2]])
        if ti.static(with_jac):
            qidx = node_int[k, I_QIDX]
            if qidx >= 0:
                # A column's angular rows get sum(mult w) and its linear rows
                # sum(-mult w x p_joint) here; (angular x p_ee) is added once
                # the end effector is known, which also covers mimic joints.
                mult = node_float[k, F_MULT]
                ang = ti.select(revolute, mult, zero) * w
                lin = mult * ti.select(revolute, -w.cross(p), w)
                for e in range(n_ee):
                    mode = node_int[k, I_ANC + n_ee + e]
                    if mode == JAC_SET or mode == JAC_ZERO:
                        keep = ti.select(mode == JAC_SET, one, zero)
                        for r in ti.static(range(3)):
                            jac[i, e, r, qidx] = keep * lin[r]
                            jac[i, e, 3 + r, qidx] = keep * ang[r]
                    elif mode == JAC_ADD:
                        for r in ti.static(range(3)):
                            jac[i, e, r, qidx] += lin[r]
                            jac[i, e, 3 + r, qidx] += ang[r]
        if not revolute:
            p = p + w * value
        slot_out = node_int[k, I_SLOT_OUT]
        if slot_out >= 0:
            for r, cc in ti.static(ti.ndrange(3, 3)):
                scratch[i, slot_out, 3 * r + cc] = F[r, cc]
            for r in ti.static(range(3)):
                scratch[i, slot_out, 9 + r] = p[r]
        for e in range(n_ee):
            if ee_node[e] == k:
                # The link frame is F U^T, U the node's axis frame.
                R = F @ _load_mat(node_float, k, F_AXIS_FRAME).transpose()
                Rt, pt = _load_rt(ee_tip, e, 0)
                pe = p + R @ pt
                qe = matrix_to_quat(R @ Rt)
                for r in ti.static(range(3)):
                    pose[i, e, r] = pe[r]
                for r in ti.static(range(4)):
                    pose[i, e, 3 + r] = qe[r]
    if ti.static(with_jac):
        for e in range(n_ee):
            pe = ti.Vector([pose[i, e, 0], pose[i, e, 1], pose[i, e, 2]])
            for c in range(jac.shape[3]):
                ang = ti.Vector([jac[i, e, 3, c], jac[i, e, 4, c], jac[i, e, 5, c]])
                lin = ang.cross(pe)
                for r in ti.static(range(3)):
                    jac[i, e, r, c] += lin[r]


@ti_kernel
def _fk_kernel(q: ti.types.ndarray(ndim=2), node_int: ti.types.ndarray(ndim=2),
               node_float: ti.types.ndarray(ndim=2), ee_node: ti.types.ndarray(ndim=1),
               ee_tip: ti.types.ndarray(ndim=2), scratch: ti.types.ndarray(ndim=3),
               pose: ti.types.ndarray(ndim=3), jac: ti.types.ndarray(ndim=4),
               with_jac: ti.template(), serialize: ti.template()):
    ti.loop_config(serialize=serialize)
    for i in range(q.shape[0]):
        sample_fk(i, q, node_int, node_float, ee_node, ee_tip, scratch, pose, jac, with_jac)


def chain_arrays(chain: Chain, dtype, like=None) -> tuple:
    """The chain's arrays as kernel arguments in ``dtype`` (float32 or float64), where ``like`` lives
    (numpy arrays by default; see :func:`runtime.beside`)."""
    arrays = (chain.node_int, _as_dtype(chain.node_float, dtype), chain.ee_node, _as_dtype(chain.ee_tip, dtype))
    return tuple(launchable(beside(a, like)) for a in arrays)


def _as_dtype(arr: np.ndarray, dtype) -> np.ndarray:
    # The same array object for the same dtype, so that device copies are cached by it.
    return arr if arr.dtype == dtype else _converted(arr, np.dtype(dtype))


_conversions: dict = {}


def _converted(arr, dtype):
    key = (id(arr), dtype)
    hit = _conversions.get(key)
    if hit is None or hit[0] is not arr:
        if len(_conversions) > 256:
            _conversions.clear()
        hit = _conversions[key] = (arr, np.ascontiguousarray(arr, dtype=dtype))
    return hit[1]


def scratch_for(chain: Chain, n: int, dtype, like=None):
    """Per-sample frame slots for branching trees; a 1-element stand-in for chains (beside ``like``)."""
    if chain.n_slots == 0:
        return launchable(empty(like, (1, 1, 12), dtype))
    return launchable(empty(like, (n, chain.n_slots, 12), dtype))


def _output(given, shape: tuple, dtype, name: str) -> np.ndarray:
    """``given`` checked as a kernel output of ``shape`` and ``dtype``, or a fresh array."""
    if given is None:
        return np.empty(shape, dtype=dtype)
    if not isinstance(given, np.ndarray) or given.shape != shape or given.dtype != dtype:
        raise ValueError(f"out {name}: need a numpy array of shape {shape} and dtype {np.dtype(dtype)}, "
                         f"got {getattr(given, 'shape', type(given).__name__)} "
                         f"{getattr(given, 'dtype', '')}".rstrip())
    if not (given.flags.c_contiguous and given.flags.writeable):
        raise ValueError(f"out {name}: must be C-contiguous and writeable")
    return given


def forward(chain: Chain, q: np.ndarray, with_jacobian: bool = False, out: tuple | None = None):
    """Poses (and geometric Jacobians) of a batch of joint configurations.

    Args:
        chain: the compiled tree.
        q: (N, dof) joint values, float32 or float64 (radians, metres): a numpy
            array, or a torch tensor, whose results are tensors on its device.
        out: optional (numpy only) (poses, jacobians) arrays to write into (either may be
            None), shaped and typed as the return values. A loop over large
            batches should pass them: a fresh output over glibc's 32 MB mmap
            threshold costs a page fault per 4 KiB page on every call (the
            float64 Jacobian of 100k Panda configurations took 55-86 ms that
            way, 13.5 ms into reused arrays).
    Returns:
        poses (N, n_ee, 7) as x, y, z [m], qw, qx, qy, qz with qw >= 0, and
        jacobians (N, n_ee, 6, dof) in the base frame, linear rows first, or
        None without ``with_jacobian``. Both in the dtype of ``q``.
    """
    ensure_init()
    if is_tensor(q):
        return _forward_tensor(chain, q, with_jacobian)
    q = np.ascontiguousarray(q)
    if q.dtype not in (np.float32, np.float64):
        q = q.astype(np.float64)
    n = q.shape[0]
    if q.ndim != 2 or q.shape[1] != chain.dof:
        raise ValueError(f"q must have shape (N, {chain.dof}), got {q.shape}")
    out_pose, out_jac = out if out is not None else (None, None)
    pose = _output(out_pose, (n, chain.n_ee, 7), q.dtype, "poses")
    if with_jacobian:
        jac = _output(out_jac, (n, chain.n_ee, 6, chain.dof), q.dtype, "jacobians")
    else:
        jac = np.empty((1, 1, 6, 1), dtype=q.dtype)
    if n == 0:
        return pose, (jac if with_jacobian else None)
    _fk_kernel(q, *chain_arrays(chain, q.dtype), scratch_for(chain, n, q.dtype), pose, jac, with_jacobian, serial(n))
    return pose, (jac if with_jacobian else None)


class HeldForward:
    """:func:`forward`'s poses of ``n`` float64 configurations on arrays held between calls, the
    launch prepared once: for a loop of small batches, where filling a launch's context costs
    more than the kernel. Numpy on the CPU only.
    """

    def __init__(self, chain: Chain, n: int):
        ensure_init()
        self.q = np.zeros((int(n), chain.dof))
        self.pose = np.empty((int(n), chain.n_ee, 7))
        self._launch = _fk_kernel.bind(self.q, *chain_arrays(chain, np.float64), scratch_for(chain, n, np.float64),
                                       self.pose, np.empty((1, 1, 6, 1)), False, serial(n))

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """(n, n_ee, 7) poses of (n, dof) joints [rad, m]: a view of the held output, which the next call overwrites."""
        self.q[...] = q
        self._launch()
        return self.pose


def _forward_tensor(chain: Chain, q, with_jacobian: bool):
    """:func:`forward` of a torch tensor: outputs allocated beside it, on its device."""
    torch = torch_module()
    if q.dim() != 2 or q.shape[1] != chain.dof:
        raise ValueError(f"q must have shape (N, {chain.dof}), got {tuple(q.shape)}")
    if q.dtype not in (torch.float32, torch.float64):
        q = q.double()
    q = q.contiguous()
    dtype = np.float32 if q.dtype == torch.float32 else np.float64
    n = q.shape[0]
    pose = empty(q, (n, chain.n_ee, 7), dtype)
    jac = empty(q, (n, chain.n_ee, 6, chain.dof) if with_jacobian else (1, 1, 6, 1), dtype)
    if n:
        _fk_kernel(launchable(q), *chain_arrays(chain, dtype, q), scratch_for(chain, n, dtype, q),
                   launchable(pose), launchable(jac), with_jacobian, serial(n))
    return pose, (jac if with_jacobian else None)
