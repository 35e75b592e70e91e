"""Pose maths on cases with known answers, and conversions against each other."""

from __future__ import annotations

import numpy as np
import pytest

from tinode.pose import (axis_angle_quat, matrix_to_quat, pose_errors, pose_features, quat_mul,
                         quat_to_matrix, rotation_angle)

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


def _random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_ninety_degrees_reads_ninety():
    reached = IDENTITY.copy()
    reached[3:] = axis_angle_quat([0, 0, 1], np.pi / 2)
    assert pose_errors(IDENTITY, reached)[1] == pytest.approx(90.0, abs=1e-12)


def test_q_and_minus_q_are_the_same_pose(rng):
    q = _random_quats(rng, 100)
    assert np.abs(rotation_angle(q, -q)).max() < 1e-7
    a = np.concatenate([np.zeros((100, 3)), q], -1)
    b = np.concatenate([np.zeros((100, 3)), -q], -1)
    np.testing.assert_allclose(pose_features(a[:, None]), pose_features(b[:, None]), atol=1e-15)


def test_three_four_zero_millimetres_reads_five():
    reached = IDENTITY.copy()
    reached[:3] = [0.003, 0.004, 0.0]
    assert pose_errors(IDENTITY, reached)[0] == pytest.approx(5.0, abs=1e-12)


@pytest.mark.parametrize("angle_deg", [179.0, 179.999, 180.0])
def test_near_half_turn_reads_correctly(angle_deg):
    axis = np.array([1.0, 2.0, -0.5])
    reached = IDENTITY.copy()
    reached[3:] = axis_angle_quat(axis, np.radians(angle_deg))
    assert pose_errors(IDENTITY, reached)[1] == pytest.approx(angle_deg, abs=1e-9)


def test_tiny_angles_keep_their_digits():
    q = axis_angle_quat([0, 1, 0], 1e-9)
    assert rotation_angle(np.array([1.0, 0, 0, 0]), q) == pytest.approx(1e-9, rel=1e-6)


def test_angle_is_relative(rng):
    a, b = _random_quats(rng, 50), _random_quats(rng, 50)
    c = _random_quats(rng, 50)
    # Left-multiplying both by the same rotation leaves the relative angle alone.
    np.testing.assert_allclose(rotation_angle(a, b), rotation_angle(quat_mul(c, a), quat_mul(c, b)),
                               atol=1e-9)


def test_matrix_quaternion_roundtrip(rng):
    q = _random_quats(rng, 1000)
    back = matrix_to_quat(quat_to_matrix(q))
    assert np.abs(rotation_angle(q, back)).max() < 1e-7
    assert (back[:, 0] >= 0).all()
    # Half turns exercise every pivot branch.
    for axis in np.eye(3):
        h = axis_angle_quat(axis, np.pi)
        assert rotation_angle(h, matrix_to_quat(quat_to_matrix(h))) < 1e-7


def test_matrix_is_orthonormal_and_matches_axis_angle():
    R = quat_to_matrix(axis_angle_quat([0, 0, 1], np.pi / 2))
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)


def test_features_layout():
    pose = np.array([[[0.1, 0.2, 0.3, *axis_angle_quat([0, 0, 1], np.pi / 2)]],
                     [[1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0]]])
    f = pose_features(pose)
    assert f.shape == (2, 9)
    np.testing.assert_allclose(f[0], [0.1, 0.2, 0.3, 0, 1, 0, -1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(f[1], [1, 2, 3, 1, 0, 0, 0, 1, 0], atol=1e-15)
