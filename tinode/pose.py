"""Pose maths: quaternions (w, x, y, z), matrices, features, errors.

The functions the solver's round loop uses (:func:`normalize_quat`,
:func:`quat_to_matrix`, :func:`pose_features`) take numpy arrays or torch
tensors and answer in kind (:mod:`tinode.arrays`); the rest are numpy.

Every function is batched over leading dimensions. A pose is
``x, y, z, qw, qx, qy, qz`` (metres, unit quaternion); q and -q are the same
rotation and nothing here depends on the sign.
"""

from __future__ import annotations

import numpy as np

from .arrays import beside, cast, float64, namespace
from .errors import TinodeError

FEATURES_PER_EE = 9


def normalize_quat(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions scaled to unit length."""
    q = float64(q)
    return q / namespace(q).sqrt((q * q).sum(-1))[..., None]


def quat_conj(q: np.ndarray) -> np.ndarray:
    """(..., 4) conjugates (the inverse of a unit quaternion)."""
    return np.asarray(q) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of (..., 4) quaternions."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b), -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def _quadratic_form() -> np.ndarray:
    # R of a unit quaternion is quadratic in it: R_ij = sum_ab M[ab, ij] q_a q_b, e.g.
    # R_00 = w² + x² - y² - z², R_01 = 2 (xy - wz). One outer product and one
    # product then replace some thirty elementwise operations (each a launch for a tensor).
    M = np.zeros((4, 4, 3, 3))
    w, x, y, z = range(4)
    for (i, j), terms in {
        (0, 0): ((w, w, 1), (x, x, 1), (y, y, -1), (z, z, -1)),
        (1, 1): ((w, w, 1), (x, x, -1), (y, y, 1), (z, z, -1)),
        (2, 2): ((w, w, 1), (x, x, -1), (y, y, -1), (z, z, 1)),
        (0, 1): ((x, y, 2), (w, z, -2)), (1, 0): ((x, y, 2), (w, z, 2)),
        (0, 2): ((x, z, 2), (w, y, 2)), (2, 0): ((x, z, 2), (w, y, -2)),
        (1, 2): ((y, z, 2), (w, x, -2)), (2, 1): ((y, z, 2), (w, x, 2)),
    }.items():
        for a, b, c in terms:
            M[a, b, i, j] = c
    return M.reshape(16, 9)


_QUAT_TO_R = _quadratic_form()


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (any length, normalized here) to (..., 3, 3) rotation matrices."""
    q = normalize_quat(q)
    outer = (q[..., :, None] * q[..., None, :]).reshape(*q.shape[:-1], 16)
    return (outer @ beside(_QUAT_TO_R, q)).reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices to (..., 4) unit quaternions with w >= 0.

    Each matrix uses the largest of the four candidate pivots, which keeps the
    division well away from zero for every rotation, 180 degrees included.
    """
    R = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    pivots = np.stack([m00 + m11 + m22, m00 - m11 - m22, m11 - m00 - m22, m22 - m00 - m11], -1)
    k = np.argmax(pivots, axis=-1)
    s = 2.0 * np.sqrt(np.maximum(1.0 + np.take_along_axis(pivots, k[..., None], -1)[..., 0], 1e-300))
    d21, d02, d10 = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    s01, s02, s12 = R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1]
    candidates = np.stack([
        np.stack([s / 4, d21 / s, d02 / s, d10 / s], -1),
        np.stack([d21 / s, s / 4, s01 / s, s02 / s], -1),
        np.stack([d02 / s, s01 / s, s / 4, s12 / s], -1),
        np.stack([d10 / s, s02 / s, s12 / s, s / 4], -1),
    ], -2)
    q = np.take_along_axis(candidates, k[..., None, None], -2)[..., 0, :]
    q = np.where(q[..., :1] < 0, -q, q)
    return normalize_quat(q)


def rotation_angle(q_target: np.ndarray, q_reached: np.ndarray) -> np.ndarray:
    """Full geodesic angle [rad] between (..., 4) rotations: 2·atan2(‖v‖, |w|) of q_t⁻¹ ⊗ q_r.

    atan2 of both parts stays accurate near 0 and near 180 degrees, where
    acos of a clipped dot product loses half the digits.
    """
    e = quat_mul(quat_conj(normalize_quat(q_target)), normalize_quat(q_reached))
    return 2.0 * np.arctan2(np.linalg.norm(e[..., 1:], axis=-1), np.abs(e[..., 0]))


def pose_errors(target: np.ndarray, reached: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error [mm] and rotation error [deg] of (..., 7) poses."""
    target = np.asarray(target, dtype=np.float64)
    reached = np.asarray(reached, dtype=np.float64)
    pos_mm = 1000.0 * np.linalg.norm(target[..., :3] - reached[..., :3], axis=-1)
    rot_deg = np.degrees(rotation_angle(target[..., 3:7], reached[..., 3:7]))
    return pos_mm, rot_deg


def pose_deviation(target: np.ndarray, reached: np.ndarray) -> np.ndarray:
    """(..., 6) deviation of reached from target (..., 7) poses, seen from the target's frame.

    ``R_t^T (p_t - p)`` [m], then the rotation vector of ``R^T R_t`` [rad]
    (the rotation still to go, about the target's axes); what TRAC-IK's bounds apply to.
    """
    target = np.asarray(target, dtype=np.float64)
    reached = np.asarray(reached, dtype=np.float64)
    R_t = quat_to_matrix(normalize_quat(target[..., 3:7]))
    d = (np.swapaxes(R_t, -1, -2) @ (target[..., :3] - reached[..., :3])[..., None])[..., 0]
    e = quat_mul(quat_conj(normalize_quat(reached[..., 3:7])), normalize_quat(target[..., 3:7]))
    e = np.where(e[..., :1] < 0, -e, e)
    vn = np.linalg.norm(e[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(vn, e[..., :1])
    rotvec = e[..., 1:] * np.divide(angle, vn, out=np.zeros_like(vn), where=vn > 0)
    return np.concatenate([d, rotvec], axis=-1)


def bounded_errors(target: np.ndarray, reached: np.ndarray, bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position [mm] and rotation [deg] errors beyond per-axis bounds, of (..., 7) poses.

    Each component of :func:`pose_deviation` counts by how far it lies beyond
    its bound in ``bounds`` (..., 6) [m, rad], broadcast against the poses'
    leading dimensions; the errors are the norms of the position and rotation
    parts of what is left. Zero bounds give :func:`pose_errors`.
    """
    dev = pose_deviation(target, reached)
    beyond = np.maximum(np.abs(dev) - np.asarray(bounds, dtype=np.float64), 0.0)
    return 1000.0 * np.linalg.norm(beyond[..., :3], axis=-1), np.degrees(np.linalg.norm(beyond[..., 3:], axis=-1))


def pose_features(poses: np.ndarray) -> np.ndarray:
    """The network's condition: (..., n_ee, 7) poses to (..., 9 * n_ee) features.

    Per end effector: position, then the first two columns of the rotation
    matrix; unique for every rotation, continuous, and blind to the quaternion
    sign. Returned in the dtype of ``poses`` when it is floating.
    """
    xp = namespace(poses)
    if xp is np:
        poses = np.asarray(poses)
        poses = poses if np.issubdtype(poses.dtype, np.floating) else poses.astype(np.float64)
    R = quat_to_matrix(poses[..., 3:7])
    feats = xp.concatenate([float64(poses[..., :3]), R[..., :, 0], R[..., :, 1]], -1)
    return cast(feats.reshape(*poses.shape[:-2], FEATURES_PER_EE * poses.shape[-2]), poses)


def axis_angle_quat(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternions of rotations by ``angle`` [rad] about (..., 3) ``axis`` (normalized here)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def as_targets(targets, n_ee: int) -> np.ndarray:
    """(k, 7 * n_ee) or (7 * n_ee,) or (k, n_ee, 7) poses -> (k, n_ee, 7) float64, unit quaternions.

    Raises:
        TinodeError: a shape that does not fit ``n_ee`` end effectors, a non-finite value,
            or a zero quaternion.
    """
    arr = np.asarray(targets, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim == 2 and arr.shape[1] == 7 * n_ee:
        arr = arr.reshape(len(arr), n_ee, 7)
    if arr.ndim != 3 or arr.shape[1:] != (n_ee, 7):
        raise TinodeError(f"targets must have shape (k, {7 * n_ee}) for {n_ee} end effector(s), "
                          f"got {np.shape(targets)}")
    if not np.isfinite(arr).all():
        row = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise TinodeError(f"target {row} has a non-finite value")
    norms = np.linalg.norm(arr[..., 3:], axis=-1, keepdims=True)
    if (norms < 1e-9).any():
        row = int(np.argwhere(norms[..., 0] < 1e-9)[0, 0])
        raise TinodeError(f"target {row} has a zero quaternion")
    arr = arr.copy()
    arr[..., 3:] /= norms
    return arr
