"""Scenes: each shape into the kernels' arrays, point clouds from files, one-line errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tinode import TinodeError
from tinode.kernels.distance import BOX, CAPSULE, CYLINDER, SPHERE
from tinode.scene import Scene, as_scene, load_scene, scene_from_description

SCENE = """
[[box]]
center = [0.5, 0.0, -0.01]
size = [1.0, 1.0, 0.02]
orientation = [1, 0, 0, 0]

[[box]]
name = "shelf"
center = [0.6, 0.2, 0.4]
size = [0.3, 0.4, 0.02]
orientation = [0.9238795325112867, 0.0, 0.0, 0.3826834323650898]

[[sphere]]
center = [0.4, 0.3, 0.5]
radius = 0.1

[[capsule]]
a = [0.3, -0.3, 0.2]
b = [0.3, -0.1, 0.8]
radius = 0.05

[[cylinder]]
center = [0.6, 0.2, 0.3]
radius = 0.04
length = 0.3
"""


def _write(tmp_path, text, name="scene.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _rotate(q, v):
    """v rotated by the unit quaternion q = (w, x, y, z)."""
    w, u = q[0], np.asarray(q[1:])
    v = np.asarray(v, dtype=np.float64)
    return v + 2 * w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))


def test_each_shape_into_arrays(tmp_path):
    scene = load_scene(_write(tmp_path, SCENE))
    assert len(scene) == 5 and not scene.empty
    assert scene.types.dtype == np.int32 and scene.sizes.dtype == np.float64 and scene.poses.dtype == np.float64
    assert scene.types.tolist() == [BOX, BOX, SPHERE, CAPSULE, CYLINDER]
    assert scene.names == ("box 1", "shelf", "sphere 1", "capsule 1", "cylinder 1")
    np.testing.assert_allclose(scene.sizes[0], [0.5, 0.5, 0.01])             # half extents
    np.testing.assert_allclose(scene.poses[0], [0.5, 0.0, -0.01, 1, 0, 0, 0])
    np.testing.assert_allclose(scene.sizes[1], [0.15, 0.2, 0.01])
    np.testing.assert_allclose(scene.poses[1, 3:], [math.cos(math.pi / 8), 0, 0, math.sin(math.pi / 8)])
    np.testing.assert_allclose(scene.sizes[2], [0.1, 0, 0])
    np.testing.assert_allclose(scene.poses[2], [0.4, 0.3, 0.5, 1, 0, 0, 0])
    np.testing.assert_allclose(scene.sizes[4], [0.04, 0.15, 0])               # radius, half length
    np.testing.assert_allclose(scene.poses[4], [0.6, 0.2, 0.3, 1, 0, 0, 0])


@pytest.mark.parametrize("a, b", [
    ([0.3, -0.3, 0.2], [0.3, -0.1, 0.8]),
    ([0, 0, 0], [0, 0, 1]),                   # along +z: identity
    ([0, 0, 1], [0, 0, 0]),                   # along -z: half a turn
    ([0, 0, 1], [1e-9, 0, 0]),                # nearly -z
    ([1, 2, 3], [-2, 0.5, 3]),                # in a horizontal plane
])
def test_capsule_pose_follows_its_segment(a, b):
    scene = as_scene({"capsule": [{"a": a, "b": b, "radius": 0.05}]})
    a, b = np.array(a, float), np.array(b, float)
    q = scene.poses[0, 3:]
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(scene.poses[0, :3], (a + b) / 2)
    np.testing.assert_allclose(_rotate(q, [0, 0, 1]), (b - a) / np.linalg.norm(b - a), atol=1e-12)
    np.testing.assert_allclose(scene.sizes[0], [0.05, np.linalg.norm(b - a) / 2, 0])


def test_capsule_of_zero_length_and_cylinder_from_ends():
    scene = as_scene({"capsule": {"a": [1, 2, 3], "b": [1, 2, 3], "radius": 0.1},
                      "cylinder": [{"a": [0, 0, 0], "b": [0, 2, 0], "radius": 0.2}]})
    assert scene.types.tolist() == [CAPSULE, CYLINDER]
    np.testing.assert_allclose(scene.sizes[0], [0.1, 0, 0])
    np.testing.assert_allclose(scene.poses[0], [1, 2, 3, 1, 0, 0, 0])
    np.testing.assert_allclose(scene.sizes[1], [0.2, 1.0, 0])
    np.testing.assert_allclose(_rotate(scene.poses[1, 3:], [0, 0, 1]), [0, 1, 0], atol=1e-15)
    # A capsule in the cylinder's form.
    cap = as_scene({"capsule": [{"center": [0, 0, 1], "length": 0.4, "radius": 0.1,
                                 "orientation": [0, 1, 0, 0]}]})
    np.testing.assert_allclose(cap.sizes[0], [0.1, 0.2, 0])
    np.testing.assert_allclose(cap.poses[0], [0, 0, 1, 0, 1, 0, 0])


def test_orientation_is_normalised():
    q = np.array([1.0, 2.0, 3.0, 4.0]) / math.sqrt(30) * (1 + 5e-7)   # within the 1e-6 tolerance
    scene = as_scene({"box": [{"center": [0, 0, 0], "size": [1, 1, 1], "orientation": q.tolist()}]})
    assert np.linalg.norm(scene.poses[0, 3:]) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(scene.poses[0, 3:], np.array([1, 2, 3, 4]) / math.sqrt(30), rtol=1e-12)


# --- point clouds -----------------------------------------------------------------

CLOUD = np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6], [-1.0, 0.0, 2.5]])


def _ply_ascii(points, extra_first=False):
    head = ["ply", "format ascii 1.0", "comment made by hand"]
    if extra_first:
        head += ["element camera 1", "property float fov", "property list uchar int ids"]
    head += [f"element vertex {len(points)}", "property float x", "property float y", "property float z",
             "property uchar red", "element face 1", "property list uchar int vertex_indices", "end_header"]
    body = (["60.0 2 7 8"] if extra_first else []) + [f"{x} {y} {z} 255" for x, y, z in points] + ["3 0 1 2"]
    return ("\n".join(head + body) + "\n").encode()


def _ply_binary(points):
    head = "\n".join(["ply", "format binary_little_endian 1.0", "comment made by hand",
                      "element marker 2", "property list uchar int ids", "property short tag",
                      f"element vertex {len(points)}", "property double x", "property double y",
                      "property double z", "property float confidence",
                      "element face 1", "property list uchar int vertex_indices", "end_header"]) + "\n"
    markers = (np.array([2], "<u1").tobytes() + np.array([5, 6], "<i4").tobytes() + np.array([1], "<i2").tobytes()
               + np.array([0], "<u1").tobytes() + np.array([2], "<i2").tobytes())
    vertex = np.zeros(len(points), dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("confidence", "<f4")])
    vertex["x"], vertex["y"], vertex["z"] = np.asarray(points).T
    face = np.array([3], "<u1").tobytes() + np.array([0, 1, 2], "<i4").tobytes()
    return head.encode() + markers + vertex.tobytes() + face


@pytest.mark.parametrize("fname, writer", [
    ("cloud.npy", lambda p: np.save(p, CLOUD)),
    ("cloud.npy", lambda p: np.save(p, CLOUD.astype(np.float32))),
    ("cloud.npz", lambda p: np.savez(p, CLOUD)),
    ("cloud.npz", lambda p: np.savez(p, colors=np.zeros((3, 3)), points=CLOUD)),
    ("cloud.ply", lambda p: p.write_bytes(_ply_ascii(CLOUD))),
    ("cloud.ply", lambda p: p.write_bytes(_ply_ascii(CLOUD, extra_first=True))),
    ("cloud.ply", lambda p: p.write_bytes(_ply_binary(CLOUD))),
])
def test_points_from_files(tmp_path, fname, writer):
    (tmp_path / "clouds").mkdir()
    writer(tmp_path / "clouds" / fname)
    # The scene file's folder, not the working directory, anchors the relative path.
    path = _write(tmp_path, f'[points]\nfile = "clouds/{fname}"\nradius = 0.01\n')
    scene = load_scene(path)
    assert len(scene) == 3 and (scene.types == SPHERE).all()
    np.testing.assert_allclose(scene.poses[:, :3], CLOUD, rtol=1e-6)
    np.testing.assert_allclose(scene.poses[:, 3:], [[1, 0, 0, 0]] * 3)
    np.testing.assert_allclose(scene.sizes, [[0.01, 0, 0]] * 3)
    assert scene.names == (f"clouds/{fname}[0]", f"clouds/{fname}[1]", f"clouds/{fname}[2]")


def test_several_clouds_named_and_mixed(tmp_path, monkeypatch):
    np.save(tmp_path / "a.npy", CLOUD)
    np.save(tmp_path / "b.npy", CLOUD[:2] + 1)
    np.save(tmp_path / "empty.npy", np.zeros((0, 3)))
    text = ('[[sphere]]\ncenter = [0, 0, 0]\nradius = 0.2\n'
            '[[points]]\nname = "cam"\nfile = "a.npy"\nradius = 0.01\n'
            f'[[points]]\nfile = "{(tmp_path / "b.npy").as_posix()}"\nradius = 0.02\n'
            '[[points]]\nfile = "empty.npy"\nradius = 0.02\n')
    sub = tmp_path / "elsewhere"
    sub.mkdir()
    monkeypatch.chdir(sub)
    scene = load_scene(_write(tmp_path, text))
    assert len(scene) == 6
    assert scene.names[:5] == ("sphere 1", "cam[0]", "cam[1]", "cam[2]", f"{(tmp_path / 'b.npy').as_posix()}[0]")
    np.testing.assert_allclose(scene.sizes[:, 0], [0.2, 0.01, 0.01, 0.01, 0.02, 0.02])


def test_dict_point_files_are_relative_to_the_working_directory(tmp_path, monkeypatch):
    np.save(tmp_path / "cloud.npy", CLOUD)
    monkeypatch.chdir(tmp_path)
    scene = as_scene({"points": {"file": "cloud.npy", "radius": 0.01}})
    np.testing.assert_allclose(scene.poses[:, :3], CLOUD)


def test_from_points_and_concat():
    cloud = Scene.from_points(CLOUD, 0.03)
    assert cloud.names == ("points[0]", "points[1]", "points[2]")
    named = Scene.from_points(CLOUD[:1], 0.03, name="cam")
    assert named.names == ("cam[0]",)
    box = as_scene({"box": [{"center": [0, 0, 0], "size": [1, 2, 3]}]})
    both = box + cloud
    assert isinstance(both, Scene) and len(both) == 4
    assert both.types.tolist() == [BOX, SPHERE, SPHERE, SPHERE]
    assert both.names == ("box 1", "points[0]", "points[1]", "points[2]")
    again = Scene.concat(box, None, cloud)
    np.testing.assert_array_equal(again.poses, both.poses)
    assert Scene.concat().empty and len(Scene()) == 0 and Scene().empty
    assert len(Scene.from_points(np.zeros((0, 3)), 0.1)) == 0
    with pytest.raises(TinodeError, match="radius"):
        Scene.from_points(CLOUD, 0.0)
    with pytest.raises(TinodeError, match="points"):
        Scene.from_points(CLOUD[:, :2], 0.1)
    with pytest.raises(TinodeError, match=r"points: has a non-finite point \(row 1"):
        Scene.from_points([[0, 0, 0], [np.nan, 0, 0]], 0.1)


def test_scene_is_read_only():
    scene = as_scene({"sphere": [{"center": [0, 0, 0], "radius": 0.1}]})
    with pytest.raises(ValueError):
        scene.poses[0, 0] = 1.0
    with pytest.raises(AttributeError):
        scene.names = ()


# --- describe / rebuild ----------------------------------------------------------


def test_describe_round_trip(tmp_path):
    scene = load_scene(_write(tmp_path, SCENE)) + Scene.from_points(CLOUD, 0.01, name="cam")
    text = json.dumps(scene.describe())
    description = json.loads(text)
    assert description["types"][:5] == ["box", "box", "sphere", "capsule", "cylinder"]
    back = scene_from_description(description)
    np.testing.assert_array_equal(back.types, scene.types)
    np.testing.assert_array_equal(back.sizes, scene.sizes)   # exact: JSON floats round-trip
    np.testing.assert_array_equal(back.poses, scene.poses)
    assert back.names == scene.names and back.types.dtype == np.int32
    empty = scene_from_description(json.loads(json.dumps(Scene().describe())))
    assert empty.empty and empty.sizes.shape == (0, 3) and empty.poses.shape == (0, 7)


@pytest.mark.parametrize("edit, needle", [
    (lambda d: d.pop("poses"), "missing key 'poses'"),
    (lambda d: d.update(colour=1), "unknown key 'colour'"),
    (lambda d: d["types"].__setitem__(0, "cone"), "'types'[0]"),
    (lambda d: d["sizes"].__setitem__(0, [1, 2]), "'sizes'"),
    (lambda d: d["poses"][1].__setitem__(3, 2.0), "'poses' row 1"),
    (lambda d: d["names"].pop(), "'names'"),
])
def test_bad_description(edit, needle):
    d = as_scene({"sphere": [{"center": [0, 0, 0], "radius": 0.1}, {"center": [1, 0, 0], "radius": 0.1}]}).describe()
    edit(d)
    with pytest.raises(TinodeError) as info:
        scene_from_description(d)
    assert "scene description" in str(info.value) and needle in str(info.value)


# --- as_scene --------------------------------------------------------------------


def test_as_scene_accepts_each_form(tmp_path):
    path = _write(tmp_path, SCENE)
    from_path = as_scene(path)
    from_str = as_scene(str(path))
    assert len(from_path) == len(from_str) == 5
    assert as_scene(from_path) is from_path
    assert as_scene(None) is None
    from_dict = as_scene({"sphere": [{"center": np.array([0.4, 0.3, 0.5]), "radius": 0.1}]})
    np.testing.assert_array_equal(from_dict.poses, from_path.poses[2:3])
    assert as_scene({}).empty
    json_path = tmp_path / "scene.json"
    json_path.write_text(json.dumps({"sphere": [{"center": [0.4, 0.3, 0.5], "radius": 0.1}]}))
    np.testing.assert_array_equal(as_scene(json_path).poses, from_path.poses[2:3])
    with pytest.raises(TinodeError, match="scene: expected a Scene"):
        as_scene(3)


# --- bad input -------------------------------------------------------------------

BOX_T = '[[box]]\ncenter = [0.5, 0.0, -0.01]\nsize = [1.0, 1.0, 0.02]\n'
SPHERE_T = '[[sphere]]\ncenter = [0.4, 0.3, 0.5]\nradius = 0.1\n'
CAPSULE_T = '[[capsule]]\na = [0.3, -0.3, 0.2]\nb = [0.3, -0.3, 0.8]\nradius = 0.05\n'
CYLINDER_T = '[[cylinder]]\ncenter = [0.6, 0.2, 0.3]\nradius = 0.04\nlength = 0.3\n'
POINTS_T = '[[points]]\nfile = "cloud.npy"\nradius = 0.01\n'


@pytest.mark.parametrize("text, needles", [
    ("[[boxes]]\ncenter = [0, 0, 0]\n", ["unknown shape 'boxes'"]),
    ("box = 3\n", ["'box' must be a table"]),
    ("box = [3]\n", ["[[box]] #1", "expected a table"]),
    (SPHERE_T.replace("radius", "raduis"), ["[[sphere]] #1", "unknown key 'raduis'"]),
    (BOX_T + BOX_T + "colour = 'red'\n", ["[[box]] #2", "unknown key 'colour'"]),
    (BOX_T + BOX_T.replace("size", "name = \"table\"\nsize") + "colour = 1\n",
     ["[[box]] #2 (\"table\")", "'colour'"]),
    (SPHERE_T.replace("center = [0.4, 0.3, 0.5]\n", ""), ["[[sphere]] #1", "missing key 'center'"]),
    (BOX_T + BOX_T.replace("size = [1.0, 1.0, 0.02]\n", ""), ["[[box]] #2", "missing key 'size'"]),
    (CAPSULE_T.replace("b = [0.3, -0.3, 0.8]\n", ""), ["[[capsule]] #1", "missing key 'b'"]),
    (CYLINDER_T.replace("length = 0.3\n", ""), ["[[cylinder]] #1", "missing key 'length'"]),
    (POINTS_T.replace('file = "cloud.npy"\n', ""), ["[[points]] #1", "missing key 'file'"]),
    (POINTS_T.replace("radius = 0.01\n", ""), ["[[points]] #1", "missing key 'radius'"]),
    (BOX_T.replace("[1.0, 1.0, 0.02]", "[1.0, 1.0]"), ["[[box]] #1", "'size' must be a list of 3 numbers"]),
    (BOX_T.replace("[1.0, 1.0, 0.02]", '[1.0, "1", 0.02]'), ["[[box]] #1", "'size' must be a list of 3 numbers"]),
    (BOX_T.replace("[1.0, 1.0, 0.02]", "[1.0, true, 0.02]"), ["[[box]] #1", "'size'"]),
    (BOX_T.replace("[0.5, 0.0, -0.01]", "0.5"), ["[[box]] #1", "'center' must be a list of 3 numbers"]),
    (SPHERE_T.replace("[0.4, 0.3, 0.5]", "[0.4, [0.3], 0.5]"), ["[[sphere]] #1", "'center'"]),
    (SPHERE_T.replace("[0.4, 0.3, 0.5]", "[0.4, nan, 0.5]"), ["[[sphere]] #1", "'center' has a non-finite"]),
    (SPHERE_T.replace("0.1", "inf"), ["[[sphere]] #1", "'radius' must be a finite number"]),
    (SPHERE_T.replace("0.1", "'0.1'"), ["[[sphere]] #1", "'radius' must be a number"]),
    (SPHERE_T.replace("0.1", "0"), ["[[sphere]] #1", "'radius' must be > 0"]),
    (SPHERE_T.replace("0.1", "-0.1"), ["[[sphere]] #1", "'radius' must be > 0"]),
    (CAPSULE_T.replace("0.05", "0.0"), ["[[capsule]] #1", "'radius' must be > 0"]),
    (CYLINDER_T.replace("0.04", "-1"), ["[[cylinder]] #1", "'radius' must be > 0"]),
    (CYLINDER_T.replace("0.3\n", "0.0\n"), ["[[cylinder]] #1", "'length' must be > 0"]),
    (CYLINDER_T.replace("center = [0.6, 0.2, 0.3]\n", "a = [0, 0, 0]\nb = [0, 0, 0]\n")
     .replace("length = 0.3\n", ""), ["[[cylinder]] #1", "'a' and 'b' coincide"]),
    (CAPSULE_T + "length = 0.2\n", ["[[capsule]] #1", "'length' given with 'a'"]),
    (POINTS_T.replace("0.01", "0"), ["[[points]] #1", "'radius' must be > 0"]),
    (BOX_T.replace("[1.0, 1.0, 0.02]", "[1.0, 0.0, 0.02]"), ["[[box]] #1", "'size' must be > 0"]),
    (BOX_T.replace("[1.0, 1.0, 0.02]", "[1.0, -1.0, 0.02]"), ["[[box]] #1", "'size' must be > 0"]),
    (BOX_T + "orientation = [1, 0, 0, 1]\n", ["[[box]] #1", "'orientation' must be a unit quaternion"]),
    (BOX_T + "orientation = [0, 0, 0, 0]\n", ["[[box]] #1", "'orientation' must be a unit quaternion"]),
    (BOX_T + "orientation = [1, 0, 0]\n", ["[[box]] #1", "'orientation' must be a list of 4 numbers"]),
    (BOX_T + "orientation = [1, 0, 0, nan]\n", ["[[box]] #1", "'orientation' has a non-finite"]),
    (CYLINDER_T + "orientation = [0.7071, 0.7071, 0, 0]\n", ["[[cylinder]] #1", "'orientation'"]),
    (SPHERE_T + "name = 3\n", ["[[sphere]] #1", "'name' must be a non-empty string"]),
    (SPHERE_T + "name = ''\n", ["[[sphere]] #1", "'name'"]),
    ("[sphere]\ncenter = [0, 0, 0]\nradius = -1\n", ["[sphere]:", "'radius'"]),
    (BOX_T + "size = = 3\n", ["not valid TOML", "line 4"]),
    (POINTS_T.replace("cloud.npy", "missing.npy"), ["[[points]] #1", "'file'", "missing.npy", "no such file"]),
    (POINTS_T.replace("cloud.npy", "cloud.xyz"), ["[[points]] #1", "'file' must be a .npy, .npz or .ply"]),
    (POINTS_T.replace('"cloud.npy"', "3"), ["[[points]] #1", "'file' must be a file name"]),
    (POINTS_T.replace("cloud.npy", "bad.npy"), ["[[points]] #1", "'file'", "bad.npy", "cannot read: not a .npy file"]),
    (POINTS_T.replace("cloud.npy", "flat.npy"), ["[[points]] #1", "'file'", "flat.npy", "has shape (4, 2), not (N, 3)"]),
    (POINTS_T.replace("cloud.npy", "nan.npy"), ["[[points]] #1", "'file'", "nan.npy", "non-finite point (row 1; 1 of 2)"]),
    (POINTS_T.replace("cloud.npy", "text.npy"), ["[[points]] #1", "'file'", "text.npy", "has dtype <U1, not numbers"]),
    (POINTS_T.replace("cloud.npy", "two.npz"), ["[[points]] #1", "'file'", "two.npz", "'points'"]),
    (POINTS_T.replace("cloud.npy", "bad.npz"), ["[[points]] #1", "'file'", "bad.npz", "cannot read: not a .npz file"]),
    (POINTS_T.replace("cloud.npy", "big.ply"), ["[[points]] #1", "'file'", "big.ply", "binary_big_endian"]),
    (POINTS_T.replace("cloud.npy", "short.ply"), ["[[points]] #1", "'file'", "short.ply", "ends before"]),
    (POINTS_T.replace("cloud.npy", "noz.ply"), ["[[points]] #1", "'file'", "noz.ply", "no property 'z'"]),
    (POINTS_T.replace("cloud.npy", "junk.ply"), ["[[points]] #1", "'file'", "junk.ply", "not a PLY file"]),
    (POINTS_T.replace("cloud.npy", "nanply.ply"), ["[[points]] #1", "'file'", "nanply.ply", "non-finite point (row 2; 1 of 3)"]),
    (POINTS_T.replace("radius", 'name = "cam"\nradius').replace("cloud.npy", "flat.npy"),
     ["[[points]] #1 (\"cam\")", "'file'"]),
])
def test_bad_scenes_name_file_entry_and_key(tmp_path, text, needles):
    np.save(tmp_path / "cloud.npy", CLOUD)
    (tmp_path / "bad.npy").write_bytes(b"not an npy file")
    np.save(tmp_path / "flat.npy", np.zeros((4, 2)))
    np.save(tmp_path / "nan.npy", np.array([[0, 0, 0], [0, np.inf, 0]]))
    np.save(tmp_path / "text.npy", np.array([["a", "b", "c"]]))
    np.savez(tmp_path / "two.npz", first=CLOUD, second=CLOUD)
    (tmp_path / "bad.npz").write_bytes(b"PK not a zip")
    (tmp_path / "big.ply").write_bytes(_ply_binary(CLOUD).replace(b"binary_little_endian", b"binary_big_endian"))
    (tmp_path / "short.ply").write_bytes(_ply_binary(CLOUD)[:-30])
    (tmp_path / "noz.ply").write_bytes(_ply_ascii(CLOUD).replace(b"property float z", b"property float w"))
    (tmp_path / "junk.ply").write_bytes(b"hello\n")
    (tmp_path / "nanply.ply").write_bytes(_ply_ascii(CLOUD).replace(b"-1.0 0.0 2.5", b"-1.0 nan 2.5"))
    path = _write(tmp_path, text)
    with pytest.raises(TinodeError) as info:
        load_scene(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{path}: "), message
    for needle in needles:
        assert needle in message, message


def test_missing_scene_file(tmp_path):
    with pytest.raises(TinodeError, match="no such file"):
        load_scene(tmp_path / "nope.toml")


@pytest.mark.parametrize("doc, needles", [
    ({"sphere": [{"center": [0, 0, 0], "raduis": 0.1}]}, ["[[sphere]] #1", "unknown key 'raduis'"]),
    ({"cone": []}, ["unknown shape 'cone'"]),
    ({"box": [{"center": [0, 0, 0], "size": np.array([1.0, 2.0])}]}, ["[[box]] #1", "'size'"]),
    ({"capsule": {"a": [0, 0, 0], "b": [0, 0, 1], "radius": 0, "name": "arm"}}, ['[capsule] ("arm")', "'radius'"]),
    (["sphere"], ["expected a Scene, a scene file's path or a dict"]),
])
def test_bad_dicts_are_named_scene(doc, needles):
    with pytest.raises(TinodeError) as info:
        as_scene(doc)
    message = str(info.value)
    assert "\n" not in message and message.startswith("scene: "), message
    for needle in needles:
        assert needle in message, message
