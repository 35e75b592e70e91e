"""Robot loading: joint selection, joint types, odd-but-valid URDFs, and clear errors."""

from __future__ import annotations

import numpy as np
import pytest

import tinode
from conftest import upstream
from reference import finite_difference_jacobian, pose_matrices, yourdfpy_fk

# A tree with every supported joint type: continuous, prismatic, a mimic pair,
# a fixed tip, a side branch, and links declared after the joints that use them.
ODD_URDF = """<?xml version="1.0"?>
<robot name="odd">
  <joint name="slide" type="prismatic">
    <parent link="base"/><child link="carriage"/>
    <origin xyz="0.1 0 0.2" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.3" upper="0.4" effort="1" velocity="1"/>
  </joint>
  <joint name="spin" type="continuous">
    <parent link="carriage"/><child link="arm"/>
    <origin xyz="0 0.05 0" rpy="0.3 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="arm"/><child link="forearm"/>
    <origin xyz="0.3 0 0" rpy="0 0.2 0"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/>
  </joint>
  <joint name="follower" type="revolute">
    <parent link="forearm"/><child link="hand"/>
    <origin xyz="0.25 0 0" rpy="0 0 0.1"/><axis xyz="1 0 0"/>
    <limit lower="-4" upper="4" effort="1" velocity="1"/>
    <mimic joint="elbow" multiplier="-0.5" offset="0.2"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="hand"/><child link="tip"/>
    <origin xyz="0.05 0.01 0" rpy="0 0 3.1415"/>
  </joint>
  <joint name="camera_joint" type="revolute">
    <parent link="carriage"/><child link="camera"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <link name="base"/><link name="carriage"/><link name="arm"/><link name="forearm"/>
  <link name="hand"/><link name="tip"/><link name="camera"/>
</robot>
"""


@pytest.fixture
def odd_urdf(tmp_path):
    path = tmp_path / "odd.urdf"
    path.write_bytes(ODD_URDF.replace("\n", "\r\n").encode())  # CRLF on purpose
    return path


def test_joint_selection_and_types(odd_urdf):
    robot = tinode.load_robot(odd_urdf, ee="tip")
    # The mimic follower is driven by its leader; the camera branch is not on the path.
    assert robot.joint_names == ("slide", "spin", "elbow")
    assert robot.joint_types == ("prismatic", "revolute", "revolute")
    np.testing.assert_allclose(robot.lower, [-0.3, -np.pi, -2])
    np.testing.assert_allclose(robot.upper, [0.4, np.pi, 2])


def test_all_joint_types_match_yourdfpy(odd_urdf, rng):
    robot = tinode.load_robot(odd_urdf, ee=["tip", "camera"])
    assert robot.joint_names == ("slide", "spin", "elbow", "camera_joint")
    q = robot.uniform(300, rng)
    # yourdfpy applies mimic joints itself from the actuated (leader) values.
    ref = yourdfpy_fk(odd_urdf, robot.joint_names, robot.ee_links, robot.base, q)
    np.testing.assert_allclose(pose_matrices(robot.fk(q)), ref, atol=1e-9)
    np.testing.assert_allclose(robot.jacobian(q), finite_difference_jacobian(robot, q), atol=1e-6)


def test_axis_is_normalized_as_ros_does(tmp_path, rng):
    # URDF asks for unit axes; ROS (urdfdom/KDL) normalizes what it reads, and so does tinode.
    path = tmp_path / "scaled.urdf"
    path.write_text(ODD_URDF.replace('<axis xyz="0 1 0"/>', '<axis xyz="0 3 0"/>'))
    unit = tmp_path / "unit.urdf"
    unit.write_text(ODD_URDF)
    q = tinode.load_robot(unit, ee="tip").uniform(20, rng)
    np.testing.assert_allclose(tinode.load_robot(path, ee="tip").fk(q), tinode.load_robot(unit, ee="tip").fk(q))


def test_base_below_root(odd_urdf, rng):
    robot = tinode.load_robot(odd_urdf, ee="tip", base="arm")
    assert robot.joint_names == ("elbow",)
    q = robot.uniform(50, rng)
    ref = yourdfpy_fk(odd_urdf, robot.joint_names, robot.ee_links, "arm", q)
    np.testing.assert_allclose(pose_matrices(robot.fk(q)), ref, atol=1e-9)


def test_links_before_joints_and_crlf_load_as_written():
    panda = tinode.load_robot(upstream("panda_arm.urdf"), ee="panda_hand")
    assert panda.dof == 7
    tocabi_text = upstream("dyros_tocabi.urdf").read_bytes()
    assert b"\r\n" in tocabi_text and b"3.1415 " in tocabi_text
    tocabi = tinode.load_robot(upstream("dyros_tocabi.urdf"), ee="L_Wrist2_Link", base="Pelvis_Link")
    assert tocabi.dof == 11


def test_default_ee_is_the_single_leaf():
    assert tinode.load_robot("planar3").ee_links == ("tool",)


def test_several_leaves_is_an_error_listing_them():
    from tinode.errors import SettingError

    with pytest.raises(SettingError) as info:
        tinode.load_robot(upstream("panda_arm.urdf"))
    message = str(info.value)
    # In library words the argument to give, ee; the CLI says --ee (tests/test_cli_fk.py).
    assert info.value.setting == "ee" and "panda_hand" in message and "\n" not in message


@pytest.mark.parametrize("kwargs,needle", [
    ({"ee": "nope"}, "unknown end-effector link 'nope'"),
    ({"base": "nope"}, "unknown base link 'nope'"),
    ({"ee": "camera", "base": "arm"}, "not below the base link"),
])
def test_bad_links(odd_urdf, kwargs, needle):
    with pytest.raises(tinode.TinodeError) as info:
        tinode.load_robot(odd_urdf, **kwargs)
    assert needle in str(info.value)
    if "unknown" in needle:
        assert "carriage" in str(info.value)  # the valid links are listed


def test_missing_file_and_malformed_xml(tmp_path):
    with pytest.raises(tinode.TinodeError, match="no such file"):
        tinode.load_robot(tmp_path / "missing.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot>")
    with pytest.raises(tinode.TinodeError, match="malformed XML"):
        tinode.load_robot(bad)


def test_floating_joint_is_refused(tmp_path):
    path = tmp_path / "float.urdf"
    path.write_text("""<robot name="f"><link name="a"/><link name="b"/>
      <joint name="free" type="floating"><parent link="a"/><child link="b"/></joint></robot>""")
    with pytest.raises(tinode.TinodeError, match="floating"):
        tinode.load_robot(path, ee="b")


def test_fk_takes_any_leading_shape_and_writes_into_out():
    robot = tinode.load_robot("panda")
    q = robot.uniform(12, np.random.default_rng(3)).reshape(3, 4, robot.dof)
    rows = robot.fk(q.reshape(-1, robot.dof))
    np.testing.assert_array_equal(robot.fk(q), rows.reshape(3, 4, robot.n_ee, 7))
    np.testing.assert_array_equal(robot.fk(q[0, 0]), rows[0])
    out = np.empty((3, 4, robot.n_ee, 7))
    assert robot.fk(q, out=out) is out and np.array_equal(out, rows.reshape(out.shape))
    poses, jac = robot.fk_jacobian(q)
    assert jac.shape == (3, 4, robot.n_ee, 6, robot.dof)
    np.testing.assert_array_equal(jac[2, 3], robot.jacobian(q[2, 3]))
    with pytest.raises(ValueError, match=r"\(\.\.\., 7\)"):
        robot.fk(np.zeros((4, 6)))
