"""The browser viewer: joint frames against yourdfpy, capsules, result files, collision geometry and scenes
against yourdfpy and coal, and a real browser's pixels."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import REPO, assert_one_line_error, run_cli
from reference import yourdfpy_fk
from tinode.viewer import capsule, load_result


@pytest.mark.parametrize("verb", ["solve", "path"])
def test_view_after_a_command_draws_its_scene_and_check(verb, tmp_path, monkeypatch):
    """`tinode solve --view` and `tinode path --view` hand the viewer the scene, margin and check the
    command solved with, so it draws the obstacles and judges the links as the command did."""
    import os

    from tinode.cli import showing

    seen = {}
    monkeypatch.setattr(showing, "show", lambda result, model, host, port, no_open, **kw: seen.update(
        kw, joints=result.joints.shape))
    scene = tmp_path / "scene.toml"
    scene.write_text("[[sphere]]\ncenter = [2.0, 0, 0]\nradius = 0.1\n")          # far from the arm
    if verb == "solve":
        args = ("solve", REPO / "examples" / "panda_poses.csv", "-n", "1")
    else:
        spec = tmp_path / "circle.toml"
        spec.write_text((REPO / "examples" / "panda_circle.toml").read_text().replace("waypoints = 1000",
                                                                                        "waypoints = 20"))
        args = ("path", "circle", spec, "--max-step", "1.0")     # 20 waypoints: big steps
    code, _, stderr = run_cli(*args, "--scene", scene, "--margin-mm", "2", "-o", tmp_path / "out.csv", "--view")
    assert code == 0, stderr
    assert seen["scene"] == os.path.realpath(scene) and seen["margin_mm"] == 2.0
    assert seen["collision"] is None and seen["geometry"] is None and seen["srdf"] is None
    assert seen["joints"][0] > 0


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
    scene = tmp_path / "scene.toml"
    scene.write_text('[[sphere]]\ncenter = [0, 0, 1]\nraduis = 0.1\n')
    code, _, stderr = run_cli("view", solve_files / "solve.h5", "--scene", scene, "--no-open")
    assert_one_line_error(code, stderr, "scene.toml", "[[sphere]] #1", "raduis")
    code, _, stderr = run_cli("view", solve_files / "solve.h5", "--collision", "scene", "--no-open")
    assert_one_line_error(code, stderr, "--collision scene", "--scene")
    code, _, stderr = run_cli("view", solve_files / "solve.h5", "--collision", "self", "--no-open")
    assert_one_line_error(code, stderr, "no collision geometry")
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


# Found by a search over random configurations, and judged by coal below: the Panda's link 2 and
# link 7 collision links overlap by about 13 mm, and no other checked pair touches.
PANDA_HIT = np.array([-0.23, 0.026, 1.678, -2.793, 0.456, 0.726, 1.786])
PANDA_FREE = np.array([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0])


def _solve_result(joints, names, **checked):
    """A solve Result of (k, n, dof) joints, every solution exact."""
    from tinode.viewer import Result

    k, n, _ = joints.shape
    return Result("solve", joints, None, np.zeros((k, n)), np.zeros((k, n)), np.ones((k, n), bool), list(names),
                  "made.h5", **checked)


def _world(handle, frame) -> tuple[np.ndarray, np.ndarray]:
    """(R (3, 3), p (3,)) of a handle in the base frame, given the frame it hangs from."""
    from tinode.pose import quat_to_matrix

    Rf, Rh = quat_to_matrix(np.asarray(frame.wxyz)), quat_to_matrix(np.asarray(handle.wxyz))
    return Rf @ Rh, Rf @ np.asarray(handle.position) + np.asarray(frame.position)


@pytest.mark.parametrize("suffix", [
".csv", ".h5", ".npz"])
def test_collision_columns_read_from_every_format(tmp_path, panda_model, suffix):
    from tinode.resultfiles import write_chunks
    from tinode.workers import solve_columns

    rng = np.random.default_rng(0)
    names = list(panda_model.joint_names)
    arrays = {"joints": rng.random((4, 3, 7)), "pos_err_mm": rng.random((4, 3)), "rot_err_deg": rng.random((4, 3)),
              "success": rng.random((4, 3)) > 0.5, "targets": rng.random((4, 1, 7)),
              "clearance_mm": rng.normal(size=(4, 3)), "free": rng.random((4, 3)) > 0.5}
    out = tmp_path / f"checked{suffix}"
    write_chunks(out, lambda: iter([arrays]), {"joint_names": names}, solve_columns(names, checked=True))
    r = load_result(out, names)
    np.testing.assert_allclose(r.clearance_mm, arrays["clearance_mm"], rtol=1e-9)
    np.testing.assert_array_equal(r.free, arrays["free"])
    unchecked = tmp_path / f"plain{suffix}"
    write_chunks(unchecked, lambda: iter([{k: v for k, v in arrays.items() if k not in ("clearance_mm", "free")}]),
                 {"joint_names": names}, solve_columns(names))
    assert load_result(unchecked, names).free is None


def test_colliding_links_are_drawn_red_and_a_free_pose_marks_none(panda_model, panda_geometry):
    pytest.importorskip("viser", reason="the [view] extra is not installed")
    pytest.importorskip(
        "coal", reason="coal, the independent distance reference, is not installed: pip install -e .[test]")
    from bench.collision_reference import Checker
    from bench.viewer import free_port
    from tinode.viewer import CONTACT, Result, Viewer

    path, geometry = panda_geometry
    robot = panda_model.robot
    pairs = [(geometry.links[a], geometry.links[b]) for a, b in geometry.pairs]
    coal_d = Checker(path.read_text(), robot.joint_names, robot.base).pair_distances(
        np.stack([PANDA_FREE, PANDA_HIT]), pairs)
    assert (coal_d[0] > 0).all()
    assert [p for p, d in zip(pairs, coal_d[1]) if d <= 0] == [("panda_link2_sc", "panda_link7_sc")]

    result = _solve_result(np.stack([PANDA_FREE, PANDA_HIT])[None], robot.joint_names)
    viewer = Viewer(result, panda_model, port=free_port(), geometry=geometry)
    try:
        assert viewer.contacts.mode == "self" and not viewer.show_geometry.value   # the file was not checked
        assert viewer.colliding == () and viewer.collision_figure.drawn == {}
        assert "none" in viewer.contact_text.content
        viewer.solution.value = 1                                 # the slider in the page
        assert viewer.colliding == ("panda_link2_sc", "panda_link7_sc")
        figure = viewer.collision_figure
        assert sorted(figure.drawn) == [2, 7] and all(color == CONTACT for color, _ in figure.drawn.values())
        assert all(h.color == CONTACT for _, handles in figure.drawn.values() for h in handles)
        assert "panda_link2_sc - panda_link7_sc: -1" in viewer.contact_text.content     # about -13 mm
        assert "| no |" in viewer.table.content.splitlines()[3]
        viewer.solution.value = 0
        assert viewer.colliding == () and figure.drawn == {}
    finally:
        viewer.server.stop()
    path_result = Result("path", np.stack([PANDA_FREE, PANDA_HIT]), None, np.zeros(2), np.zeros(2), None,
                         list(robot.joint_names), "made.npz")
    viewer = Viewer(path_result, panda_model, port=free_port(), geometry=geometry)
    try:
        assert viewer.colliding == ()
        viewer.waypoint.value = 1
        assert viewer.colliding == ("panda_link2_sc", "panda_link7_sc")
    finally:
        viewer.server.stop()


def test_geometry_box_adds_and_removes_the_primitives_on_their_links(panda_model, panda_geometry):
    pytest.importorskip("viser", reason="the [view] extra is not installed")
    pytest.importorskip(
        "coal", reason="coal, the independent distance reference, is not installed: pip install -e .[test]")
    from bench.collision_reference import Checker
    from bench.viewer import free_port
    from reference import yourdfpy_fk
    from tinode.viewer import CONTACT, GEOMETRY, Viewer

    path, geometry = panda_geometry
    robot = panda_model.robot
    q = PANDA_HIT
    checked = {"clearance_mm": np.array([[-12.7]]), "free": np.array([[False]])}
    viewer = Viewer(_solve_result(q[None, None], robot.joint_names, **checked), panda_model, port=free_port(),
                    geometry=str(path))
    try:
        figure = viewer.collision_figure
        assert viewer.show_geometry.value                          # a collision-checked solve: drawn at first
        assert sorted(figure.drawn) == list(range(8))
        assert sum(len(h) for _, h in figure.drawn.values()) == geometry.n_geoms == 30
        assert {link for link, (color, _) in figure.drawn.items() if color == CONTACT} == {2, 7}
        assert all(figure.drawn[link][0] == GEOMETRY for link in (0, 1, 3, 4, 5, 6))
        assert "| no | -12.7 |" in viewer.table.content            # the file's verdict, as written
        # Every primitive where yourdfpy puts its link's <collision> origin, in the shape it names.
        shapes = Checker(path.read_text(), robot.joint_names, robot.base).shapes
        T = yourdfpy_fk(path, robot.joint_names, list(figure.links), robot.base, q[None])[0]
        for link, name in enumerate(figure.links):
            geoms = np.flatnonzero(figure.geom_link == link)
            drawn = np.array([_world(h, figure.frames[figure.node[g]] if figure.node[g] >= 0 else figure.base)[1]
                              for g, h in zip(geoms, figure.drawn[link][1])])
            expected = np.array([(T[link] @ origin)[:3, 3] for _, origin in shapes[name]])
            np.testing.assert_allclose(np.sort(drawn, axis=0), np.sort(expected, axis=0), atol=1e-9)
            radii = sorted(round(float(h.radius), 9) for h in figure.drawn[link][1])
            assert radii == sorted(round(float(s.radius), 9) for s, _ in shapes[name])
        viewer.show_geometry.value = False                         # the box in the page
        assert sorted(figure.drawn) == [2, 7]                      # the colliding links stay, in red
        viewer.show_geometry.value = True
        assert sum(len(h) for _, h in figure.drawn.values()) == 30
    finally:
        viewer.server.stop()


def test_cli_view_draws_the_scene_in_the_base_frame(solve_files, tmp_path, monkeypatch):
    pytest.importorskip("viser", reason="the [view] extra is not installed")
    from bench.viewer import free_port
    from tinode.pose import quat_to_matrix
    from tinode.viewer import Viewer

    cloud = np.array([[0.5, 0.2, 0.1], [0.5, 0.25, 0.1], [0.55, 0.2, 0.15]])
    np.save(tmp_path / "cloud.npy", cloud)
    half = np.sqrt(0.5)
    (tmp_path / "scene.toml").write_text(f"""
[[box]]
center = [0.5, 0.0, -0.01]
size = [1.0, 0.8, 0.02]
orientation = [{half}, 0, 0, {half}]
name = "table"
[[sphere]]
center = [0.4, 0.3, 0.5]
radius = 0.1
[[capsule]]
a = [0.3, -0.3, 0.2]
b = [0.3, -0.1, 0.8]
radius = 0.05
[[cylinder]]
center = [0.6, 0.0, 0.3]
radius = 0.04
length = 0.4
orientation = [{half}, {half}, 0, 0]
[points]
file = "cloud.npy"
radius = 0.01
""")
    served = []
    monkeypatch.setattr(Viewer, "serve", lambda self: (served.append(self), self.server.stop()))
    code, _, stderr = run_cli("view", solve_files / "solve.h5", "--scene", tmp_path / "scene.toml", "--no-open",
                              "--port", free_port())
    assert code == 0, stderr
    box, sphere, capsule_h, cylinder, points = served[0].obstacle_handles
    np.testing.assert_allclose(box.dimensions, [1.0, 0.8, 0.02])
    np.testing.assert_allclose(box.position, [0.5, 0.0, -0.01])
    np.testing.assert_allclose(box.wxyz, [half, 0, 0, half])
    assert sphere.radius == pytest.approx(0.1)
    np.testing.assert_allclose(sphere.position, [0.4, 0.3, 0.5])
    # The capsule's surface lies at its radius from the segment a-b.
    R = quat_to_matrix(np.asarray(capsule_h.wxyz))
    verts = np.asarray(capsule_h.vertices) @ R.T + np.asarray(capsule_h.position)
    a, b = np.array([0.3, -0.3, 0.2]), np.array([0.3, -0.1, 0.8])
    t = np.clip((verts - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
    np.testing.assert_allclose(np.linalg.norm(verts - a - t[:, None] * (b - a), axis=1), 0.05, atol=1e-6)
    assert (cylinder.radius, cylinder.height) == pytest.approx((0.04, 0.4))
    np.testing.assert_allclose(quat_to_matrix(np.asarray(cylinder.wxyz))[:, 2], [0, -1, 0], atol=1e-12)  # z -> -y
    np.testing.assert_allclose(points.points, cloud, atol=1e-6)
    assert points.point_size == pytest.approx(0.02)
    assert "nothing to check" in served[0].contact_text.content    # the built-in Panda has no geometry
