"""FK and Jacobians against independent references: yourdfpy, finite differences, known values."""

from __future__ import annotations

import numpy as np
import pytest

import tinode
from conftest import REPO, upstream
from reference import finite_difference_jacobian, pose_matrices, yourdfpy_fk

BUILTIN = REPO / "robots"


def _check_against_yourdfpy(robot, urdf_path, rng, n=1000):
    q = robot.uniform(n, rng)
    ours = pose_matrices(robot.fk(q))
    ref = yourdfpy_fk(urdf_path, robot.joint_names, robot.ee_links, robot.base, q)
    assert np.abs(ours[..., :3, 3] - ref[..., :3, 3]).max() < 1e-6
    # Rotation error as an angle, which is what "1e-6 rad" means.
    rel = np.swapaxes(ours[..., :3, :3], -1, -2) @ ref[..., :3, :3]
    angle = np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1))
    assert angle.max() < 1e-6


@pytest.mark.parametrize("name", ["panda", "tocabi", "planar3"])
def test_builtin_fk_matches_yourdfpy(name, rng):
    robot = tinode.load_robot(name)
    _check_against_yourdfpy(robot, BUILTIN / f"{name}.urdf", rng)


def test_upstream_panda_matches_yourdfpy(rng):
    path = upstream("panda_arm.urdf")
    _check_against_yourdfpy(tinode.load_robot(path, ee="panda_hand"), path, rng)


def test_upstream_tocabi_matches_yourdfpy(rng):
    path = upstream("dyros_tocabi.urdf")
    robot = tinode.load_robot(path, ee=["L_Wrist2_Link", "R_Wrist2_Link"], base="Pelvis_Link")
    assert robot.dof == 19
    _check_against_yourdfpy(robot, path, rng)


def test_panda_zero_pose_known_value():
    pose = tinode.load_robot("panda").fk(np.zeros(7))
    np.testing.assert_allclose(pose[0, :3], [0.088, 0.0, 0.926], atol=1e-12)


def test_tocabi_t_pose_known_value():
    pose = tinode.load_robot("tocabi").fk(np.zeros(19))
    np.testing.assert_allclose(pose[:, :3], [[0.133, 0.9537, 0.4904], [0.133, -0.9537, 0.4904]], atol=1e-9)


def test_builtin_panda_equals_upstream(rng):
    ours = tinode.load_robot("panda")
    theirs = tinode.load_robot(upstream("panda_arm.urdf"), ee="panda_hand")
    assert ours.joint_names == theirs.joint_names
    np.testing.assert_array_equal(ours.lower, theirs.lower)
    np.testing.assert_array_equal(ours.upper, theirs.upper)
    q = ours.uniform(1000, rng)
    np.testing.assert_allclose(pose_matrices(ours.fk(q)), pose_matrices(theirs.fk(q)), atol=1e-9)


def test_builtin_tocabi_equals_upstream(rng):
    ours = tinode.load_robot("tocabi")
    theirs = tinode.load_robot(upstream("dyros_tocabi.urdf"), ee=["L_Wrist2_Link", "R_Wrist2_Link"],
                               base="Pelvis_Link")
    assert ours.joint_names == theirs.joint_names and ours.dof == 19
    np.testing.assert_array_equal(ours.lower, theirs.lower)
    np.testing.assert_array_equal(ours.upper, theirs.upper)
    q = ours.uniform(1000, rng)
    np.testing.assert_allclose(pose_matrices(ours.fk(q)), pose_matrices(theirs.fk(q)), atol=1e-9)


@pytest.mark.parametrize("name,ee", [("panda", None), ("tocabi", None), ("tocabi", ["R_Wrist2_Link"]),
                                     ("planar3", None)])
def test_jacobian_matches_finite_differences(name, ee, rng):
    robot = tinode.load_robot(name, ee=ee)
    q = robot.uniform(200, rng)
    J = robot.jacobian(q)
    assert J.shape == (200, robot.n_ee, 6, robot.dof)
    np.testing.assert_allclose(J, finite_difference_jacobian(robot, q), atol=1e-6)


@pytest.mark.parametrize("name", ["panda", "tocabi"])
def test_float64_fk_and_jacobian_at_rounding_level(name, rng):
    """float64 stays float64-accurate: the refinement converges to 0.1 mm on these numbers."""
    import torch
    from bench.refine_reference import fk_jacobian

    robot = tinode.load_robot(name)
    q = robot.uniform(200, rng)
    poses, J = robot.fk_jacobian(q)
    ref = yourdfpy_fk(BUILTIN / f"{name}.urdf", robot.joint_names, robot.ee_links, robot.base, q)
    np.testing.assert_allclose(pose_matrices(poses), ref, rtol=0, atol=1e-12)
    _, _, J_ref = fk_jacobian(robot.chain, torch.as_tensor(q))
    np.testing.assert_allclose(J, J_ref.numpy(), rtol=0, atol=1e-12)


def test_float32_matches_float64(rng):
    robot = tinode.load_robot("tocabi")
    q = robot.uniform(500, rng)
    p64, J64 = robot.fk_jacobian(q)
    p32, J32 = robot.fk_jacobian(q.astype(np.float32))
    assert p32.dtype == np.float32 and J32.dtype == np.float32
    assert np.abs(p32[..., :3] - p64[..., :3]).max() < 2e-6
    assert np.abs(J32 - J64).max() < 2e-5


def test_single_configuration_shape():
    robot = tinode.load_robot("tocabi")
    assert robot.fk(np.zeros(19)).shape == (2, 7)
    assert robot.jacobian(np.zeros(19)).shape == (2, 6, 19)


def test_out_arrays_are_written_and_returned(rng):
    robot = tinode.load_robot("tocabi")
    q = robot.uniform(300, rng)
    pose, jac = np.full((300, 2, 7), np.nan), np.full((300, 2, 6, 19), np.nan)
    got = robot.fk_jacobian(q, out=(pose, jac))
    assert got[0] is pose and got[1] is jac
    want = robot.fk_jacobian(q)
    np.testing.assert_array_equal(pose, want[0])
    np.testing.assert_array_equal(jac, want[1])
    one = np.full((2, 7), np.nan, dtype=np.float32)
    robot.fk(q[7].astype(np.float32), out=one)
    np.testing.assert_array_equal(one, robot.fk(q[7].astype(np.float32)))


@pytest.mark.parametrize("bad, message", [
    (np.empty((300, 2, 7), dtype=np.float32), r"shape \(300, 2, 7\) and dtype float64, got \(300, 2, 7\) float32"),
    (np.empty((299, 2, 7)), r"got \(299, 2, 7\) float64"),
    (np.empty((300, 2, 14))[..., ::2], "C-contiguous"),
    ([[0.0] * 7] * 600, "got list"),
])
def test_bad_out_array_is_refused(bad, message, rng):
    robot = tinode.load_robot("tocabi")
    with pytest.raises(ValueError, match=message):
        robot.fk(robot.uniform(300, rng), out=bad)


def test_held_and_serial_launches_give_the_same_poses(rng):
    """HeldForward on its held arrays and a serial launch (a small batch) give forward's poses of a
    large, parallel batch, to rounding; the held output is overwritten by the next call."""
    from tinode.kernels import fk as kfk
    from tinode.kernels import runtime

    robot = tinode.load_robot("tocabi")
    q = robot.uniform(runtime.SERIAL_BELOW + 40, rng)
    parallel = kfk.forward(robot.chain, q)[0]
    few = kfk.forward(robot.chain, q[:5])[0]                      # serial
    np.testing.assert_allclose(few, parallel[:5], atol=1e-12)
    held = kfk.HeldForward(robot.chain, 5)
    first = held(q[:5]).copy()
    np.testing.assert_allclose(first, parallel[:5], atol=1e-12)
    np.testing.assert_allclose(held(q[5:10]), parallel[5:10], atol=1e-12)

