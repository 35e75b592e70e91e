"""Reachability maps: orientations spread over SO(3), the grid, the Panda's map, and resume."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from conftest import REPO, assert_one_line_error, run_cli
from tinode.reach import Grid, orientations


def _angles(a, b):
    """Geodesic angle [rad] between every rotation of quaternions a (m, 4) and b (n, 4)."""
    return 2 * np.arccos(np.clip(np.abs(a @ b.T), 0, 1))


def test_orientations_are_unit_and_spread_evenly(rng):
    q = orientations(64)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1, atol=1e-12)
    assert (q[:, 0] >= 0).all()
    d = _angles(q, q) + np.eye(64) * 10
    nearest = d.min(axis=1)
    # Evenly spread: no two nearly coincide (a uniform random set of 64 has pairs a few degrees apart).
    random = rng.normal(size=(64, 4))
    random /= np.linalg.norm(random, axis=1, keepdims=True)
    nearest_random = (_angles(random, random) + np.eye(64) * 10).min(axis=1)
    assert nearest.min() > 0.6 * nearest.mean() and nearest.min() > 3 * nearest_random.min()
    # And cover: every random rotation lies within 1.3x the typical spacing of one of them.
    probes = rng.normal(size=(2000, 4))
    probes /= np.linalg.norm(probes, axis=1, keepdims=True)
    assert _angles(probes, q).min(axis=1).max() < 1.3 * nearest.mean()


def test_grid_centres_cover_the_box_symmetrically():
    g = Grid.covering([-0.5, -0.5, 0.0], [0.5, 0.45, 1.0], 0.1)
    c = g.centres()
    assert g.shape == (11, 10, 11) and len(c) == g.size
    np.testing.assert_allclose(c.min(axis=0) + c.max(axis=0), [0.0, -0.05, 1.0], atol=1e-12)
    np.testing.assert_allclose(g.centres(5, 9), c[5:9])


@pytest.fixture(scope="module")
def panda_map(tmp_path_factory):
    out = tmp_path_factory.mktemp("reach") / "map.h5"
    code, _, stderr = run_cli("reach", "panda", "--voxel", "0.1", "--orientations", "16", "--seed", "0", "-o", out)
    assert code == 0, stderr
    return out


def test_panda_map_is_empty_beyond_reach_and_full_where_the_arm_goes(panda_map, panda_model, rng):
    robot = panda_model.robot
    with h5py.File(panda_map) as f:
        g = f["panda_hand"]
        centres, index, reachable = g["centres"][()], g["index"][()], g["reachable"][()]
        solutions, manip = g["solutions"][()], g["manipulability"][()]
        grid = Grid(np.asarray(g.attrs["origin"]), tuple(g.attrs["shape"]), float(g.attrs["voxel"]))
        assert f["orientations"].shape == (16, 4) and reachable.shape == (len(centres), 16)
    np.testing.assert_allclose(index, reachable.mean(axis=1))
    assert ((solutions > 0) == reachable).all()
    # Beyond the arm's reach (about 1.2 m from the base axis, measured from the shoulder) nothing.
    far = np.linalg.norm(centres - [0, 0, 0.333], axis=1) > 1.2
    assert far.sum() > 100 and index[far].max() == 0
    # The voxels holding FK of random configurations are reachable at some orientation.
    p = robot.fk(robot.uniform(200, rng))[:, 0, :3]
    ijk = np.rint((p - grid.origin) / grid.voxel).astype(int)
    voxel = (ijk[:, 0] * grid.shape[1] + ijk[:, 1]) * grid.shape[2] + ijk[:, 2]
    assert (index[voxel] > 0).mean() >= 0.9
    # The others are boundary voxels whose centre (up to 8.7 cm from the point) lies beyond reach:
    # a position-only solve with 32x the map's seed budget finds nothing there either.
    from tinode import IKSolver
    empty = np.unique(voxel[index[voxel] == 0])
    targets = np.concatenate([centres[empty], np.tile([1.0, 0, 0, 0], (len(empty), 1))], axis=1)
    res = IKSolver(panda_model).solve(targets, seed=2, max_starts=256, bounds=[0, 0, 0, np.inf, np.inf, np.inf])
    assert res.success.mean() <= 0.05
    assert np.isfinite(manip[index > 0]).all() and (manip[index > 0] > 0).all() and np.isnan(manip[index == 0]).all()


def test_reach_poses_marked_reachable_are_solved_by_an_independent_check(panda_map, panda_model, rng):
    from reference import yourdfpy_fk
    from tinode import IKSolver
    from tinode.pose import matrix_to_quat, pose_errors

    with h5py.File(panda_map) as f:
        centres, reachable = f["panda_hand/centres"][()], f["panda_hand/reachable"][()]
        quats = f["orientations"][()]
    v, o = np.nonzero(reachable)
    pick = rng.choice(len(v), 50, replace=False)
    targets = np.concatenate([centres[v[pick]], quats[o[pick]]], axis=1)
    res = IKSolver(panda_model).solve(targets, seed=1, max_starts=32)
    assert res.success.mean() >= 0.96
    robot, ok = panda_model.robot, res.success[:, 0]
    T = yourdfpy_fk(REPO / "robots" / "panda.urdf", robot.joint_names, robot.ee_links, robot.base,
                    res.joints[ok, 0])[:, 0]
    reached = np.concatenate([T[:, :3, 3], matrix_to_quat(T[:, :3, :3])], -1)
    pos, rot = pose_errors(targets[ok], reached)                 # [mm], [deg]
    assert pos.max() <= 0.1 and rot.max() <= 0.1


def test_reach_resumes_after_an_interrupt_to_the_same_map(tmp_path, monkeypatch):
    from tinode import reach

    args = ["reach", "panda", "--voxel", "0.1", "--orientations", "8", "--extent", "0.2,0.5,-0.2,0.2,0.3,0.6",
            "--seed", "4", "--chunk", "80"]
    code, _, stderr = run_cli(*args, "-o", tmp_path / "straight.h5")
    assert code == 0, stderr
    calls = {"n": 0}
    original = reach.ReachWorker.__call__

    def interrupted(self, work):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return original(self, work)

    monkeypatch.setattr(reach.ReachWorker, "__call__", interrupted)
    code, _, stderr = run_cli(*args, "-o", tmp_path / "map.h5")
    assert code == 130 and "--resume" in stderr and not (tmp_path / "map.h5").exists()
    monkeypatch.setattr(reach.ReachWorker, "__call__", original)
    code, _, stderr = run_cli(*args, "-o", tmp_path / "map.h5", "--resume")
    assert code == 0 and "2 of 5 chunks from the interrupted run" in stderr, stderr
    with h5py.File(tmp_path / "straight.h5") as a, h5py.File(tmp_path / "map.h5") as b:
        for name in ("reachable", "solutions", "index", "manipulability"):
            np.testing.assert_array_equal(a["panda_hand"][name][()], b["panda_hand"][name][()])


def test_reach_bad_options_are_one_line_errors(tmp_path):
    code, _, stderr = run_cli("reach", "panda", "--extent", "0,1,2", "-o", tmp_path / "m.h5")
    assert_one_line_error(code, stderr, "--extent", "XMIN,XMAX")
    code, _, stderr = run_cli("reach", "panda", "--ee", "nope", "-o", tmp_path / "m.h5")
    assert_one_line_error(code, stderr, "--ee", "panda_hand")
    code, _, stderr = run_cli("reach", "panda", "--extent", "0,0.1,0,0.1,0,0.1", "-o", tmp_path / "m.csv")
    assert_one_line_error(code, stderr, "m.csv", ".h5")
    assert not list(tmp_path.iterdir())
