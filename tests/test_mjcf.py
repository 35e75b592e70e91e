"""MJCF robots: FK and Jacobians against MuJoCo's own kinematics, MJCF twins of URDFs, the collision geometry
and pair exclusions MuJoCo implies, and one-line errors for what tinode refuses."""

from __future__ import annotations

import re

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="the [mjcf] extra is not installed (pip install 'tinode[mjcf]')")

import tinode  # noqa: E402
from conftest import REPO, assert_one_line_error, run_cli, upstream  # noqa: E402
from tinode.mjcf import mjcf_exclusions, mjcf_to_urdf, rpy_of  # noqa: E402
from tinode.robot import robot_from_description, robot_from_urdf  # noqa: E402

# Everything the translation must get right at once: <default> classes (childclass too), degrees, a body
# turned by a quaternion and by euler angles, an unlimited hinge (continuous), a hinge with a ref, two
# joints in one body with anchors off the body origin, a slide joint with a ref, bodies joined without a
# joint, a site as end effector, a floor, a loose object on a free joint.
ARM = """<mujoco model="arm">
  <compiler angle="degree"/>
  <default>
    <joint axis="0 1 0" range="-90 90"/>
    <geom contype="1" conaffinity="1"/>
    <default class="wrist">
      <joint axis="1 0 0" range="-170 170"/>
      <geom type="capsule" size="0.02 0.05"/>
    </default>
    <default class="visual"><geom contype="0" conaffinity="0" group="2"/></default>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1"/>
    <body name="base" pos="0 0 0.1" euler="0 0 30">
      <geom name="plinth" type="cylinder" size="0.05 0.05"/>
      <body name="link1" pos="0 0 0.1">
        <joint name="yaw" axis="0 0 1" limited="false"/>
        <geom name="column" type="box" size="0.02 0.03 0.1" pos="0 0 0.1"/>
        <body name="link2" pos="0.05 0 0.2" quat="0.9 0.1 0.2 0.3">
          <joint name="pitch" pos="0.01 0.02 -0.03" ref="10"/>
          <joint name="roll" axis="1 1 0" pos="0 0.05 0"/>
          <geom name="knob" type="ellipsoid" size="0.02 0.03 0.04"/>
          <geom name="shell" class="visual" type="sphere" size="0.2"/>
          <body name="link3" pos="0 0 0.2" euler="90 0 0">
            <body name="link4" pos="0.1 0 0" childclass="wrist">
              <joint name="twist" pos="0 0 0.01"/>
              <joint name="extend" type="slide" axis="0 0 1" range="-0.1 0.2" ref="0.05"/>
              <geom name="finger" contype="2" conaffinity="2"/>
              <site name="tool" pos="0.03 0 0.05" euler="10 20 30"/>
            </body>
          </body>
        </body>
        <body name="side" pos="0 0.1 0.05" euler="0 90 0">
          <joint name="side_hinge" axis="0 0 1" range="-45 45"/>
          <geom name="side_box" type="box" size="0.01 0.01 0.01"/>
        </body>
      </body>
    </body>
    <body name="cube" pos="1 0 0"><freejoint/><geom type="box" size="0.1 0.1 0.1"/></body>
  </worldbody>
  <contact><exclude body1="base" body2="side"/></contact>
</mujoco>
"""

# A floating base: the chain starts at the torso below its free joint.
FLOATING = """<mujoco model="floating">
  <compiler angle="radian"/>
  <worldbody>
    <body name="torso" pos="0 0 1">
      <freejoint name="root"/>
      <geom type="sphere" size="0.1"/>
      <body name="upper" pos="0.1 0 0" quat="0.7 0 0.7 0">
        <joint name="shoulder_a" axis="0 0 1" range="-2 2"/>
        <joint name="shoulder_b" axis="0 1 0" range="-2 2" pos="0 0 0.02"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
        <body name="lower" pos="0.3 0 0">
          <joint name="elbow" axis="0 1 0"/>
          <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
          <site name="hand" pos="0.3 0 0"/>
        </body>
      </body>
      <body name="head" pos="0 0 0.2">
        <joint name="neck" type="ball"/>
        <geom type="sphere" size="0.05"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def _quat_matrix(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _frame(m, d, name):
    """(position, rotation, 6 x nv Jacobian) of a body or site of MuJoCo's data, world frame."""
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
    if b >= 0:
        mujoco.mj_jacBody(m, d, jp, jr, b)
        return d.xpos[b].copy(), d.xmat[b].reshape(3, 3).copy(), np.vstack([jp, jr])
    s = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
    assert s >= 0, name
    mujoco.mj_jacSite(m, d, jp, jr, s)
    return d.site_xpos[s].copy(), d.site_xmat[s].reshape(3, 3).copy(), np.vstack([jp, jr])


def _mujoco_fk(m, robot, q, rng, base=None):
    """MuJoCo's poses (N, n_ee, 4, 4) and Jacobians (N, n_ee, 6, dof) of ``q`` in the robot's base frame,
    every joint not on the chain (free joints among them) at a random value."""
    d = mujoco.MjData(m)
    base = base or robot.base
    jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in robot.joint_names]
    cols = [m.jnt_dofadr[j] for j in jid]
    poses = np.zeros((len(q), robot.n_ee, 4, 4))
    jacs = np.zeros((len(q), robot.n_ee, 6, robot.dof))
    for i, row in enumerate(q):
        d.qpos[:] = m.qpos0
        for j in range(m.njnt):
            a, kind = m.jnt_qposadr[j], m.jnt_type[j]
            if kind == mujoco.mjtJoint.mjJNT_FREE:
                quat = rng.normal(size=4)
                d.qpos[a:a + 7] = np.concatenate([rng.normal(size=3), quat / np.linalg.norm(quat)])
            elif kind == mujoco.mjtJoint.mjJNT_BALL:
                quat = rng.normal(size=4)
                d.qpos[a:a + 4] = quat / np.linalg.norm(quat)
        for k, j in enumerate(jid):
            d.qpos[m.jnt_qposadr[j]] = row[k]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        pb, Rb, _ = _frame(m, d, base) if base != "world" else (np.zeros(3), np.eye(3), None)
        for e, name in enumerate(robot.ee_links):
            p, R, J = _frame(m, d, name)
            poses[i, e, :3, :3] = Rb.T @ R
            poses[i, e, :3, 3] = Rb.T @ (p - pb)
            poses[i, e, 3, 3] = 1
            jacs[i, e, :3] = Rb.T @ J[:3, cols]
            jacs[i, e, 3:] = Rb.T @ J[3:, cols]
    return poses, jacs


def _assert_matches_mujoco(path, robot, rng, q=None, tol=1e-9):
    m = mujoco.MjModel.from_xml_path(str(path))
    q = robot.uniform(64, rng) if q is None else q
    poses, jac = robot.fk_jacobian(q)
    want, want_jac = _mujoco_fk(m, robot, q, rng)
    np.testing.assert_allclose(poses[..., :3], want[..., :3, 3], rtol=0, atol=tol)
    got_R = np.array([[_quat_matrix(p[3:]) for p in row] for row in poses])
    np.testing.assert_allclose(got_R, want[..., :3, :3], rtol=0, atol=tol)
    np.testing.assert_allclose(jac, want_jac, rtol=0, atol=tol)


def test_arm_fk_and_jacobians_equal_mujocos(tmp_path, rng):
    path = _write(tmp_path, "arm.xml", ARM)
    robot = tinode.load_robot(path, ee=["tool", "link2", "side"])
    assert robot.joint_names == ("yaw", "pitch", "roll", "twist", "extend", "side_hinge")  # MuJoCo's qpos order
    assert robot.joint_types == ("revolute",) * 4 + ("prismatic", "revolute")
    # <compiler angle="degree"> and the defaults: ranges in radians, the childclass's own range.
    np.testing.assert_allclose(robot.lower, [-np.pi, -np.pi / 2, -np.pi / 2, -np.radians(170), -0.1, -np.pi / 4])
    np.testing.assert_allclose(robot.upper, [np.pi, np.pi / 2, np.pi / 2, np.radians(170), 0.2, np.pi / 4])
    assert 'name="yaw" type="continuous"' in robot.urdf_text
    assert robot.base == "world" and robot.ee_links == ("tool", "link2", "side")
    _assert_matches_mujoco(path, robot, rng)
    # A continuous joint beyond one turn, and a base of its own.
    q = robot.uniform(8, rng)
    q[:, 0] = np.linspace(-9, 9, 8)
    _assert_matches_mujoco(path, robot, rng, q)
    _assert_matches_mujoco(path, tinode.load_robot(path, ee="tool", base="link2"), rng)


def test_a_free_base_starts_the_chain_below_it(tmp_path, rng):
    path = _write(tmp_path, "floating.xml", FLOATING)
    m = mujoco.MjModel.from_xml_path(str(path))
    made = mjcf_to_urdf(m, ee="hand", where="floating.xml")
    assert made.base == "torso" and any("free joint 'root'" in n for n in made.notes)
    robot = tinode.load_robot(path, ee="hand")
    assert robot.base == "torso" and robot.joint_names == ("shoulder_a", "shoulder_b", "elbow")
    assert robot.joint_types == ("revolute", "revolute", "revolute")  # elbow unlimited: continuous
    _assert_matches_mujoco(path, robot, rng)       # the free joint anywhere: poses relative to the torso


def test_defaults_and_degree_units_mean_what_mujoco_says(tmp_path, rng):
    text = """<mujoco><compiler angle="degree" eulerseq="zyx"/>
      <default><default class="bend"><joint axis="0 1 0" range="-30 60" ref="15"/></default></default>
      <worldbody><body name="a" euler="20 30 40"><joint class="bend" name="j1"/><geom size="0.01"/>
        <frame pos="0.1 0 0" euler="0 0 90"><body name="b" pos="0 0.2 0"><joint class="bend" name="j2"/>
        <geom size="0.01"/></body></frame></body></worldbody></mujoco>"""
    path = _write(tmp_path, "bend.xml", text)
    robot = tinode.load_robot(path)
    assert robot.ee_links == ("b",)
    np.testing.assert_allclose(robot.lower, np.radians([-30, -30]))
    np.testing.assert_allclose(robot.upper, np.radians([60, 60]))
    _assert_matches_mujoco(path, robot, rng)
    # Kinematics alone (no geom, no inertial), which MuJoCo refuses for want of masses, loads the same.
    bare = tinode.load_robot(_write(tmp_path, "bare.xml", re.sub(r'<geom size="0.01"/>', "", text)))
    q = robot.uniform(16, rng)
    np.testing.assert_array_equal(bare.fk(q), robot.fk(q))


@pytest.mark.parametrize("name", ["panda", "arm7_wide"])
def test_a_urdf_compiled_by_mujoco_has_the_urdfs_fk(name, rng):
    """MuJoCo's compile of a URDF, read back through MJCF, is the same robot to rounding."""
    path = REPO / ("robots/panda.urdf" if name == "panda" else "examples/arm7_wide.urdf")
    urdf = path.read_text()
    ours = robot_from_urdf(urdf, ee="panda_hand" if name == "panda" else "tool_frame")
    m = mujoco.MjModel.from_xml_string(_mujoco_ready(urdf))
    made = mjcf_to_urdf(m, ee=ours.ee_links[0], base=ours.base)
    twin = robot_from_urdf(made.urdf_text, ee=list(made.ee_links), base=made.base)
    assert twin.joint_names == ours.joint_names
    np.testing.assert_allclose(twin.lower, ours.lower, rtol=0, atol=1e-12)
    np.testing.assert_allclose(twin.upper, ours.upper, rtol=0, atol=1e-12)
    q = ours.uniform(64, rng)
    np.testing.assert_allclose(twin.fk(q), ours.fk(q), rtol=0, atol=1e-12)


def _mujoco_ready(urdf: str) -> str:
    """A URDF MuJoCo compiles with every link kept: mesh elements dropped, static bodies not fused,
    massless links given a token mass."""
    urdf = re.sub(r"<(visual|collision)>.*?</\1>", "", urdf, flags=re.S)
    extra = ('<mujoco><compiler fusestatic="false" discardvisual="false" boundmass="0.001" '
             'boundinertia="1e-6"/></mujoco>')
    return re.sub(r"(<robot[^>]*>)", r"\1" + extra, urdf, count=1)


@pytest.mark.parametrize("source", ["panda", "upstream"])
def test_an_mjcf_twin_file_gives_the_urdfs_fk(source, tmp_path, rng):
    """The twin MuJoCo writes (mj_saveLastXML) prints six significant digits, so it is the URDF's robot to
    that; to MuJoCo's own FK of the twin it is exact."""
    path = REPO / "robots/panda.urdf" if source == "panda" else upstream("panda_arm.urdf")
    urdf = path.read_text()
    src = _write(tmp_path, "src.urdf", _mujoco_ready(urdf))
    mujoco.mj_saveLastXML(str(tmp_path / "twin.xml"), mujoco.MjModel.from_xml_path(str(src)))
    ours = robot_from_urdf(urdf, ee="panda_hand", base="panda_link0")
    twin = tinode.load_robot(tmp_path / "twin.xml", ee="panda_hand", base="panda_link0")
    assert twin.joint_names == ours.joint_names
    np.testing.assert_allclose(twin.lower, ours.lower, rtol=0, atol=1e-6)
    q = ours.uniform(64, rng)
    np.testing.assert_allclose(twin.fk(q), ours.fk(q), rtol=0, atol=1e-5)
    _assert_matches_mujoco(tmp_path / "twin.xml", twin, rng)


def _rpy_matrix(r, p, y):
    """URDF's rpy: Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def test_rpy_is_exact_at_and_near_gimbal_lock(rng):
    for _ in range(2000):
        r, y = rng.uniform(-np.pi, np.pi, 2)
        p = (np.pi / 2 - 10.0 ** rng.uniform(-17, 0)) * rng.choice([-1, 1])
        u, _, vt = np.linalg.svd(_rpy_matrix(r, p, y))
        R = u @ vt
        np.testing.assert_allclose(_rpy_matrix(*rpy_of(R)), R, rtol=0, atol=1e-14)


def test_collision_geometry_and_mujocos_exclusions(tmp_path):
    from tinode.collision import SHAPE_NAMES, build_collision_model

    path = _write(tmp_path, "arm.xml", ARM)
    robot = tinode.load_robot(path, ee=["tool", "side"])
    text = robot.urdf_text
    assert '<capsule radius="0.02" length="0.1"/>' in text          # MuJoCo's half length, doubled
    assert '<box size="0.04 0.06 0.2"/>' in text                     # half sizes, doubled
    assert '<cylinder radius="0.05" length="0.1"/>' in text
    assert '<sphere radius="0.04"/>' in text                         # the ellipsoid's bounding sphere
    assert "shell" not in text and "floor" not in text               # visual-only geoms, planes: not read
    assert robot.source["unread"] == ["floor (plane)"]
    excluded = {(a, b): why for a, b, why in mjcf_exclusions(robot)}
    assert excluded[("link1", "link2")] == "mjcf-parent"   # two joints apart, but MuJoCo's parent and child
    assert excluded[("link2", "link4")] == "mjcf-parent"   # link3 is welded to link2
    assert excluded[("base", "side")] == "mjcf-exclude"
    assert excluded[("link4", "side")] == "mjcf-contype"   # contype 2 meets conaffinity 1 nowhere
    assert ("base", "link1") not in excluded                # MuJoCo filters no parent welded to the world
    model = build_collision_model(robot, samples=50)
    shapes = {SHAPE_NAMES[int(t)] for t in model.geom_type}
    assert shapes == {"sphere", "capsule", "box", "cylinder"}


def test_a_mesh_geom_is_bounded_by_mujocos_box(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    mesh = trimesh.creation.box(extents=(0.2, 0.1, 0.4))
    mesh.apply_translation((0.3, 0, 0))
    mesh.export(tmp_path / "part.stl")
    text = """<mujoco><asset><mesh name="part" file="part.stl"/></asset><worldbody>
      <body name="a"><joint name="j" axis="0 0 1" range="-1 1"/><geom type="mesh" mesh="part"/></body>
      </worldbody></mujoco>"""
    robot = tinode.load_robot(_write(tmp_path, "mesh.xml", text))
    match = re.search(r'<origin xyz="([^"]+)"[^>]*/><geometry><box size="([^"]+)"/>', robot.urdf_text)
    assert match is not None, robot.urdf_text
    np.testing.assert_allclose([float(v) for v in match.group(1).split()], [0.3, 0, 0], atol=1e-9)
    np.testing.assert_allclose(sorted(float(v) for v in match.group(2).split()), [0.1, 0.2, 0.4], atol=1e-9)


def test_visual_meshes_are_placed_as_mujoco_places_them(tmp_path):
    """The viewer's meshes: the file MuJoCo read (meshdir joined in), scaled, with MuJoCo's recentring
    undone, so its vertices land where MuJoCo's compiled ones do."""
    trimesh = pytest.importorskip("trimesh")
    import io

    import yourdfpy

    (tmp_path / "assets").mkdir()
    mesh = trimesh.creation.box(extents=(0.2, 0.1, 0.4))
    turn = trimesh.transformations.rotation_matrix(0.5, [1, 2, 3])
    turn[:3, 3] = (0.3, 0.1, -0.2)
    mesh.apply_transform(turn)
    mesh.export(tmp_path / "assets" / "part.stl")
    text = """<mujoco><compiler meshdir="assets"/><asset><mesh name="part" file="part.stl" scale="2 2 2"/></asset>
      <worldbody><body name="a"><joint name="j" axis="0 0 1" range="-1 1"/>
      <geom type="mesh" mesh="part" pos="1 0 0" euler="0 0 0.3"/></body></worldbody></mujoco>"""
    path = _write(tmp_path, "mesh.xml", text)
    robot = tinode.load_robot(path)
    urdf = yourdfpy.URDF.load(io.BytesIO(re.sub(r"<collision>.*?</collision>", "", robot.urdf_text).encode()),
                              mesh_dir=str(tmp_path), load_meshes=False, build_scene_graph=False)
    visual = urdf.link_map["a"].visuals[0]
    assert visual.geometry.mesh.filename == "assets/part.stl"
    verts = trimesh.load(tmp_path / "assets" / "part.stl", force="mesh").vertices * visual.geometry.mesh.scale
    ours = verts @ visual.origin[:3, :3].T + visual.origin[:3, 3]
    m = mujoco.MjModel.from_xml_path(str(path))
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, m.geom_quat[0])
    theirs = m.mesh_vert @ R.reshape(3, 3).T + m.geom_pos[0]
    np.testing.assert_allclose(np.sort(ours, axis=0), np.sort(theirs, axis=0), atol=1e-6)  # float32 vertices


def test_the_model_file_keeps_the_mjcf_text(tmp_path):
    path = _write(tmp_path, "arm.xml", ARM)
    robot = tinode.load_robot(path, ee="tool")
    assert robot.source["format"] == "mjcf" and robot.source["file"] == "arm.xml"
    assert "<mujoco" in robot.source["text"] and 'name="tool"' in robot.source["text"]
    stored = robot.describe()
    again = robot_from_description(stored, "m.tinode")
    assert again.source == robot.source and again.fingerprint == robot.fingerprint
    # The URDF alone rebuilds the same robot (no MuJoCo needed downstream).
    rebuilt = robot_from_urdf(robot.urdf_text, ee=list(robot.ee_links), base=robot.base)
    np.testing.assert_array_equal(rebuilt.chain.node_float, robot.chain.node_float)


def test_cli_fk_of_an_mjcf_site(tmp_path, rng):
    path = _write(tmp_path, "arm.xml", ARM)
    robot = tinode.load_robot(path, ee="tool")
    q = robot.uniform(5, rng)
    src = tmp_path / "q.csv"
    src.write_text(",".join(robot.joint_names) + "\n" + "".join(",".join(repr(float(v)) for v in row) + "\n"
                                                                 for row in q))
    code, stdout, _ = run_cli("fk", path, src, "--ee", "tool", "-o", tmp_path / "p.csv")
    assert code == 0
    values = np.loadtxt(tmp_path / "p.csv", delimiter=",", skiprows=1)
    want, _ = _mujoco_fk(mujoco.MjModel.from_xml_path(str(path)), robot, q, rng)
    np.testing.assert_allclose(values[:, :3], want[:, 0, :3, 3], atol=1e-12)


@pytest.mark.parametrize("text,args,needles", [
    ("<mujoco><worldbody><body><joint foo='1'/></body></worldbody></mujoco>", [],
     ["bad.xml", "MuJoCo cannot compile it", "unrecognized attribute: 'foo'", "line 1"]),
    ("<mujoco><include file='missing.xml'/></mujoco>", [], ["bad.xml", "missing.xml"]),
    (ARM, ["--ee", "nowhere"], ["'nowhere' is neither a body nor a site", "sites: tool"]),
    (FLOATING, ["--ee", "head"], ["joint 'neck'", "ball joint", "'torso' to 'head'"]),
    (FLOATING, ["--ee", "hand", "--base", "world"], ["joint 'root'", "free joint"]),
    (FLOATING, ["--ee", "hand", "--base", "elsewhere"], ["unknown base body 'elsewhere'"]),
    (ARM, ["--xacro-arg", "a:=1"], ["--xacro-arg", "not a .xacro file"]),
])
def test_bad_mjcf_input_is_one_line_and_writes_nothing(tmp_path, text, args, needles):
    path = _write(tmp_path, "bad.xml", text)
    src = _write(tmp_path, "q.csv", "yaw\n0\n")
    out = tmp_path / "out.csv"
    code, _, err = run_cli("fk", path, src, *args, "-o", out)
    assert_one_line_error(code, err, *needles)
    assert not out.exists()


def test_train_refuses_a_ball_joint_before_any_work(tmp_path):
    path = _write(tmp_path, "floating.xml", FLOATING)
    out = tmp_path / "m.tinode"
    code, _, err = run_cli("train", path, "--ee", "head", "--steps", "1", "-o", out)
    assert_one_line_error(code, err, "joint 'neck'", "ball joint")
    assert not out.exists()
