"""`tinode fk` and `tinode robots` end to end, including every kind of bad input."""

from __future__ import annotations

import numpy as np
import pytest

import tinode
from conftest import assert_one_line_error, run_cli

PANDA_JOINTS = [f"panda_joint{k}" for k in range(1, 8)]


def _write_joints(path, header, rows):
    path.write_text(",".join(header) + "\n" + "".join(",".join(map(str, r)) + "\n" for r in rows))
    return path


def test_fk_csv_round_trips_float64(tmp_path, rng):
    robot = tinode.load_robot("panda")
    q = robot.uniform(20, rng)
    order = PANDA_JOINTS[::-1]  # columns in another order must be matched by name
    src = _write_joints(tmp_path / "q.csv", order, [[repr(float(v)) for v in row[::-1]] for row in q])
    out = tmp_path / "poses.csv"
    code, stdout, stderr = run_cli("fk", "panda", src, "-o", out)
    assert code == 0 and stdout == "" and stderr == ""
    lines = out.read_text().splitlines()
    assert lines[0] == "x,y,z,qw,qx,qy,qz"
    values = np.array([[float(c) for c in line.split(",")] for line in lines[1:]])
    np.testing.assert_array_equal(values, robot.fk(q)[:, 0])  # bit-exact through text


def test_fk_to_stdout_with_two_end_effectors(tmp_path):
    robot = tinode.load_robot("tocabi")
    src = _write_joints(tmp_path / "q.csv", robot.joint_names, [[0.0] * 19])
    code, stdout, _ = run_cli("fk", "tocabi", src)
    assert code == 0
    header, row = stdout.splitlines()
    assert header.split(",")[:2] == ["L_Wrist2_Link.x", "L_Wrist2_Link.y"]
    assert header.split(",")[7] == "R_Wrist2_Link.x"
    assert float(row.split(",")[8]) == pytest.approx(-0.9537)


def test_fk_ee_option_on_a_urdf(tmp_path):
    from conftest import upstream
    path = upstream("panda_arm.urdf")
    src = _write_joints(tmp_path / "q.csv", PANDA_JOINTS, [[0.0] * 7])
    code, stdout, _ = run_cli("fk", path, src, "--ee", "panda_hand")
    assert code == 0
    assert [float(v) for v in stdout.splitlines()[1].split(",")[:3]] == pytest.approx([0.088, 0, 0.926])


def test_outside_limits_warns_and_computes(tmp_path):
    src = _write_joints(tmp_path / "q.csv", PANDA_JOINTS, [[0, 0, 0, -1, 0, 1, 0], [0, 0, 0, 0.5, 0, 1, 0]])
    code, stdout, stderr = run_cli("fk", "panda", src)
    assert code == 0 and len(stdout.splitlines()) == 3
    assert "warning" in stderr and "q.csv:3" in stderr and "panda_joint4" in stderr


@pytest.mark.parametrize("content,needles", [
    ("", ["empty file"]),
    (",".join(PANDA_JOINTS) + "\n", ["no data rows"]),
    (",".join(PANDA_JOINTS[:6]) + "\n0,0,0,-1,0,1\n", ["missing column 'panda_joint7'"]),
    (",".join(PANDA_JOINTS + ["elbow"]) + "\n0,0,0,-1,0,1,0,0\n", ["unknown column 'elbow'"]),
    (",".join(PANDA_JOINTS[:6] + ["panda_jointX"]) + "\n0,0,0,-1,0,1,0\n",
     ["missing column 'panda_joint7'", "unknown column 'panda_jointX' instead"]),
    (",".join(PANDA_JOINTS) + "\n0,0,0,-1,0,1,0\n0,0,abc,-1,0,1,0\n", ["q.csv:3", "panda_joint3", "'abc'"]),
    (",".join(PANDA_JOINTS) + "\n0,0,nan,-1,0,1,0\n", ["q.csv:2", "not finite"]),
    (",".join(PANDA_JOINTS) + "\n0,0,0,-1,0,1\n", ["q.csv:2", "6 fields"]),
])
def test_bad_joint_files(tmp_path, content, needles):
    src = tmp_path / "q.csv"
    src.write_text(content)
    out = tmp_path / "out.csv"
    code, _, stderr = run_cli("fk", "panda", src, "-o", out)
    assert_one_line_error(code, stderr, *needles)
    assert not out.exists() and not list(tmp_path.glob(".out.csv*"))


def test_bad_robot_sources(tmp_path):
    src = _write_joints(tmp_path / "q.csv", PANDA_JOINTS, [[0] * 7])
    code, _, stderr = run_cli("fk", tmp_path / "missing.urdf", src)
    assert_one_line_error(code, stderr, "missing.urdf", "no such file")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'>")
    code, _, stderr = run_cli("fk", bad, src)
    assert_one_line_error(code, stderr, "bad.urdf", "malformed XML")
    code, _, stderr = run_cli("fk", "panda", src, "--ee", "panda_link99")
    assert_one_line_error(code, stderr, "panda_link99", "panda_link7")  # valid links listed


def test_robots_lists_builtins():
    code, stdout, _ = run_cli("robots")
    assert code == 0
    rows = {line.split()[0]: line for line in stdout.splitlines()}
    assert set(rows) == {"panda", "tocabi", "planar3"}
    assert "19 joints" in rows["tocabi"] and "L_Wrist2_Link, R_Wrist2_Link" in rows["tocabi"]
    assert "panda_hand" in rows["panda"]


def test_a_urdf_with_several_leaves_asks_for_ee(tmp_path):
    from conftest import upstream

    src = tmp_path / "q.csv"
    src.write_text(",".join(PANDA_JOINTS) + "\n0,0,0,-1,0,1,0\n")
    code, _, stderr = run_cli("fk", upstream("panda_arm.urdf"), src)
    assert_one_line_error(code, stderr, "--ee: ", "leaf links", "panda_hand")
