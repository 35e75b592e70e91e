"""The collision model, its pair rule, and collision-free solves, judged by an independent checker (yourdfpy + coal)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import assert_one_line_error, run_cli, upstream

coal = pytest.importorskip(
    "coal", reason="coal, the independent distance reference, is not installed: pip install -e .[test]")

from bench.collision_reference import Checker  # noqa: E402
from tinode.collision import (build_collision_model, collision_from_description, collision_set,  # noqa: E402
                              read_srdf, rest_configuration, to_srdf)
from tinode.errors import TinodeError  # noqa: E402
from tinode.kernels.collision import min_distance, pair_distances  # noqa: E402


def _names(model, pairs):
    return [(model.links[a], model.links[b]) for a, b in pairs]


def test_geometry_read_from_the_urdf(panda_geometry):
    _, model = panda_geometry
    # The *_sc links carry the primitives; the mesh elements name absent files and are left unchecked.
    assert all(link.endswith("_sc") for link in model.links)
    assert len(model.links) == 8 and model.n_geoms == 30
    assert {link for link, _ in model.unchecked} >= {f"panda_link{k}" for k in range(8)}
    assert all(why.startswith("mesh meshes/collision/") for _, why in model.unchecked)


def test_pairs_follow_the_rule_by_an_independent_check(panda_model, panda_geometry):
    urdf, model = panda_geometry
    text = urdf.read_text()
    checker = Checker(text, panda_model.robot.joint_names, panda_model.robot.base)
    reasons = {(a, b): why for a, b, why in model.disabled}
    # Adjacent: the sub-links of consecutive arm links.
    adjacent = {(f"panda_link{k}_sc", f"panda_link{k + 1}_sc") for k in range(7)}
    assert {p for p, why in reasons.items() if why == "adjacent"} == adjacent
    # 'default' is exactly the non-adjacent pairs coal finds touching at the zero configuration.
    candidates = [(a, b) for i, a in enumerate(model.links) for b in model.links[i + 1:] if (a, b) not in adjacent]
    zero = checker.pair_distances(rest_configuration(panda_model.robot), candidates)[0]
    touching = {p for p, d in zip(candidates, zero) if d <= 0}
    assert touching == {p for p, why in reasons.items() if why == "default"}
    assert touching >= {("panda_link1_sc", "panda_link3_sc")}
    checked = set(_names(model, model.pairs))
    assert checked == set(candidates) - set(reasons)


def test_distances_match_coal_on_random_configurations(panda_model, panda_geometry, rng):
    urdf, model = panda_geometry
    text = urdf.read_text()
    robot = panda_model.robot
    cset = collision_set(robot, model).cset
    q = robot.uniform(40, rng)
    ours = np.stack([pair_distances(cset, q)[:, (model.geom_link[cset.pairs[:, 0]] == a)
                                          & (model.geom_link[cset.pairs[:, 1]] == b)].min(axis=1)
                     for a, b in model.pairs], axis=1)
    ref = Checker(text, robot.joint_names, robot.base).pair_distances(q, _names(model, model.pairs))
    apart = ref > 1e-4
    assert apart.sum() > 100 and (~apart).sum() > 0
    assert np.abs(ours[apart] - ref[apart]).max() < 1e-6
    assert (ours[~apart] <= 1e-9).all()
    # The smallest distance is the least over the pairs.
    assert np.allclose(min_distance(cset, q), ours.min(axis=1), atol=1e-12)


def test_description_round_trip(panda_geometry):
    _, model = panda_geometry
    back = collision_from_description(json.loads(json.dumps(model.describe())), "model")
    assert back.links == model.links and back.disabled == model.disabled
    for field in ("link_origin", "geom_link", "geom_type", "geom_size", "geom_origin", "pairs"):
        assert np.array_equal(getattr(back, field), getattr(model, field))
    broken = model.describe()
    broken["geom_link"] = [99] * len(broken["geom_link"])
    with pytest.raises(TinodeError, match="does not fit"):
        collision_from_description(broken, "model")


def test_srdf_round_trip_and_errors(panda_model, panda_geometry, tmp_path):
    urdf, model = panda_geometry
    text = urdf.read_text()
    path = tmp_path / "panda.srdf"
    path.write_text(to_srdf(model, "panda"))
    assert len(read_srdf(path, model.links)) == len(model.disabled)
    only = build_collision_model(panda_model.robot, text, srdf=path, srdf_only=True)
    # Adjacent pairs are still found by the rule; every other left-out pair came from the SRDF.
    assert {(a, b) for a, b, _ in only.disabled} == {(a, b) for a, b, _ in model.disabled}
    assert {why for *_, why in only.disabled} == {"adjacent", "srdf"}
    bad = tmp_path / "bad.srdf"
    bad.write_text('<robot name="p">\n  <disable_collisions link1="panda_link1_sc" link2="no_such_link"/>\n</robot>\n')
    with pytest.raises(TinodeError, match=r"bad.srdf:2: disable_collisions #1: link2 'no_such_link'"):
        read_srdf(bad, model.links)


def _free_targets(solver, robot, k, rng, scene=None):
    q = robot.uniform(8 * k, rng)
    q = q[solver.clearance(q, "scene" if scene is not None else "self", scene) > 1.0][:k]
    assert len(q) == k
    return robot.fk(q).reshape(k, -1)


def test_solutions_are_free_by_the_independent_check(panda_model, panda_geometry, rng):
    from tinode.solver import IKSolver

    urdf, model = panda_geometry
    text = urdf.read_text()
    robot = panda_model.robot
    solver = IKSolver(panda_model, geometry=model)
    targets = _free_targets(solver, robot, 40, rng)
    res = solver.solve(targets, n=3, seed=1)
    assert res.collision == "self"          # the default where the robot has geometry
    assert res.success.mean() >= 0.97
    ok = res.success.reshape(-1)
    joints = res.joints.reshape(-1, robot.dof)
    assert (res.clearance_mm.reshape(-1)[ok] > 0).all() and res.free.reshape(-1)[ok].all()
    ref = Checker(text, robot.joint_names, robot.base).pair_distances(joints[ok], _names(model, model.pairs))
    assert (ref.min(axis=1) > 0).all()
    assert np.allclose(ref.min(axis=1), res.clearance_mm.reshape(-1)[ok] / 1000, atol=1e-6)
    plain = solver.solve(targets, n=3, seed=1, collision="none")
    assert plain.free is None and plain.clearance_mm is None


def test_refinement_pushes_a_colliding_solution_free(panda_model, panda_geometry, rng):
    """From exact solutions in self-collision, refinement with the hinge lands exact and free nearby.

    Not every one can: about half of these random ones have no free exact solution within
    1.5 rad (a perturbation search finds one for 5 of the 24 the refinement leaves); a solve
    replaces such starts.
    """
    from tinode.solver import IKSolver

    _, model = panda_geometry
    robot = panda_model.robot
    solver = IKSolver(panda_model, geometry=model)
    q = robot.uniform(4000, rng)
    d = solver.clearance(q)
    hit = q[(d < 0) & (d > -20)][:50]        # in collision by up to 2 cm
    targets = robot.fk(hit)
    _, compiled = solver.collision_check("self")
    res = solver.refine(hit, targets, check=(compiled.cset, 0.0))
    assert res.ok.mean() >= 0.45
    assert (solver.clearance(res.q[res.ok]) > 0).all()
    assert np.linalg.norm(res.q[res.ok] - hit[res.ok], axis=1).max() < 1.5
    plain = solver.refine(hit, targets)
    assert plain.ok.all() and (solver.clearance(plain.q) < 0).mean() > 0.9


def test_scene_obstacle_is_avoided(panda_model, panda_geometry, rng):
    from tinode.scene import as_scene
    from tinode.solver import IKSolver

    urdf, model = panda_geometry
    text = urdf.read_text()
    robot = panda_model.robot
    solver = IKSolver(panda_model, geometry=model)
    targets = _free_targets(solver, robot, 20, rng)
    plain = solver.solve(targets, n=2, seed=3)
    # A ball where the elbow of every plain first solution passes: the solve must go round it.
    elbow = robot.joint_frames(plain.joints[0, 0])[3, :3]
    scene = as_scene({"sphere": [{"center": elbow.tolist(), "radius": 0.05}],
                      "box": [{"center": [0.0, 0.0, -0.02], "size": [2.0, 2.0, 0.04]}]})
    res = solver.solve(targets, n=2, seed=3, scene=scene)
    assert res.collision == "scene"
    # The base sits on the table: that pair is left out and said once.
    assert any("table" in note or "box 1" in note for note in solver.notes)
    ok = res.success.reshape(-1)
    assert ok.mean() >= 0.9
    ball = (coal.Sphere(0.05), np.block([[np.eye(3), elbow[:, None]], [np.zeros(3), 1.0]]))
    checker = Checker(text, robot.joint_names, robot.base, scene=[ball])
    moving = [(link, 0) for link in model.links if link != "panda_link0_sc"]
    assert (checker.scene_distances(res.joints.reshape(-1, robot.dof)[ok], moving) > 0).all()
    assert (res.clearance_mm.reshape(-1)[ok] > 0).all()


def test_cli_collisions_prints_the_matrix_and_writes_an_srdf(tmp_path):
    path = upstream("panda_arm.urdf")
    out = tmp_path / "pairs.srdf"
    code, stdout, stderr = run_cli("collisions", path, "--ee", "panda_hand", "--write-srdf", out)
    assert code == 0, stderr
    assert "8 links, 30 primitives (20 sphere, 10 cylinder)" in stdout
    rows = [line for line in stdout.splitlines() if "panda_link" in line and line.strip()[0].isdigit()]
    assert len(rows) == 8 and all(len(r.split()[-1]) == 8 for r in rows)
    assert 'reason="Adjacent"' in out.read_text()


def test_cli_solve_with_geometry_reports_free_columns(tmp_path):
    path = upstream("panda_arm.urdf")
    out = tmp_path / "s.csv"
    code, stdout, stderr = run_cli("solve", "examples/panda_poses.csv", "--geometry", path, "-n", "2",
                                   "-o", out, "--seed", "0")
    assert code == 0, stderr
    header = out.read_text().splitlines()[0].split(",")
    assert header[-2:] == ["clearance_mm", "free"]
    assert "collision-free" in stderr


def test_cli_bad_scene_is_one_line(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text('[[sphere]]\ncenter = [0, 0, 1]\nraduis = 0.1\n')
    code, _, stderr = run_cli("solve", "examples/panda_poses.csv", "--scene", scene, "-o", tmp_path / "o.csv")
    assert_one_line_error(code, stderr, "scene.toml", "[[sphere]] #1", "raduis")
    assert not (tmp_path / "o.csv").exists()


def test_path_waypoints_avoid_an_obstacle(panda_model, panda_geometry):
    """A circle planned past a ball where the plain path's elbow goes: every waypoint exact and free."""
    from tinode.pathspec import PathSpec
    from tinode.scene import as_scene
    from tinode.solver import IKSolver
    from tinode.trajectory import plan_path

    _, model = panda_geometry
    robot = panda_model.robot
    solver = IKSolver(panda_model, geometry=model)
    t = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    centre = np.array([0.5545, 0.0, 0.4745])
    pos = centre + 0.15 * np.stack([np.zeros_like(t), np.cos(t), np.sin(t)], axis=1)
    targets = np.concatenate([pos, np.tile([0.0, 1.0, 0.0, 0.0], (len(t), 1))], axis=1)[:, None]
    spec = PathSpec(targets=targets, closed=True)
    plain = plan_path(solver, spec, seed=0, max_step=0.3, collision="none")
    assert plain.joints is not None
    elbow = robot.joint_frames(plain.joints[0])[3, :3]
    scene = as_scene({"sphere": [{"center": elbow.tolist(), "radius": 0.04}]})
    assert solver.clearance(plain.joints, "scene", scene).min() < 0
    res = plan_path(solver, spec, seed=0, max_step=0.3, scene=scene)
    assert res.joints is not None
    assert (solver.clearance(res.joints, "scene", scene) > 0).all()
    assert (res.pos_err_mm <= 0.1).all() and (res.rot_err_deg <= 0.1).all()


def test_mjcf_exclusions_join_the_pair_rule(tmp_path):
    """An MJCF's <exclude> leaves its pair out, said as MuJoCo's; a geom MuJoCo never collides is not checked."""
    pytest.importorskip("mujoco")
    from tinode.robot import load_robot

    xml = tmp_path / "arm.xml"
    xml.write_text("""<mujoco model="arm">
  <worldbody>
    <body name="base"><geom type="box" size="0.1 0.1 0.05"/>
      <body name="l1" pos="0 0 0.1"><joint name="j1" axis="0 0 1" range="-3 3"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.04"/>
        <body name="l2" pos="0 0 0.3"><joint name="j2" axis="0 1 0" range="-2.5 2.5"/>
          <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
          <body name="l3" pos="0.3 0 0"><joint name="j3" axis="0 1 0" range="-2.5 2.5"/>
            <geom type="sphere" size="0.04" pos="0.1 0 0"/>
            <body name="l4" pos="0.15 0 0"><joint name="j4" axis="0 0 1" range="-2.5 2.5"/>
              <geom type="sphere" size="0.03" contype="0" conaffinity="0"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <contact><exclude body1="base" body2="l3"/></contact>
</mujoco>
""")
    robot = load_robot(xml, ee="l4")
    model = build_collision_model(robot, where=str(xml))
    reasons = {frozenset((a, b)): why for a, b, why in model.disabled}
    assert reasons[frozenset(("base", "l3"))] == "mjcf-exclude"
    # A geom that collides with nothing (contype = conaffinity = 0) is no collision geometry at all.
    assert "l4" not in model.links and {"base", "l1", "l2", "l3"} <= set(model.links)
    assert frozenset(("l1", "l3")) not in reasons or reasons[frozenset(("l1", "l3"))] in ("default", "always")
