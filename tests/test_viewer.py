"""The browser viewer: joint frames against yourdfpy, capsules, result files, and a real browser's pixels."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import REPO, assert_one_line_error, run_cli
from reference import yourdfpy_fk
from tinode.viewer import capsule, load_result


def test_joint_frames_are_yourdfpys_link_frames(panda_model, rng):
    robot = panda_model.robot
    q = robot.uniform(20, rng)
    frames = robot.joint_frames(q)                              # (20, 7, 7): panda_joint1..7, depth-first
    links = [f"panda_link{k}" for k in range(1, 8)]
    T = yourdfpy_fk(REPO / "robots" / "panda.urdf", robot.joint_names, links, robot.base, q)
    np.testing.assert_allclose(frames[..., :3], T[..., :3, 3], atol=1e-9)
    assert robot.joint_parents.tolist() == [-1, 0, 1, 2, 3, 4, 5]


def test_tocabi_joint_parents_branch_at_the_waist():
    from tinode import load_robot

    robot = load_robot("tocabi")
    parents = robot.joint_parents
    roots = np.flatnonzero(parents == -1)
    children = np.bincount(parents[parents >= 0], minlength=len(parents))
    assert len(roots) == 1 and children.max() == 2                # two arms off the upper body
    assert (parents < np.arange(len(parents))).all()             # parents come first


def test_capsule_surface_lies_at_its_radius_from_the_segment():
    tip = np.array([0.1, -0.2, 0.3])
    verts, faces = capsule(tip, radius=0.02)
    t = np.clip(verts @ tip / (tip @ tip), 0, 1)
    distance = np.linalg.norm(verts - t[:, None] * tip, axis=1)
    np.testing.assert_allclose(distance, 0.02, atol=1e-12)
    assert faces.max() < len(verts) and faces.min() >= 0
    along = verts @ tip / np.linalg.norm(tip)                    # caps reach a radius past both ends
    np.testing.assert_allclose([along.min(), along.max()], [-0.02, np.linalg.norm(tip) + 0.02], atol=1e-12)


@pytest.fixture(scope="module")
def solve_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("view")
    for suffix in (".csv", ".h5", ".npz"):
        code, _, stderr = run_cli("solve", REPO / "examples" / "panda_poses.csv", "-n", "3", "--seed", "0",
                                  "-o", d / f"solve{suffix}")
        assert code == 0, stderr
    return d


def test_results_read_the_same_from_every_format(solve_files, panda_model):
    results = [load_result(solve_files / f"solve{s}", panda_model.joint_names) for s in (".csv", ".h5", ".npz")]
    for r in results:
        assert r.kind == "solve" and r.joints.shape == (20, 3, 7) and r.success.shape == (20, 3)
        np.testing.assert_array_equal(r.joints, results[1].joints)
    assert results[0].targets is None and results[1].targets.shape == (20, 1, 7)


def test_view_errors_are_one_line(solve_files, tmp_path, monkeypatch):
    import sys

    code, _, stderr = run_cli("view", tmp_path / "nope.h5", "--no-open")
    assert_one_line_error(code, stderr, "nope.h5", "no such file")
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    code, _, stderr = run_cli("view", bad, "--no-open")
    assert_one_line_error(code, stderr, "bad.csv", "pos_err_mm")
    code, _, stderr = run_cli("view", solve_files / "solve.h5", "--model", "tocabi", "--no-open")
    assert_one_line_error(code, stderr, "joints", "model")
    monkeypatch.setitem(sys.modules, "viser", None)
    code, _, stderr = run_cli("view", solve_files / "solve.h5", "--no-open")
    assert_one_line_error(code, stderr, "viser", "pip install", "tinode[view]")
    code, _, stderr = run_cli("solve", REPO / "examples" / "panda_poses.csv", "--view")
    assert_one_line_error(code, stderr, "--view", "-o")


def _browser():
    pytest.importorskip("viser", reason="the [view] extra is not installed")
    from bench.viewer import chromium
    if chromium() is None:
        pytest.skip("chromium is not installed (Debian: apt-get install chromium)")


def _middle_differs(a, b) -> float:
    """Share of pixels in the middle third of the view that differ between two screenshots."""
    h, w = a.shape[:2]
    box = (slice(h // 3, 2 * h // 3), slice(w // 4, w // 2 + w // 8))      # left of the side panel
    return float((np.abs(a[box].astype(int) - b[box].astype(int)).sum(axis=2) > 30).mean())


def test_browser_shows_the_panda_solutions(solve_files, panda_model, tmp_path):
    _browser()
    from bench.viewer import free_port, pixels, screenshot
    from tinode.viewer import Viewer, set_visible

    viewer = Viewer(load_result(solve_files / "solve.h5", panda_model.joint_names), panda_model, port=free_port())
    try:
        screenshot(viewer.url, tmp_path / "robot.png")
        for handles in viewer.robots:                            # the same scene without the robots
            set_visible(handles, False)
        screenshot(viewer.url, tmp_path / "empty.png")
    finally:
        viewer.server.stop()
    assert _middle_differs(pixels(tmp_path / "robot.png"), pixels(tmp_path / "empty.png")) > 0.005


def test_browser_path_slider_moves_the_tocabi(tmp_path):
    _browser()
    from bench.viewer import free_port, pixels, screenshot
    from tinode import load_model
    from tinode.viewer import Viewer

    model = load_model("tocabi")
    code, _, stderr = run_cli("path", "circle", REPO / "examples" / "tocabi_circles.toml", "--model", "tocabi",
                              "--seed", "0", "-o", tmp_path / "path.npz")
    assert code == 0, stderr
    viewer = Viewer(load_result(tmp_path / "path.npz", model.joint_names), model, port=free_port())
    try:
        assert viewer.result.kind == "path" and len(viewer.result.joints) == 1000
        screenshot(viewer.url, tmp_path / "first.png")
        viewer.waypoint.value = 500                              # what the slider does in the page
        screenshot(viewer.url, tmp_path / "half.png")
    finally:
        viewer.server.stop()
    assert _middle_differs(pixels(tmp_path / "first.png"), pixels(tmp_path / "half.png")) > 0.002


def test_urdf_meshes_replace_the_capsules_where_they_load(solve_files, panda_model, tmp_path):
    pytest.importorskip("viser", reason="the [view] extra is not installed")
    import types

    import trimesh

    from bench.viewer import free_port
    from tinode import load_robot
    from tinode.viewer import MeshFigure, Viewer

    (tmp_path / "meshes").mkdir()
    (tmp_path / "elsewhere").mkdir()
    trimesh.creation.box(extents=(0.1, 0.1, 0.3)).export(tmp_path / "meshes" / "box.stl")
    text = (REPO / "robots" / "panda.urdf").read_text()
    visual = '<visual><geometry><mesh filename="box.stl"/></geometry></visual>'
    text = text.replace('<link name="panda_link3"/>', f'<link name="panda_link3">{visual}</link>', 1)
    assert visual in text
    urdf = tmp_path / "panda_mesh.urdf"
    urdf.write_text(text)
    robot = load_robot(urdf, ee="panda_hand")
    result = load_result(solve_files / "solve.h5", robot.joint_names)
    viewer = Viewer(result, types.SimpleNamespace(robot=robot), port=free_port(), meshes=tmp_path / "meshes")
    try:
        assert isinstance(viewer.figure, MeshFigure) and len(viewer.figure.urdf.scene.geometry) == 1
        np.testing.assert_array_equal(viewer.figure.frames(result.joints[0])[:, viewer.figure.columns],
                                      result.joints[0][:, viewer.figure.ours])
    finally:
        viewer.server.stop()
    from tinode.errors import TinodeError
    with pytest.raises(TinodeError, match="none of the URDF's visual meshes"):
        MeshFigure(robot, tmp_path / "elsewhere")
