"""xacro robots: the expansion is the xacro command's own, the expanded URDF is the robot, $(find) by tinode's
package search, and one-line errors for missing or malformed arguments."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

xacro = pytest.importorskip("xacro", reason="the [xacro] extra is not installed (pip install 'tinode[xacro]')")

import tinode  # noqa: E402
from conftest import assert_one_line_error, run_cli  # noqa: E402
from tinode.robot import robot_from_urdf  # noqa: E402
from tinode.xacrofile import expand_xacro, parse_xacro_args  # noqa: E402

# An arg with a default, one without (the tool link's name), a property, a macro and math.
ARM = """<?xml version="1.0"?>
<robot xmlns:xacro="http://www.ros.org/wiki/xacro" name="arm">
  <xacro:arg name="reach" default="0.3"/>
  <xacro:property name="L" value="$(arg reach)"/>
  <xacro:property name="half_turn" value="${pi/2}"/>
  <xacro:macro name="segment" params="name parent child z">
    <joint name="${name}" type="revolute">
      <parent link="${parent}"/><child link="${child}"/>
      <origin xyz="0 0 ${z}" rpy="${half_turn} 0 0"/><axis xyz="0 0 1"/>
      <limit lower="${-half_turn}" upper="${half_turn}" effort="1" velocity="1"/>
    </joint>
    <link name="${child}"/>
  </xacro:macro>
  <link name="base"/>
  <xacro:segment name="j1" parent="base" child="l1" z="0.1"/>
  <xacro:segment name="j2" parent="l1" child="l2" z="${L}"/>
  <xacro:segment name="j3" parent="l2" child="$(arg tool)" z="${L/2}"/>
</robot>
"""


@pytest.fixture
def arm_xacro(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)          # a relative name, as a user types it (xacro's banner names it)
    Path("arm.urdf.xacro").write_text(ARM)
    return Path("arm.urdf.xacro")


def _xacro_command():
    exe = shutil.which("xacro") or str(Path(sys.executable).parent / "xacro")
    if not Path(exe).exists():
        pytest.skip("the xacro package (its command) is not installed: pip install 'tinode[xacro]'")
    return exe


def test_expansion_is_the_xacro_commands_own(arm_xacro):
    want = subprocess.run([_xacro_command(), str(arm_xacro), "tool:=hand", "reach:=0.4"], capture_output=True,
                          text=True, check=True).stdout
    assert expand_xacro(arm_xacro, {"tool": "hand", "reach": "0.4"}) == want


def test_the_robot_is_its_expansion(arm_xacro, rng):
    robot = tinode.load_robot(arm_xacro, xacro_args={"tool": "hand", "reach": "0.4"})
    assert robot.name == "arm" and robot.ee_links == ("hand",) and robot.joint_names == ("j1", "j2", "j3")
    assert robot.urdf_text == expand_xacro(arm_xacro, {"tool": "hand", "reach": "0.4"})
    assert robot.source == {"format": "xacro", "file": "arm.urdf.xacro", "args": {"tool": "hand", "reach": "0.4"}}
    q = robot.uniform(16, rng)
    np.testing.assert_array_equal(robot.fk(q), robot_from_urdf(robot.urdf_text).fk(q))
    # The arg changes the robot: the default reach is shorter.
    short = tinode.load_robot(arm_xacro, xacro_args={"tool": "hand"})
    zero = np.zeros((1, 3))
    assert np.linalg.norm(short.fk(zero)[0, 0, :3]) < np.linalg.norm(robot.fk(zero)[0, 0, :3])


def test_cli_fk_of_a_xacro(arm_xacro, tmp_path):
    src = tmp_path / "q.csv"
    src.write_text("j1,j2,j3\n0,0,0\n")
    code, stdout, _ = run_cli("fk", arm_xacro, src, "--xacro-arg", "tool:=hand", "--xacro-arg", "reach:=0.4")
    assert code == 0
    robot = tinode.load_robot(arm_xacro, xacro_args={"tool": "hand", "reach": "0.4"})
    np.testing.assert_allclose([float(v) for v in stdout.splitlines()[1].split(",")], robot.fk(np.zeros(3))[0],
                               atol=1e-15)


def test_find_uses_the_package_dirs(tmp_path, monkeypatch):
    pkg = tmp_path / "src" / "parts_description"
    (pkg / "urdf").mkdir(parents=True)
    (pkg / "package.xml").write_text("<package><name>parts</name></package>")
    (pkg / "urdf" / "tool.xacro").write_text(
        '<robot xmlns:xacro="http://www.ros.org/wiki/xacro"><xacro:macro name="tool" params="parent">'
        '<joint name="tool_joint" type="fixed"><parent link="${parent}"/><child link="tool"/>'
        '<origin xyz="0 0 0.05"/></joint><link name="tool"/></xacro:macro></robot>')
    main = tmp_path / "robot.urdf.xacro"
    main.write_text(
        '<robot xmlns:xacro="http://www.ros.org/wiki/xacro" name="r">'
        '<xacro:include filename="$(find parts)/urdf/tool.xacro"/><link name="base"/><link name="l1"/>'
        '<joint name="j" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>'
        '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint><xacro:tool parent="l1"/></robot>')
    from tinode.packages import set_package_dirs

    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    set_package_dirs({})
    src = tmp_path / "q.csv"
    src.write_text("j\n0\n")
    code, _, err = run_cli("fk", main, src)
    assert_one_line_error(code, err, "$(find parts)", "--package-dir parts=PATH")
    code, stdout, _ = run_cli("fk", main, src, "--package-dir", f"parts={pkg}")
    assert code == 0 and stdout.splitlines()[1].startswith("0.0,0.0,0.05")
    set_package_dirs({})
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "src"))   # found by its package.xml's <name>
    code, stdout, _ = run_cli("fk", main, src)
    assert code == 0 and stdout.splitlines()[1].startswith("0.0,0.0,0.05")


def test_parse_xacro_args():
    assert parse_xacro_args(["a:=1", "b:=x:=y", "c:="]) == {"a": "1", "b": "x:=y", "c": ""}


@pytest.mark.parametrize("args,needles", [
    ([], ["arm.urdf.xacro", "Undefined substitution argument tool", "--xacro-arg tool:=VALUE"]),
    (["--xacro-arg", "tool=hand"], ["--xacro-arg", "NAME:=VALUE", "'tool=hand'"]),
    (["--xacro-arg", ":=hand"], ["--xacro-arg", "NAME:=VALUE"]),
    (["--xacro-arg", "tool:=hand", "--xacro-arg", "reach:=far"], ["arm.urdf.xacro", "xacro"]),
    (["--xacro-arg", "tool:=hand", "--package-dir", "x"], ["--package-dir", "NAME=PATH"]),
])
def test_bad_xacro_input_is_one_line_and_writes_nothing(arm_xacro, tmp_path, args, needles):
    src = tmp_path / "q.csv"
    src.write_text("j1,j2,j3\n0,0,0\n")
    out = tmp_path / "p.csv"
    code, _, err = run_cli("fk", arm_xacro, src, *args, "-o", out)
    assert_one_line_error(code, err, *needles)
    assert not out.exists()


def test_train_refuses_a_missing_arg_before_any_work(arm_xacro, tmp_path):
    out = tmp_path / "m.tinode"
    code, _, err = run_cli("train", arm_xacro, "--steps", "1", "-o", out)
    assert_one_line_error(code, err, "Undefined substitution argument tool")
    assert not out.exists()


def test_malformed_xacro_is_one_line(tmp_path):
    path = tmp_path / "broken.xacro"
    path.write_text("<robot xmlns:xacro='http://www.ros.org/wiki/xacro'><link name='a'></robot>")
    code, _, err = run_cli("data", path, "--samples", "1", "-o", tmp_path / "d")
    assert_one_line_error(code, err, "broken.xacro", "xacro")
    assert not (tmp_path / "d").exists()
