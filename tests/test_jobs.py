"""Big jobs: chunked inputs and outputs, streaming solves equal to in-memory ones, kill -9 and --resume, Ray."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from conftest import REPO, assert_one_line_error, run_cli
from tinode.jobs import chunk_seed
from tinode.resultfiles import write_chunks, write_output
from tinode.sources import Source
from tinode.csvfiles import read_poses

PANDA_JOINTS = [f"panda_joint{k}" for k in range(1, 8)]


def _poses_csv(path, poses):
    rows = "".join(",".join(repr(float(v)) for v in p) + "\n" for p in poses.reshape(len(poses), 7))
    path.write_text("x,y,z,qw,qx,qy,qz\n" + rows)
    return path


@pytest.fixture(scope="module")
def targets(panda_model):
    q = panda_model.robot.uniform(230, np.random.default_rng(5))
    return panda_model.robot.fk(q)                               # (230, 1, 7)


@pytest.fixture(scope="module")
def files(tmp_path_factory, targets):
    d = tmp_path_factory.mktemp("jobs")
    _poses_csv(d / "poses.csv", targets)
    np.savez(d / "poses.npz", poses=targets)
    with h5py.File(d / "poses.h5", "w") as f:
        f["poses"] = targets.reshape(len(targets), 7)           # the flat (N, 7 n_ee) layout
    return d


@pytest.mark.parametrize("name", ["poses.csv", "poses.npz", "poses.h5"])
def test_source_chunks_join_to_the_whole_file(files, targets, name):
    source = Source(files / name, "poses", ["panda_hand"])
    assert source.count() == len(targets)
    chunks = list(source.chunks(100))
    assert [c.index for c in chunks] == [0, 1, 2] and [c.start for c in chunks] == [0, 100, 200]
    np.testing.assert_allclose(np.concatenate([c.values for c in chunks]), targets, atol=1e-15)
    later = list(source.chunks(100, first=2))                  # a resumed job starts at its chunk
    assert len(later) == 1 and later[0].start == 200
    np.testing.assert_array_equal(later[0].values, chunks[2].values)
    whole, _ = read_poses(files / "poses.csv", ["panda_hand"])          # the in-memory reader agrees
    np.testing.assert_allclose(np.concatenate([c.values for c in chunks]), whole, atol=1e-15)


def test_source_joints_follow_the_files_joint_names(tmp_path, rng):
    q = rng.uniform(-1, 1, (40, 7))
    order = PANDA_JOINTS[::-1]
    np.savez(tmp_path / "q.npz", joints=q[:, ::-1], meta=np.array(json.dumps({"joint_names": order})))
    with h5py.File(tmp_path / "q.h5", "w") as f:
        f["joints"] = q.reshape(4, 10, 7)                       # (..., dof), as solve writes it
    for name in ("q.npz", "q.h5"):
        got = np.concatenate([c.values for c in Source(tmp_path / name, "joints", PANDA_JOINTS).chunks(15)])
        np.testing.assert_array_equal(got, q)


@pytest.mark.parametrize("make, needle", [
    (lambda d: np.savez(d / "bad.npz", other=np.zeros((3, 7))), "no array named poses or targets"),
    (lambda d: np.savez(d / "bad.npz", poses=np.zeros((3, 6))), "has shape (3, 6)"),
    (lambda d: np.savez(d / "bad.npz", poses=np.r_[[[0, 0, 0, 1, 0, 0, 0]] * 5, [[0, 0, np.nan, 1, 0, 0, 0]]]),
     "row 5: a value is not finite"),
    (lambda d: np.savez(d / "bad.npz", poses=np.r_[[[0, 0, 0, 1, 0, 0, 0]] * 2, [[0.0] * 7]]), "row 2: zero quaternion"),
])
def test_bad_array_inputs_are_one_line_errors(tmp_path, make, needle):
    make(tmp_path)
    code, _, stderr = run_cli("solve", tmp_path / "bad.npz", "-o", tmp_path / "out.csv")
    assert_one_line_error(code, stderr, "bad.npz", needle)
    assert not (tmp_path / "out.csv").exists() and not list(tmp_path.glob(".out.csv*"))


@pytest.mark.parametrize("suffix", [".csv", ".npz", ".h5"])
def test_chunked_writer_equals_the_in_memory_one(tmp_path, rng, suffix):
    a = {"joints": rng.normal(size=(10, 2, 3)), "success": rng.random((10, 2)) < 0.5}
    def columns(arrays, start):
        return {"target": start + np.arange(len(arrays["joints"])), "x": arrays["joints"][:, 0, 0]}
    write_output(tmp_path / f"one{suffix}", columns(a, 0), a, {"model": "m", "names": ["a", "b"]})
    pieces = [{k: v[s] for k, v in a.items()} for s in (slice(0, 4), slice(4, 9), slice(9, 10))]
    write_chunks(tmp_path / f"three{suffix}", lambda: iter(pieces), {"model": "m", "names": ["a", "b"]}, columns)
    if suffix == ".csv":
        assert (tmp_path / "one.csv").read_text() == (tmp_path / "three.csv").read_text()
    elif suffix == ".npz":
        one, three = np.load(tmp_path / "one.npz"), np.load(tmp_path / "three.npz")
        assert sorted(one.files) == sorted(three.files) and str(one["meta"]) == str(three["meta"])
        for k in a:
            np.testing.assert_array_equal(three[k], a[k])
    else:
        with h5py.File(tmp_path / "three.h5") as f:
            for k in a:
                np.testing.assert_array_equal(f[k][()], a[k])
            assert json.loads(f.attrs["names"]) == ["a", "b"]


def _read_csv(path):
    lines = path.read_text().splitlines()
    return lines[0].split(","), np.array([[float(c) for c in line.split(",")] for line in lines[1:]])


def test_streamed_solve_equals_in_memory_solves_of_its_chunks(files, targets, tmp_path, panda_model):
    from tinode import IKSolver

    out = tmp_path / "streamed.csv"
    code, _, stderr = run_cli("solve", files / "poses.h5", "-n", "2", "--seed", "7", "--chunk", "100", "-o", out)
    assert code == 0, stderr
    assert "230 targets, 460 solutions" in stderr
    header, values = _read_csv(out)
    solver = IKSolver(panda_model)
    read = next(Source(files / "poses.h5", "poses", ["panda_hand"]).chunks(1000)).values   # as the job read them
    expect = [solver.solve(read[s:s + 100], n=2, seed=chunk_seed(7, i)) for i, s in enumerate(range(0, 230, 100))]
    joints = np.concatenate([r.joints for r in expect]).reshape(-1, 7)
    np.testing.assert_array_equal(values[:, 2:9], joints)
    np.testing.assert_array_equal(values[:, 0], np.repeat(np.arange(230), 2))      # global target numbers
    np.testing.assert_array_equal(values[:, -1], np.concatenate([r.success for r in expect]).ravel())
    # One chunk holding the whole file is the plain in-memory solve.
    code, stdout, _ = run_cli("solve", files / "poses.csv", "-n", "2", "--seed", "7", "--chunk", "1000")
    whole = solver.solve(read_poses(files / "poses.csv", ["panda_hand"])[0], n=2, seed=chunk_seed(7, 0))
    got = np.array([[float(c) for c in line.split(",")] for line in stdout.splitlines()[1:]])
    np.testing.assert_array_equal(got[:, 2:9], whole.joints.reshape(-1, 7))
    # The same job written as HDF5 holds the same numbers.
    code, _, _ = run_cli("solve", files / "poses.npz", "-n", "2", "--seed", "7", "--chunk", "100",
                         "-o", tmp_path / "streamed.h5")
    with h5py.File(tmp_path / "streamed.h5") as f:
        np.testing.assert_array_equal(f["joints"][()].reshape(-1, 7), joints)
        np.testing.assert_array_equal(f["targets"][()], read)
        assert f.attrs["seed"] == 7 and f.attrs["chunk"] == 100


def _solve_cmd(src, out, *extra):
    return [sys.executable, "-m", "tinode.cli", "solve", str(src), "--seed", "3", "--chunk", "40", "-o", str(out),
            *extra]


def test_kill_9_then_resume_gives_the_uninterrupted_output(files, tmp_path):
    env = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0", "TINODE_ARCH": "cpu"}
    straight = tmp_path / "straight.csv"
    subprocess.run(_solve_cmd(files / "poses.csv", straight), check=True, env=env, capture_output=True, cwd=REPO)
    out = tmp_path / "killed.csv"
    parts = tmp_path / ".killed.csv.parts"
    proc = subprocess.Popen(_solve_cmd(files / "poses.csv", out), env=env, cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(list(parts.glob("0*.npz"))) < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    finished = len(list(parts.glob("0*.npz")))
    assert 2 <= finished < 6, "the kill should land mid-run (6 chunks of 40)"
    assert not out.exists()                                      # never mistaken for a finished file
    # Without --resume the leftover parts are refused, naming what to do.
    code, _, stderr = run_cli(*_solve_cmd(files / "poses.csv", out)[3:])
    assert_one_line_error(code, stderr, "--resume", str(parts))
    # A different job may not take them over.
    code, _, stderr = run_cli(*_solve_cmd(files / "poses.csv", out, "--resume", "-n", "2")[3:])
    assert_one_line_error(code, stderr, "another job", "options")
    # The resume runs as the user would run it: the same command, in a fresh process (with the
    # same torch threads as the killed one; see --threads).
    proc = subprocess.run(_solve_cmd(files / "poses.csv", out, "--resume"), env=env, cwd=REPO,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"{finished} of 6 chunks from the interrupted run" in proc.stderr
    assert out.read_bytes() == straight.read_bytes() and not parts.exists()


def test_resume_without_a_seed_reuses_the_recorded_one(files, tmp_path):
    out = tmp_path / "s.h5"
    code, _, _ = run_cli("solve", files / "poses.csv", "--chunk", "100", "-o", out)
    with h5py.File(out) as f:
        seed = int(f.attrs["seed"])
        first = f["joints"][()]
    # The recorded seed reproduces the run.
    code, _, _ = run_cli("solve", files / "poses.csv", "--chunk", "100", "--seed", seed, "-o", tmp_path / "t.h5")
    with h5py.File(tmp_path / "t.h5") as f:
        np.testing.assert_array_equal(f["joints"][()], first)


def test_resume_needs_an_output_file(files):
    code, _, stderr = run_cli("solve", files / "poses.csv", "--resume")
    assert_one_line_error(code, stderr, "--resume", "-o")


def test_ray_without_ray_installed_says_how_to_install(files, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)                # import ray raises ImportError
    code, _, stderr = run_cli("solve", files / "poses.csv", "--ray", "-o", tmp_path / "r.csv")
    assert_one_line_error(code, stderr, "--ray", "pip install", "tinode[ray]")


def test_ray_local_two_actors_gives_the_single_process_output(files, tmp_path):
    pytest.importorskip("ray", reason="the [ray] extra is not installed")
    env = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0", "TINODE_ARCH": "cpu"}
    single, multi = tmp_path / "single.csv", tmp_path / "ray.csv"
    # Actors compute with one thread each, so the single process does too (see --threads).
    subprocess.run(_solve_cmd(files / "poses.csv", single, "--threads", "1"), check=True, env=env,
                   capture_output=True, cwd=REPO)
    proc = subprocess.run(_solve_cmd(files / "poses.csv", multi, "--ray", "local", "--actors", "2"), env=env,
                          capture_output=True, text=True, cwd=REPO, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert multi.read_bytes() == single.read_bytes()


def test_fk_streams_array_files_and_names_the_bad_row(tmp_path, panda_model, rng):
    q = panda_model.robot.uniform(250, rng)
    with h5py.File(tmp_path / "q.h5", "w") as f:
        f["joints"] = q
    code, _, stderr = run_cli("fk", "panda", tmp_path / "q.h5", "--chunk", "64", "-o", tmp_path / "p.npz")
    assert code == 0, stderr
    np.testing.assert_allclose(np.load(tmp_path / "p.npz")["poses"], panda_model.robot.fk(q), atol=1e-12)
    # FK's output feeds solve directly.
    code, _, stderr = run_cli("solve", tmp_path / "p.npz", "--chunk", "100", "-o", tmp_path / "s.csv")
    assert code == 0 and "250 targets" in stderr
    q[100, 3] = 5.0                                              # outside panda_joint4's limits
    with h5py.File(tmp_path / "q2.h5", "w") as f:
        f["joints"] = q
    code, _, stderr = run_cli("fk", "panda", tmp_path / "q2.h5", "--chunk", "64", "-o", tmp_path / "p2.csv")
    assert code == 0 and "q2.h5: joints row 100: panda_joint4 = 5.0" in stderr
