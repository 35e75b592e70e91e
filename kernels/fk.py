"""Batched forward kinematics and geometric Jacobians over a flat kinematic tree.

The tree is a list of *nodes*, one per movable joint, in topological order
(parents first). Fixed joints are folded into the next node's origin or into an
end effector's tip transform by the caller, so the kernel only ever moves
through joints that move. A node's frame is the frame of its joint's child link.

A sample keeps one running frame in registers while the tree is a chain; only
nodes whose children do not follow them directly store their frame in a small
per-sample scratch slot, so a serial arm touches no scratch memory at all.

Array layouts (``dof`` active joints, ``n_ee`` end effectors):

- ``node_int`` (n_nodes, 4 + n_ee) int32: joint type (1 revolute, 2 prismatic),
  active index of the joint value (-1: none, the node is held at ``offset``),
  slot to read the parent frame from (-1: the previous node's frame, -2: the
  base frame), slot to store this frame in (-1: none), then one 0/1 column per
  end effector telling whether the node lies on its path.
- ``node_float`` (n_nodes, 17): joint axis in the node frame (3), origin
  rotation relative to the parent frame row-major (9) and translation (3),
  multiplier and offset: the joint value is ``mult * q[qidx] + offset`` (mimic
  joints reuse their leader's index).
- ``ee_node`` (n_ee,) int32: the node an end effector hangs from (-1: the base).
- ``ee_tip`` (n_ee, 12): tip rotation row-major (9) and translation (3).
"""


from typing import NamedTuple

import numpy as np
import taichi as ti

from .runtime import ensure_init

REVOLUTE = 1
PRISMATIC = 2

# Column indices of node_int.
I_TYPE, I_QIDX, I_SLOT_IN, I_SLOT_OUT, I_ANC = 0, 1, 2, 3, 4
# Column offsets of node_float.
F_AXIS, F_ROT, F_POS, F_MULT, F_OFFSET = 0, 3, 12, 15, 16
NODE_FLOAT_COLS = 17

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


@ti.func
def axis_rotation(axis, angle):
    """Rotation matrix of ``angle`` about the unit vector ``axis`` (Rodrigues)."""
    c = ti.cos(angle)
    s = ti.sin(angle)
    t = 1 - c
    x, y, z = axis[0], axis[1], axis[2]
    return ti.Matrix([
        [c + x * x * t, x * y * t - z * s, x * z * t + y * s],
        [y * x * t + z * s, c + y * y * t, y * z * t - x * s],
        [z * x * t - y * s, z * y * t + x * s, c + z * z * t],
    ])


@ti.func
def matrix_to_quat(R):
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    q = ti.Vector([tr * 0, tr * 0, tr * 0, tr * 0])
    if tr > 0:
        s = ti.sqrt(tr + 1) * 2
        q = ti.Vector([s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = ti.sqrt(1 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = ti.Vector([(R[2, 1] - R[1, 2]) / s, s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = ti.sqrt(1 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = ti.Vector([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s])
    else:
        s = ti.sqrt(1 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = ti.Vector([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4])
    if q[0] < 0:
        q = -q
    return q / q.norm()


@ti.func
def _load_rt(arr: ti.template(), row, col):
    """Rotation (row-major 9) and translation (3) stored from column ``col`` of ``arr[row]``."""
    R = ti.Matrix([
        [arr[row, col + 0], arr[row, col + 1], arr[row, col + 2]],
        [arr[row, col + 3], arr[row, col + 4], arr[row, col + 5]],
        [arr[row, col + 6], arr[row, col + 7], arr[row, col + 8]],
    ])
    p = ti.Vector([arr[row, col + 9], arr[row, col + 10], arr[row, col + 11]])
    return R, p


@ti.func
def _load_slot(scratch: ti.template(), i, slot):
    R = ti.Matrix([
        [scratch[i, slot, 0], scratch[i, slot, 1], scratch[i, slot, 2]],
        [scratch[i, slot, 3], scratch[i, slot, 4], scratch[i, slot, 5]],
        [scratch[i, slot, 6], scratch[i, slot, 7], scratch[i, slot, 8]],
    ])
    p = ti.Vector([scratch[i, slot, 9], scratch[i, slot, 10], scratch[i, slot, 11]])
    return R, p


@ti.func
def sample_fk(i, q: ti.template(), node_int: ti.template(), node_float: ti.template(),
              ee_node: ti.template(), ee_tip: ti.template(), scratch: ti.template(),
              pose: ti.template(), jac: ti.template(), with_jac: ti.template()):
    """FK (and, with ``with_jac``, the geometric Jacobian) of sample ``i``.

    Reads ``q[i, :]``; writes ``pose[i, e, 0:7]`` (x, y, z, qw, qx, qy, qz) and
    ``jac[i, e, 0:6, :]`` (linear rows first, base frame). Shared by the FK and
    refinement kernels so both see one definition of the robot.
    """
    n_nodes = node_int.shape[0]
    n_ee = ee_node.shape[0]
    zero = q[i, 0] * 0
    one = zero + 1
    R = ti.Matrix([[one, zero, zero], [zero, one, zero], [zero, zero, one]])
    p = ti.Vector([zero, zero, zero])
    if ti.static(with_jac):
        # Nested ranges, not ti.ndrange: a serial ndrange splits its flat index
        # with integer divisions, which doubled the cost of the Jacobian.
        for e in range(n_ee):
            for r in range(6):
                for c in range(jac.shape[3]):
                    jac[i, e, r, c] = zero
    for e in range(n_ee):
        if ee_node[e] == -1:
            Rt, pt = _load_rt(ee_tip, e, 0)
            qt = matrix_to_quat(Rt)
            for r in ti.static(range(3)):
                pose[i, e, r] = pt[r]
            for r in ti.static(range(4)):
                pose[i, e, 3 + r] = qt[r]
    for k in range(n_nodes):
        slot_in = node_int[k, I_SLOT_IN]
        if slot_in == SLOT_BASE:
            R = ti.Matrix([[one, zero, zero], [zero, one, zero], [zero, zero, one]])
            p = ti.Vector([zero, zero, zero])
        elif slot_in >= 0:
            R, p = _load_slot(scratch, i, slot_in)
        Ro, po = _load_rt(node_float, k, F_ROT)
        p = p + R @ po
        R = R @ Ro
        axis = ti.Vector([node_float[k, F_AXIS], node_float[k, F_AXIS + 1], node_float[k, F_AXIS + 2]])
        qidx = node_int[k, I_QIDX]
        mult = node_float[k, F_MULT]
        value = node_float[k, F_OFFSET]
        if qidx >= 0:
            value += mult * q[i, qidx]
        w = R @ axis
        if ti.static(with_jac):
            if qidx >= 0:
                # Angular columns collect sum(mult * w); linear columns collect
                # -sum(mult * w x p_joint) now and get (angular x p_ee) added
                # once the end effector is known, which also sums mimic joints.
                wp = w.cross(p)
                for e in range(n_ee):
                    if node_int[k, I_ANC + e] != 0:
                        for r in ti.static(range(3)):
                            if node_int[k, I_TYPE] == REVOLUTE:
                                jac[i, e, 3 + r, qidx] += mult * w[r]
                                jac[i, e, r, qidx] -= mult * wp[r]
                            else:
                                jac[i, e, r, qidx] += mult * w[r]
        if node_int[k, I_TYPE] == REVOLUTE:
            R = R @ axis_rotation(axis, value)
        else:
            p = p + w * value
        slot_out = node_int[k, I_SLOT_OUT]
        if slot_out >= 0:
            for r, c in ti.static(ti.ndrange(3, 3)):
                scratch[i, slot_out, 3 * r + c] = R[r, c]
            for r in ti.static(range(3)):
                scratch[i, slot_out, 9 + r] = p[r]
        for e in range(n_ee):
            if ee_node[e] == k:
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


@ti.kernel
def _fk_kernel(q: ti.types.ndarray(ndim=2), node_int: ti.types.ndarray(ndim=2),
               node_float: ti.types.ndarray(ndim=2), ee_node: ti.types.ndarray(ndim=1),
               ee_tip: ti.types.ndarray(ndim=2), scratch: ti.types.ndarray(ndim=3),
               pose: ti.types.ndarray(ndim=3), jac: ti.types.ndarray(ndim=4),
               with_jac: ti.template()):
    for i in range(q.shape[0]):
        sample_fk(i, q, node_int, node_float, ee_node, ee_tip, scratch, pose, jac, with_jac)


def chain_arrays(chain: Chain, dtype) -> tuple:
    """The chain's arrays as kernel arguments in ``dtype`` (float32 or float64)."""
    return (chain.node_int, np.ascontiguousarray(chain.node_float, dtype=dtype),
            chain.ee_node, np.ascontiguousarray(chain.ee_tip, dtype=dtype))


def scratch_for(chain: Chain, n: int, dtype) -> np.ndarray:
    """Per-sample frame slots for branching trees; a 1-element stand-in for chains."""
    if chain.n_slots == 0:
        return np.zeros((1, 1, 12), dtype=dtype)
    return np.empty((n, chain.n_slots, 12), dtype=dtype)


def forward(chain: Chain, q: np.ndarray, with_jacobian: bool = False):
    """Poses (and geometric Jacobians) of a batch of joint configurations.

    Args:
        chain: the compiled tree.
        q: (N, dof) joint values, float32 or float64 (radians, metres).
    Returns:
        poses (N, n_ee, 7) as x, y, z [m], qw, qx, qy, qz with qw >= 0, and
        jacobians (N, n_ee, 6, dof) in the base frame, linear rows first, or
        None without ``with_jacobian``. Both in the dtype of ``q``.
    """
    ensure_init()
    q = np.ascontiguousarray(q)
    if q.dtype not in (np.float32, np.float64):
        q = q.astype(np.float64)
    n = q.shape[0]
    if q.ndim != 2 or q.shape[1] != chain.dof:
        raise ValueError(f"q must have shape (N, {chain.dof}), got {q.shape}")
    pose = np.empty((n, chain.n_ee, 7), dtype=q.dtype)
    jac = np.empty((n, chain.n_ee, 6, chain.dof) if with_jacobian else (1, 1, 6, 1), dtype=q.dtype)
    if n == 0:
        return pose, (jac if with_jacobian else None)
    _fk_kernel(q, *chain_arrays(chain, q.dtype), scratch_for(chain, n, q.dtype), pose, jac, with_jacobian)
    return pose, (jac if with_jacobian else None)
