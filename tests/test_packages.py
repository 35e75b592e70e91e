"""Mesh names by package: package://, file:// and relative paths, for the collision model and the viewer."""

from __future__ import annotations

import pytest

from tinode.packages import find_package, parse_package_dirs, resolve_mesh, set_package_dirs
from tinode.errors import TinodeError


@pytest.fixture
def workspace(tmp_path, monkeypatch):
    """A ROS-like tree: src/arm_pkg (package.xml names it 'arm'), src/plain/gripper (no package.xml)."""
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    set_package_dirs({})
    arm = tmp_path / "src" / "arm_pkg"
    (arm / "meshes").mkdir(parents=True)
    (arm / "urdf").mkdir()
    (arm / "package.xml").write_text("<?xml version='1.0'?>\n<package format='3'>\n  <name> arm </name>\n</package>")
    (arm / "meshes" / "link.stl").write_text("solid x\nendsolid x\n")
    gripper = tmp_path / "src" / "plain" / "gripper"
    gripper.mkdir(parents=True)
    (gripper / "finger.stl").write_text("solid x\nendsolid x\n")
    yield tmp_path
    set_package_dirs({})


def test_package_dirs_then_ros_package_path_then_the_folders_above(workspace, monkeypatch):
    arm = workspace / "src" / "arm_pkg"
    # Beside the description: its own package, found from the folders above it.
    path, why = resolve_mesh("package://arm/meshes/link.stl", arm / "urdf")
    assert path == (arm / "meshes" / "link.stl").resolve() and why == ""
    path, why = resolve_mesh("package://arm/meshes/link.stl", workspace)
    assert path is None and "package 'arm' not found" in why and "--package-dir arm=PATH" in why
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(workspace / "src"))
    assert resolve_mesh("package://arm/meshes/link.stl")[0] == (arm / "meshes" / "link.stl").resolve()
    assert find_package("gripper") == (workspace / "src" / "plain" / "gripper").resolve()   # by its folder name
    assert find_package("arm") == find_package("arm_pkg") == arm.resolve()        # its <name>, or its folder's
    set_package_dirs(parse_package_dirs([f"arm={workspace / 'src' / 'plain'}"]))          # given first
    assert find_package("arm") == (workspace / "src" / "plain").resolve()
    prefix = workspace / "install"
    (prefix / "share" / "tool").mkdir(parents=True)
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    assert find_package("tool") == prefix / "share" / "tool"


def test_file_and_relative_names(workspace):
    mesh = workspace / "src" / "plain" / "gripper" / "finger.stl"
    assert resolve_mesh(f"file://{mesh}")[0] == mesh
    assert resolve_mesh("finger.stl", mesh.parent)[0] == mesh
    assert resolve_mesh(str(mesh))[0] == mesh
    path, why = resolve_mesh("missing.stl", mesh.parent)
    assert path is None and why.startswith("file not found")


@pytest.mark.parametrize("item,needle", [("arm", "NAME=PATH"), ("=x", "NAME=PATH"), ("arm=/no/such/dir", "no such directory")])
def test_bad_package_dirs(item, needle):
    with pytest.raises(TinodeError, match=needle):
        parse_package_dirs([item])


def test_collision_meshes_by_package(workspace, monkeypatch):
    """A package:// collision mesh is bounded once its package is found, and named (unchecked) while not."""
    trimesh = pytest.importorskip("trimesh")
    from tinode.collision import build_collision_model
    from tinode.robot import robot_from_urdf

    arm = workspace / "src" / "arm_pkg"
    trimesh.creation.box(extents=(0.1, 0.2, 0.3)).export(arm / "meshes" / "link.stl")
    text = """<robot name="r"><link name="base"/><link name="l1">
      <collision><geometry><mesh filename="package://arm/meshes/link.stl"/></geometry></collision></link>
      <link name="l2"><collision><geometry><sphere radius="0.05"/></geometry></collision></link>
      <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
        <limit lower="-1" upper="1"/></joint>
      <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 1"/><axis xyz="0 1 0"/>
        <limit lower="-1" upper="1"/></joint></robot>"""
    robot = robot_from_urdf(text, ee="l2")
    lost = build_collision_model(robot, where="r.urdf", base_dir=workspace, samples=20)
    assert [link for link, _ in lost.unchecked] == ["l1"] and "package 'arm' not found" in lost.unchecked[0][1]
    set_package_dirs({"arm": arm})
    found = build_collision_model(robot, where="r.urdf", base_dir=workspace, samples=20)
    assert not found.unchecked and found.n_geoms == 2
