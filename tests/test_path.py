"""Cartesian paths with the built-in models, verified by an independent FK and a recomputed step check."""

from __future__ import annotations

import re

import numpy as np
import pytest

from conftest import REPO, assert_one_line_error, run_cli
from reference import yourdfpy_fk
from tinode.config import DEFAULTS
from tinode.pathspec import load_spec
from tinode.pose import matrix_to_quat, pose_errors, quat_to_matrix
from tinode.trajectory import FOLLOW_ANCHORS

EXAMPLES = REPO / "examples"


def _read_trajectory(path):
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    return header, np.array([[float(c) for c in line.split(",")] for line in lines[1:]])


def _verify(model, spec_path, header, values, closed=True):
    """Every waypoint exact by yourdfpy's FK, every joint step <= 0.1 rad (closing segment included)."""
    robot = model.robot
    names = list(robot.joint_names)
    assert header == ["waypoint", *names, "pos_err_mm", "rot_err_deg"]
    spec = load_spec(spec_path, robot.ee_links)
    q = values[:, 1:1 + robot.dof]
    assert len(q) == spec.waypoints
    np.testing.assert_array_equal(values[:, 0], np.arange(spec.waypoints))
    _verify_joints(robot, spec.targets, q, closed)


def _verify_joints(robot, targets, q, closed):
    """(N, dof) joints: exact at each of the (N, n_ee, 7) targets by yourdfpy, within limits, steps <= 0.1."""
    T = yourdfpy_fk(REPO / "robots" / f"{robot.name}.urdf", list(robot.joint_names), robot.ee_links, robot.base, q)
    reached = np.concatenate([T[..., :3, 3], matrix_to_quat(T[..., :3, :3])], -1)
    pos, rot = pose_errors(targets, reached)
    assert pos.max() <= 0.1 and rot.max() <= 0.1
    assert robot.within_limits(q).all()
    loop = np.vstack([q, q[:1]]) if closed else q
    assert np.abs(np.diff(loop, axis=0)).max() <= 0.1


def test_panda_circle_of_the_paper(panda_model, tmp_path):
    out = tmp_path / "traj.csv"
    code, stdout, stderr = run_cli("path", "circle", EXAMPLES / "panda_circle.toml", "-o", out, "--seed", "0")
    assert code == 0, stderr
    assert "accepted" in stderr and "largest step" in stderr
    _verify(panda_model, EXAMPLES / "panda_circle.toml", *_read_trajectory(out))


def test_tocabi_dual_circles_of_the_paper(tocabi_model, tmp_path):
    out = tmp_path / "traj.csv"
    code, _, stderr = run_cli("path", "circle", EXAMPLES / "tocabi_circles.toml", "--model", "tocabi",
                              "-o", out, "--seed", "0")
    assert code == 0, stderr
    _verify(tocabi_model, EXAMPLES / "tocabi_circles.toml", *_read_trajectory(out))


def test_tocabi_circles_with_the_waist_locked(tocabi_model, tmp_path):
    out = tmp_path / "locked.csv"
    waist = ("Waist1_Joint", "Waist2_Joint", "Upperbody_Joint")
    code, _, stderr = run_cli("path", "circle", EXAMPLES / "tocabi_circles.toml", "--model", "tocabi", "-o", out,
                              "--seed", "0", "--candidates", "32", *[a for j in waist for a in ("--lock", f"{j}=0")])
    assert code == 0, stderr
    header, values = _read_trajectory(out)
    _verify(tocabi_model, EXAMPLES / "tocabi_circles.toml", header, values)
    for j in waist:
        assert (values[:, header.index(j)] == 0).all()
    code, _, stderr = run_cli("path", "circle", EXAMPLES / "tocabi_circles.toml", "--model", "tocabi",
                              "--lock", "Waist1_Joint=9", "-o", tmp_path / "never.csv")
    assert_one_line_error(code, stderr, "--lock", "outside its limits")


def test_line_waypoints_and_all(panda_model, tmp_path):
    spec = tmp_path / "line.toml"
    spec.write_text('waypoints = 50\n[[line]]\nstart = [0.45, -0.15, 0.45]\nend = [0.45, 0.15, 0.45]\n'
                    'orientation = [0, 1, 0, 0]\n')
    out = tmp_path / "all.csv"
    code, _, stderr = run_cli("path", "line", spec, "--all", "-o", out, "--seed", "1", "--candidates", "8")
    assert code == 0, stderr
    header, values = _read_trajectory(out)
    assert header[:2] == ["path", "waypoint"]
    first = values[values[:, 0] == 0][:, 1:]
    _verify(panda_model, spec, header[1:], first, closed=False)
    # Waypoints given as a poses CSV follow the same rule (open path).
    targets = load_spec(spec, ["panda_hand"]).targets[:, 0]
    poses = tmp_path / "poses.csv"
    poses.write_text("x,y,z,qw,qx,qy,qz\n" + "".join(",".join(map(repr, map(float, t))) + "\n" for t in targets))
    out2 = tmp_path / "w.csv"
    code, _, stderr = run_cli("path", "waypoints", poses, "-o", out2, "--seed", "1", "--candidates", "8")
    assert code == 0, stderr
    _verify(panda_model, spec, *_read_trajectory(out2), closed=False)


def test_no_candidate_passes_gives_counts_and_hint(tmp_path, panda_model):
    out = tmp_path / "traj.csv"
    code, _, stderr = run_cli("path", "circle", EXAMPLES / "panda_circle.toml", "--max-step", "1e-5",
                              "--candidates", "4", "--rounds", "2", "-o", out)
    assert_one_line_error(code, stderr, "no candidate passed", "rejected for a step", "--candidates", "--max-step")
    # 4 candidates in each of 2 rounds, then a continuation from each exact first waypoint of the
    # first round, at most FOLLOW_ANCHORS of them: how many are exact is the model's to decide.
    tried = re.search(r"(\d+) candidates and (\d+) continuations?", stderr)
    assert tried, stderr
    assert int(tried.group(1)) == 8
    assert 1 <= int(tried.group(2)) <= FOLLOW_ANCHORS
    assert not out.exists()


@pytest.mark.parametrize("text,needles", [
    ("waypoints = 10\n[[circle]]\ncenter = [0.5, 0, 0.5]\nnormal = [1, 0, 0]\nstart = [0, 0, 1]\n"
     "orientation = [0, 1, 0, 0]\n", ["circle[0]", "missing key 'radius'"]),
    ("waypoints = 10\n[[line]]\nstart = [0.4, 0, 0.5]\nend = [0.4, 0.1, 0.5]\norientation = [0, 1, 0, 0]\n",
     ["no [[circle]]", "tinode path line"]),
])
def test_bad_specs_on_the_command_line(tmp_path, text, needles, panda_model):
    spec = tmp_path / "s.toml"
    spec.write_text(text)
    code, _, stderr = run_cli("path", "circle", spec)
    assert_one_line_error(code, stderr, *needles)


def test_shape_count_must_match_the_model(tmp_path, tocabi_model):
    code, _, stderr = run_cli("path", "circle", EXAMPLES / "panda_circle.toml", "--model", "tocabi")
    assert_one_line_error(code, stderr, "1 shape(s)", "2 end effector(s)")


def test_a_path_from_a_start_configuration_starts_next_to_it(panda_model, tmp_path):
    """--start: the first waypoint within --max-step of where the robot is, the nearest of the accepted."""
    from tinode.solver import IKSolver

    spec = load_spec(EXAMPLES / "panda_circle.toml", panda_model.ee_links)
    first = IKSolver(panda_model).solve(spec.targets[:1].reshape(1, 7), n=4, seed=5).joints[0]
    names = list(panda_model.joint_names)
    passed = 0
    for i, start in enumerate(first):
        start_csv = tmp_path / f"start{i}.csv"
        start_csv.write_text(",".join(names) + "\n" + ",".join(map(repr, map(float, start))) + "\n")
        out = tmp_path / f"from{i}.csv"
        code, _, stderr = run_cli("path", "circle", EXAMPLES / "panda_circle.toml", "--start", start_csv, "-o", out,
                                  "--seed", "0")
        if code != 0:
            assert "from the start" in stderr  # says why none passed
            continue
        passed += 1
        header, values = _read_trajectory(out)
        _verify(panda_model, EXAMPLES / "panda_circle.toml", header, values)
        assert np.abs(values[0, 1:8] - start).max() <= 0.1
    assert passed == len(first)  # before 2026-12-17: 3 of 4 (2 with the 65-minute lr 1e-2 model)
    bad = tmp_path / "bad.csv"
    bad.write_text(",".join(names) + "\n" + ",".join(["0"] * 7) + "\n" + ",".join(["0"] * 7) + "\n")
    code, _, stderr = run_cli("path", "circle", EXAMPLES / "panda_circle.toml", "--start", bad)
    assert_one_line_error(code, stderr, "--start", "exactly one configuration")


def _start_on(robot, solver, target, seed):
    """An exact solution of one target from uniform seeds (no flow involved): a start configuration."""
    rng = np.random.default_rng(seed)
    while True:
        res = solver.refine(robot.uniform(64, rng), np.repeat(target[None], 64, axis=0), DEFAULTS.replace(max_iters=100))
        if res.ok.any():
            return res.q[np.flatnonzero(res.ok)[0]]


def _paths_from_starts(model, spec_name, n_starts, waypoints=None, only=None):
    """plan_path(start=q) from n fixed starts along a paper circle (rolled to begin at each), checked by yourdfpy;
    with ``only``, from those of the n alone ({index: result})."""
    from tinode.pathspec import PathSpec
    from tinode.solver import IKSolver
    from tinode.trajectory import plan_path

    robot, solver = model.robot, IKSolver(model)
    spec = load_spec(EXAMPLES / spec_name, model.ee_links, waypoints)
    results = {}
    for i in range(n_starts) if only is None else only:
        rolled = PathSpec(targets=np.roll(spec.targets, -(i * spec.waypoints // n_starts), axis=0), closed=True)
        start = _start_on(robot, solver, rolled.targets[0], i)
        res = plan_path(solver, rolled, start=start, seed=0)
        if res.joints is not None:
            assert np.abs(res.joints[0] - start).max() <= 0.1
            _verify_joints(robot, rolled.targets, res.joints, closed=True)
        results[i] = res
    return results


def test_panda_paths_from_starts_along_the_circle(panda_model):
    """Eight fixed starts along the paper circle: each gets a path, nearly all from the first round.

    Before 2026-12-17 (candidates neither moved to the start nor followed from it) 4 of
    these 8 starts needed 2-4 rounds, with either model (the 3h40m one and the 65-minute
    lr 1e-2 one), and with the latter one of them found no path. With the start shift the
    4 + 3 model of 2026-12-17 passed all 8 in the first round; the 1 + 3 + 3 model shipped
    since 2026-12-17 17:20Z passes 7 (start 5: none of its 8 candidates, then the continuation;
    docs/history.md, "Paths from a start configuration": 21 of 24 starts in the first round, 24 of 24 in all).
    """
    results = list(_paths_from_starts(panda_model, "panda_circle.toml", 8).values())
    assert all(r.joints is not None for r in results), [r.tries for r in results]
    first_round = sum(r.tries[0]["accepted"] > 0 for r in results)
    assert first_round >= 6, [r.tries for r in results]
    assert all(r.chosen_from == "continuation" for r in results if r.tries[0]["accepted"] == 0)


def test_tocabi_paths_from_starts_along_the_circles(tocabi_model):
    """Four fixed starts along the dual circles (250 waypoints): paths from two of them.

    Before 2026-12-17 none of these four (and none of 12 in the study of docs/history.md) got a
    path: midpoint-2 carried the start's latent 1-6 rad away from it. Now start 0 gets
    one by the continuation and start 3 from the flow (the 1h35m model) or by the
    continuation too (the 2h20m model shipped since 2026-12-17); starts 1 and 2 (joints at their
    limits, from LM on uniform seeds) get none: the continuation runs into joint limits
    on the way and no round of candidates passes either (they are not tried here: their
    failing rounds took most of this test's time).
    """
    results = _paths_from_starts(tocabi_model, "tocabi_circles.toml", 4, waypoints=250, only=(0, 3))
    assert results[0].joints is not None and results[3].joints is not None, [r.tries for r in results.values()]
    assert results[0].chosen_from == "continuation"


def test_the_continuation_from_a_start_holds_locked_joints_and_closes(panda_model):
    """plan_path's fallback on its own: waypoint by waypoint from the start, a locked joint held, a circle closed."""
    from tinode.pathspec import PathSpec
    from tinode.solver import IKSolver
    from tinode.trajectory import _follow

    robot, solver = panda_model.robot, IKSolver(panda_model)
    spec = load_spec(EXAMPLES / "panda_circle.toml", panda_model.ee_links, 200)
    timings = {"sample": 0.0, "refine": 0.0}
    limits = solver.locked_limits({})
    start = _start_on(robot, solver, spec.targets[0], 0)
    out = _follow(solver, spec, start, start, 0.1, DEFAULTS, timings, limits, None)
    assert out["exact"].all() and out["smooth"].all() and timings["refine"] > 0
    _verify_joints(robot, spec.targets, out["traj"][0], closed=True)
    assert np.abs(out["traj"][0, 0] - start).max() <= 1e-9  # an exact start stays the first waypoint
    # Joint 1 locked where the start has it: held at every waypoint of a stretch of the circle.
    line = PathSpec(targets=spec.targets[:40], closed=False)
    locked = solver.locked_limits({"panda_joint1": float(start[0])})
    out = _follow(solver, line, start, start, 0.1, DEFAULTS, timings, locked, None)
    assert out["exact"].all() and out["smooth"].all()
    assert (out["traj"][0, :, 0] == start[0]).all()
    _verify_joints(robot, line.targets, out["traj"][0], closed=False)


def test_without_a_start_a_failed_first_round_is_followed_by_continuation(panda_model, monkeypatch):
    """No flow candidate passes (all marked broken): the continuation from the roomiest first waypoint does."""
    import tinode.trajectory as trajectory
    from tinode.solver import IKSolver

    real = trajectory._candidates

    def broken(*args):
        part = real(*args)
        return {**part, "smooth": np.zeros_like(part["smooth"])}

    monkeypatch.setattr(trajectory, "_candidates", broken)
    robot, solver = panda_model.robot, IKSolver(panda_model)
    spec = load_spec(EXAMPLES / "panda_circle.toml", panda_model.ee_links, 200)
    res = trajectory.plan_path(solver, spec, seed=0)
    assert res.chosen_from == "continuation"
    assert [t["source"] for t in res.tries][:2] == ["midpoint-2", "continuation"]
    _verify_joints(robot, spec.targets, res.joints, closed=True)


def test_roomiest_first_waypoints_leave_out_inexact_and_locked_joints():
    from tinode.trajectory import _roomiest_first

    lower, upper = np.array([-1.0, -1.0, 0.5]), np.array([1.0, 1.0, 0.5])  # joint 2 locked
    first = np.array([[0.9, 0.0, 0.5], [0.5, -0.4, 0.5], [0.0, 0.0, 0.5], [0.2, 0.3, 0.5]])
    traj = np.repeat(first[:, None], 3, axis=1)
    ok = np.ones((4, 3), dtype=bool)
    ok[2, 0] = False  # the middle of the box, but not exact at the first waypoint
    got = _roomiest_first({"traj": traj, "ok": ok}, (lower, upper, {2: 0.5}), 2)
    np.testing.assert_array_equal(got, first[[3, 1]])  # margins 0.35, 0.25 (then 0.05)
    ok[:, 0] = False
    assert _roomiest_first({"traj": traj, "ok": ok}, (lower, upper, {2: 0.5}), 2).shape == (0, 3)


def test_later_rounds_integrate_more_finely_unless_an_integrator_is_given(panda_model):
    import tinode.trajectory as trajectory
    from tinode.pathspec import PathSpec
    from tinode.solver import IKSolver

    spec = load_spec(EXAMPLES / "panda_circle.toml", panda_model.ee_links, 20)
    line = PathSpec(targets=spec.targets[:10], closed=False)
    res = trajectory.plan_path(IKSolver(panda_model), line, candidates=2, rounds=3, max_step=1e-6, seed=0)
    assert [t["source"] for t in res.tries] == ["midpoint-2", *["continuation"] * 2, "rk4-8", "rk4-16"]
    res = trajectory.plan_path(IKSolver(panda_model, method="euler", steps=3), line, candidates=2, rounds=2,
                               max_step=1e-6, seed=0, refine=False, tol_pos_mm=1e3, tol_rot_deg=180)
    assert [t["source"] for t in res.tries] == ["euler-3", "euler-3"]


def test_a_spec_file_is_read_for_the_solvers_end_effectors(panda_model, tmp_path):
    from tinode.solver import IKSolver
    from tinode.trajectory import plan_path

    spec = tmp_path / "line.toml"
    spec.write_text('waypoints = 8\n[[line]]\nstart = [0.45, -0.05, 0.45]\nend = [0.45, 0.05, 0.45]\n'
                    'orientation = [0, 1, 0, 0]\n')
    solver = IKSolver(panda_model)
    by_path = plan_path(solver, spec, candidates=2, seed=0)
    by_spec = plan_path(solver, load_spec(spec, panda_model.ee_links), candidates=2, seed=0)
    assert by_path.joints is not None and by_path.joints.shape == (8, 7)
    np.testing.assert_array_equal(by_path.joints, by_spec.joints)


def test_line_with_free_tool_rotation(panda_model, tmp_path):
    """--bounds applies at every waypoint: a line with the tool free to turn about its own axis."""
    spec = tmp_path / "line.toml"
    spec.write_text('waypoints = 30\n[[line]]\nstart = [0.45, -0.15, 0.45]\nend = [0.45, 0.15, 0.45]\n'
                    'orientation = [0, 1, 0, 0]\n')
    out = tmp_path / "free.csv"
    code, _, stderr = run_cli("path", "line", spec, "--bounds", "0,0,0,0,0,inf", "-o", out, "--seed", "0")
    assert code == 0, stderr
    header, values = _read_trajectory(out)
    joints = values[:, [header.index(j) for j in panda_model.joint_names]]
    robot = panda_model.robot
    T = yourdfpy_fk(REPO / "robots" / "panda.urdf", robot.joint_names, robot.ee_links, robot.base, joints)[:, 0]
    targets = load_spec(spec, panda_model.ee_links).targets[:, 0]
    assert np.linalg.norm(T[:, :3, 3] - targets[:, :3], axis=1).max() <= 1e-4
    z_t = quat_to_matrix(targets[:, 3:])[..., 2]
    assert np.degrees(np.arccos(np.clip((T[:, :3, 2] * z_t).sum(-1), -1, 1))).max() <= 0.1
    code, _, stderr = run_cli("path", "line", spec, "--bounds", "1,2", "-o", tmp_path / "never.csv")
    assert_one_line_error(code, stderr, "--bounds", "got 2 values")

