"""`tinode solve` end to end: fk -> solve -> independent check, output formats, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import REPO, assert_one_line_error, run_cli
from reference import yourdfpy_fk
from tinode.pose import matrix_to_quat, pose_errors

PANDA_JOINTS = [f"panda_joint{k}" for k in range(1, 8)]
POSE_HEADER = "x,y,z,qw,qx,qy,qz"


@pytest.fixture(scope="module")
def poses_csv(tmp_path_factory, panda_model):
    d = tmp_path_factory.mktemp("solve")
    q = panda_model.robot.uniform(30, np.random.default_rng(11))
    joints = d / "q.csv"
    joints.write_text(",".join(PANDA_JOINTS) + "\n" + "".join(",".join(map(repr, map(float, r))) + "\n" for r in q))
    out = d / "poses.csv"
    code, _, _ = run_cli("fk", "panda", joints, "-o", out)
    assert code == 0
    return out


def _read_solutions(path):
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    values = np.array([[float(c) for c in line.split(",")] for line in lines[1:]])
    return header, values


def test_solve_end_to_end_checked_by_yourdfpy(poses_csv, tmp_path, panda_model):
    out = tmp_path / "solutions.csv"
    code, stdout, stderr = run_cli("solve", poses_csv, "-n", "3", "--seed", "0", "-o", out)
    assert code == 0 and stdout == ""
    assert "30 targets, 90 solutions" in stderr and "exact" in stderr
    header, values = _read_solutions(out)
    assert header == ["target", "solution", *PANDA_JOINTS, "pos_err_mm", "rot_err_deg", "success"]
    success = values[:, -1] == 1
    assert success.mean() >= 0.99
    robot = panda_model.robot
    q = values[:, 2:9]
    T = yourdfpy_fk(REPO / "robots" / "panda.urdf", robot.joint_names, robot.ee_links, robot.base, q)[:, 0]
    reached = np.concatenate([T[:, :3, 3], matrix_to_quat(T[:, :3, :3])], -1)
    targets = np.array([[float(c) for c in line.split(",")] for line in poses_csv.read_text().splitlines()[1:]])
    pos, rot = pose_errors(targets[values[:, 0].astype(int)], reached)
    assert (pos[success] <= 0.1).all() and (rot[success] <= 0.1).all()
    assert robot.within_limits(q).all()


def test_column_order_quaternion_sign_and_stdout(poses_csv, tmp_path):
    lines = poses_csv.read_text().splitlines()[:4]
    rows = [list(map(float, line.split(","))) for line in lines[1:]]
    # Columns in x,y,z,qx,qy,qz,qw order, and the quaternion negated.
    text = "qx,qy,qz,qw,x,y,z\n" + "".join(
        ",".join(repr(-v) for v in r[4:7]) + "," + repr(-r[3]) + "," + ",".join(map(repr, r[:3])) + "\n" for r in rows)
    src = tmp_path / "reordered.csv"
    src.write_text(text)
    code, stdout, _ = run_cli("solve", src, "--seed", "1")
    assert code == 0
    assert stdout.splitlines()[0].startswith("target,solution,panda_joint1")
    assert all(line.endswith(",1") for line in stdout.splitlines()[1:])


@pytest.mark.parametrize("suffix", [".npz", ".h5"])
def test_array_outputs(poses_csv, tmp_path, suffix):
    out = tmp_path / f"s{suffix}"
    code, _, _ = run_cli("solve", poses_csv, "-n", "2", "--seed", "2", "-o", out)
    assert code == 0
    if suffix == ".npz":
        data = dict(np.load(out))
    else:
        import h5py
        with h5py.File(out) as f:
            data = {k: f[k][()] for k in f}
    assert data["joints"].shape == (30, 2, 7) and data["success"].shape == (30, 2)


def test_raw_mode(poses_csv):
    code, stdout, stderr = run_cli("solve", poses_csv, "--no-refine", "--seed", "3")
    assert code == 0 and "(raw)" in stderr
    assert len(stdout.splitlines()) == 31


@pytest.mark.parametrize("content,needles", [
    ("", ["empty file"]),
    (POSE_HEADER + "\n", ["no data rows"]),
    ("x,y,z,qw,qx,qy\n0.3,0,0.5,0,1,0\n", ["missing column 'qz'"]),
    (POSE_HEADER + "\n0.3,0,0.5,0,1,0,0\n0.3,zero,0.5,0,1,0,0\n", ["p.csv:3", "column 'y'", "'zero'"]),
    (POSE_HEADER + "\n0.3,0,nan,0,1,0,0\n", ["p.csv:2", "column 'z'", "not finite"]),
    (POSE_HEADER + "\n0.3,0,0.5,0,0,0,0\n", ["p.csv:2", "zero quaternion"]),
    ("L_Wrist2_Link.x,L_Wrist2_Link.y,L_Wrist2_Link.z,L_Wrist2_Link.qw,L_Wrist2_Link.qx,L_Wrist2_Link.qy,"
     "L_Wrist2_Link.qz\n0.3,0,0.5,0,1,0,0\n", ["p.csv:1", "missing column 'x'"]),
])
def test_bad_pose_files(tmp_path, content, needles):
    src = tmp_path / "p.csv"
    src.write_text(content)
    out = tmp_path / "out.csv"
    code, _, stderr = run_cli("solve", src, "-o", out)
    assert_one_line_error(code, stderr, *needles)
    assert not out.exists()


def test_plain_columns_refused_for_two_end_effectors(tmp_path):
    src = tmp_path / "p.csv"
    src.write_text(POSE_HEADER + "\n0.3,0.3,0.5,0,1,0,0\n")
    code, _, stderr = run_cli("solve", src, "--model", "tocabi")
    assert_one_line_error(code, stderr, "2 end effectors", "L_Wrist2_Link.x")


def test_bad_output_extension_fails_before_work(poses_csv, tmp_path):
    code, _, stderr = run_cli("solve", poses_csv, "-o", tmp_path / "out.xlsx")
    assert_one_line_error(code, stderr, "unknown output format")


def test_near_and_distinct_options(poses_csv, tmp_path):
    joints = poses_csv.parent / "q.csv"  # the configurations the poses came from
    out = tmp_path / "near.csv"
    code, _, err = run_cli("solve", poses_csv, "-n", "2", "--near", joints, "-o", out)
    assert code == 0, err
    header, values = _read_solutions(out)
    q = values[:, [header.index(j) for j in PANDA_JOINTS]].reshape(30, 2, 7)
    ref = np.array([[float(c) for c in line.split(",")] for line in joints.read_text().splitlines()[1:]])
    assert (np.abs(q[:, 0] - ref).max(axis=1) <= 1e-3).mean() >= 0.95
    code, _, err = run_cli("solve", poses_csv, "-n", "4", "--distinct", "0.5", "-o", tmp_path / "d.csv")
    assert code == 0, err
    header, values = _read_solutions(tmp_path / "d.csv")
    q = values[:, [header.index(j) for j in PANDA_JOINTS]].reshape(30, 4, 7)
    ok = values[:, header.index("success")].reshape(30, 4) == 1
    for t in range(30):
        pair = np.linalg.norm(q[t, ok[t]][:, None] - q[t, ok[t]][None], axis=2) + 10 * np.eye(ok[t].sum())
        assert pair.min() >= 0.5


def test_near_with_wrong_rows_or_columns_is_one_line_error(poses_csv, tmp_path):
    two = tmp_path / "two.csv"
    two.write_text(",".join(PANDA_JOINTS) + "\n" + "0,0,0,-1,0,1,0\n0,0,0,-1,0,1,0\n")
    out = tmp_path / "never.csv"
    code, _, err = run_cli("solve", poses_csv, "--near", two, "-o", out)
    assert_one_line_error(code, err, "--near", "2 configurations for 30 targets")
    bad = tmp_path / "bad.csv"
    bad.write_text("panda_joint1,elbow\n0,0\n")
    code, _, err = run_cli("solve", poses_csv, "--near", bad, "-o", out)
    assert_one_line_error(code, err, "bad.csv:1", "missing column 'panda_joint2'")
    assert not out.exists()


def test_lock_option_and_its_errors(poses_csv, tmp_path):
    out = tmp_path / "locked.csv"
    code, _, err = run_cli("solve", poses_csv, "--lock", "panda_joint7=0.25", "-o", out)
    assert code == 0, err
    header, values = _read_solutions(out)
    assert (values[:, header.index("panda_joint7")] == 0.25).all()
    for bad, needle in (("panda_joint7", "NAME=VALUE"), ("elbow=1", "unknown joint 'elbow'"),
                        ("panda_joint4=1.0", "outside its limits"), ("panda_joint1=x", "NAME=VALUE")):
        code, _, err = run_cli("solve", poses_csv, "--lock", bad, "-o", tmp_path / "never.csv")
        assert_one_line_error(code, err, "--lock", needle)
    assert not (tmp_path / "never.csv").exists()


def test_bounds_option_and_its_errors(poses_csv, tmp_path):
    """Position only: every pose's rotation swapped for one far off, still exact within the bounds."""
    turned = tmp_path / "turned.csv"
    lines = poses_csv.read_text().splitlines()
    header = lines[0].split(",")
    rows = [line.split(",") for line in lines[1:]]
    for row in rows:
        for c, v in zip(("qw", "qx", "qy", "qz"), ("0.5", "0.5", "-0.5", "0.5")):
            row[header.index(c)] = v
    turned.write_text("\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n")
    out = tmp_path / "bounded.csv"
    code, _, err = run_cli("solve", turned, "--bounds", "0,0,0,inf,inf,inf", "-o", out, "--seed", "0")
    assert code == 0, err
    assert "beyond --bounds 0,0,0,inf,inf,inf" in err
    got_header, values = _read_solutions(out)
    assert values[:, got_header.index("success")].mean() >= 0.95
    assert (values[:, got_header.index("rot_err_deg")] == 0).all()
    for bad, needle in (("0,0,0,0,0", "got 5 values"), ("0,0,0,0,0,-1", "must not be negative"),
                        ("0,0,0,a,0,0", "comma-separated numbers")):
        code, _, err = run_cli("solve", turned, "--bounds", bad, "-o", tmp_path / "never.csv")
        assert_one_line_error(code, err, "--bounds", needle)
    assert not (tmp_path / "never.csv").exists()


def test_one_pose_output_is_the_same_cold_and_warm(tmp_path):
    """A fresh process that compiles every kernel and one that loads them from Taichi's cache write the same bytes."""
    import os
    import subprocess
    import sys

    one = tmp_path / "one.csv"
    one.write_text("\n".join((REPO / "examples" / "panda_poses.csv").read_text().splitlines()[:2]) + "\n")
    env = {**os.environ, "TI_OFFLINE_CACHE_FILE_PATH": str(tmp_path / "ticache"), "ENABLE_TAICHI_HEADER_PRINT": "0"}
    outputs, cached = [], []
    for run in ("cold", "warm"):
        proc = subprocess.run([sys.executable, "-m", "tinode.cli", "solve", str(one), "--seed", "3", "-n", "2"],
                              capture_output=True, env=env, timeout=600)
        assert proc.returncode == 0, proc.stderr.decode()[-2000:]
        outputs.append(proc.stdout)
        cached.append(sorted(p.name for p in (tmp_path / "ticache").glob("*.tic")))
    assert outputs[0] == outputs[1] and outputs[0].count(b"\n") == 3  # header and two solutions
    # The process ends without the interpreter's teardown, but not before Taichi wrote the kernels
    # it compiled into the cache: the warm run found them all there and compiled none.
    assert cached[0] and cached[1] == cached[0]


def test_a_quick_exit_keeps_the_exit_code_the_error_and_a_file_output(tmp_path):
    """`tinode` ends its process with os._exit after the command: stderr, the code and the output survive."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0"}
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,z,qw,qx,qy,qz\n0.3,0,0.5,1,0,0\n")
    proc = subprocess.run([sys.executable, "-m", "tinode.cli", "solve", str(bad)], capture_output=True, env=env,
                          timeout=600)
    assert proc.returncode == 1 and proc.stderr.decode().startswith(f"error: {bad}")
    joints, out = tmp_path / "joints.csv", tmp_path / "fk.csv"
    joints.write_text(",".join(f"panda_joint{i}" for i in range(1, 8)) + "\n0,0,0,-1.5,0,1.5,0.7\n")
    proc = subprocess.run([sys.executable, "-m", "tinode.cli", "fk", "panda", str(joints), "-o", str(out)],
                          capture_output=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr.decode()[-2000:]
    assert out.read_text().splitlines()[0].startswith("x,y,z,qw,qx,qy,qz") and len(out.read_text().splitlines()) == 2
