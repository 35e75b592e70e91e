"""Independent references for tests: yourdfpy's own FK (the benchmarks' one), finite-difference Jacobians."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench import common
from tinode.pose import matrix_to_quat, pose_errors, quat_to_matrix


def yourdfpy_fk(urdf_path, joint_names, ee_links, base, q: np.ndarray) -> np.ndarray:
    """(N, n_ee, 4, 4) transforms of ``ee_links`` in ``base`` from yourdfpy, joints not named held at 0."""
    urdf = common.load_yourdfpy(Path(urdf_path).read_text())
    return np.stack([common.yourdfpy_transforms(urdf, joint_names, q, link, base) for link in ee_links], axis=1)


def independent_errors(urdf_path, robot, joints: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position [mm] and rotation [deg] errors, by yourdfpy's FK of ``urdf_path``, of (k, n, dof) joints
    against (k, 7) targets of a robot with one end effector."""
    k, n, dof = joints.shape
    T = yourdfpy_fk(urdf_path, robot.joint_names, robot.ee_links, robot.base, joints.reshape(k * n, dof))[:, 0]
    reached = np.concatenate([T[:, :3, 3], matrix_to_quat(T[:, :3, :3])], -1).reshape(k, n, 7)
    return pose_errors(np.repeat(targets[:, None], n, 1), reached)


def pose_matrices(poses: np.ndarray) -> np.ndarray:
    """(..., 7) poses to (..., 4, 4) homogeneous transforms."""
    T = np.zeros(poses.shape[:-1] + (4, 4))
    T[..., :3, :3] = quat_to_matrix(poses[..., 3:7])
    T[..., :3, 3] = poses[..., :3]
    T[..., 3, 3] = 1.0
    return T


def finite_difference_jacobian(robot, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """(N, n_ee, 6, dof) central differences of FK: linear rows, then the angular velocity."""
    R0 = quat_to_matrix(robot.fk(q)[..., 3:])
    J = np.empty((len(q), robot.n_ee, 6, robot.dof))
    for j in range(robot.dof):
        dq = np.zeros(robot.dof)
        dq[j] = h
        plus, minus = robot.fk(q + dq), robot.fk(q - dq)
        J[..., :3, j] = (plus[..., :3] - minus[..., :3]) / (2 * h)
        dR = (quat_to_matrix(plus[..., 3:]) - quat_to_matrix(minus[..., 3:])) / (2 * h)
        W = dR @ np.swapaxes(R0, -1, -2)  # skew matrix of the angular velocity
        J[..., 3:, j] = np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], axis=-1)
    return J
