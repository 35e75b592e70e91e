"""IKSolver.track: one answer per target from the current configuration, as a control loop calls it."""

from __future__ import annotations

import numpy as np
import pytest

from tinode.errors import TinodeError
from tinode.pathspec import load_spec


def _follow(solver, spec, max_step=0.05):
    targets = spec.targets.reshape(spec.waypoints, -1)
    q = solver.solve(targets[:1], n=1, seed=0).joints[0]
    steps, exact = [], []
    for w in range(1, len(targets)):
        res = solver.track(targets[w:w + 1], q)
        exact.append(bool(res.success[0, 0]))
        steps.append(float(np.abs(res.joints[0, 0] - q).max()))
        q = res.joints[0, 0]
    return np.array(exact), np.array(steps)


@pytest.mark.parametrize("model_name, spec_file", [("panda", "examples/panda_circle.toml"),
                                                   ("tocabi", "examples/tocabi_circles.toml")])
def test_a_circle_at_one_kilohertz_is_followed_exactly_in_small_steps(model_name, spec_file, request):
    """Every waypoint of the examples' circles (1000 a turn: a 1 kHz loop for a 1 s turn) exact, no jump."""
    from tinode.solver import IKSolver

    model = request.getfixturevalue(f"{model_name}_model")
    solver = IKSolver(model)
    spec = load_spec(spec_file, model.ee_links)
    exact, steps = _follow(solver, spec)
    assert exact.all()
    assert steps.max() <= 0.05
    # A batch of tracked targets reports the errors FK of its joints gives, and success by the one rule.
    targets = spec.targets.reshape(spec.waypoints, -1)
    res = solver.track(targets[1:], solver.solve(targets[:-1], n=1, seed=1, near=None).joints[:, 0])
    pos, rot, ok = solver.errors(res.joints, targets[1:, None].reshape(-1, 1, model.robot.n_ee, 7), 0.1, 0.1)
    assert (ok == res.success).all()


def test_a_jump_is_replaced_by_the_flow_near_the_current_configuration(panda_model, rng):
    from tinode.solver import IKSolver

    solver, robot = IKSolver(panda_model), panda_model.robot
    q = robot.uniform(8, rng)
    targets = robot.fk(q).reshape(8, -1)
    far = np.clip(q + 1.5, robot.lower, robot.upper)     # nowhere near a solution
    res = solver.track(targets, far, max_step=0.1)
    assert res.success.all()
    moved = np.abs(res.joints[:, 0] - far).max(axis=1)
    # Rows the current configuration could not reach within the step came from the flow.
    assert (res.starts[moved > 0.1] > 0).all()
    near = solver.track(targets, q + 1e-3)
    assert near.success.all() and (near.starts == 0).all()
    assert np.abs(near.joints[:, 0] - q).max() < 0.01


def test_track_checks_its_input(panda_model):
    from tinode.solver import IKSolver

    solver = IKSolver(panda_model)
    pose = panda_model.robot.fk(np.zeros(7))[0]
    with pytest.raises(TinodeError, match="current must be 1 finite configurations of 7 joints"):
        solver.track(pose, np.zeros(6))
    with pytest.raises(TinodeError, match="current must be"):
        solver.track(pose, np.full(7, np.nan))
    with pytest.raises(TinodeError, match="target 0 has a non-finite value"):
        solver.track(np.where(np.arange(7) == 2, np.inf, pose), np.zeros(7))
    zero = pose.copy()
    zero[3:] = 0
    with pytest.raises(TinodeError, match="target 0 has a zero quaternion"):
        solver.track(zero, np.zeros(7))


def test_quaternion_scale_and_sign_do_not_change_the_answer(panda_model, rng):
    """The held refinement reads a target's quaternion by its direction alone, as solve's unit ones."""
    from tinode.solver import IKSolver

    solver, robot = IKSolver(panda_model), panda_model.robot
    q = robot.uniform(5, rng)
    targets = robot.fk(q).reshape(5, 7)
    start = np.clip(q + 0.02, robot.lower, robot.upper)
    unit = solver.track(targets, start)
    assert unit.success.all() and (unit.starts == 0).all()
    scaled = targets.copy()
    scaled[:, 3:] *= np.array([3.0, -1.0, 0.5, -2.0, 1.0])[:, None]
    other = solver.track(scaled, start)
    np.testing.assert_allclose(other.joints, unit.joints, atol=1e-12)
    np.testing.assert_allclose(other.rot_err_deg, unit.rot_err_deg, atol=1e-9)


def test_answers_are_not_overwritten_by_the_next_call(panda_model, rng):
    from tinode.solver import IKSolver

    solver, robot = IKSolver(panda_model), panda_model.robot
    q = robot.uniform(2, rng)
    targets = robot.fk(q).reshape(2, 7)
    first = solver.track(targets[:1], q[:1] + 0.01)
    kept = [a.copy() for a in (first.joints, first.pos_err_mm, first.rot_err_deg, first.iterations, first.success)]
    solver.track(targets[1:], q[1:] + 0.01)
    for was, now in zip(kept, (first.joints, first.pos_err_mm, first.rot_err_deg, first.iterations, first.success)):
        np.testing.assert_array_equal(was, now)


def test_bounds_free_the_axes_they_name_when_tracking(panda_model, rng):
    """A position-only target (rotation free) is tracked from where the robot is, with a target
    quaternion far from the reached one; its position is met by FK."""
    from tinode.pose import axis_angle_quat, quat_mul
    from tinode.solver import IKSolver

    solver, robot = IKSolver(panda_model), panda_model.robot
    q = robot.uniform(4, rng)
    poses = robot.fk(q)[:, 0]
    turned = poses.copy()
    turned[:, 3:] = 2.0 * quat_mul(axis_angle_quat(np.array([0.0, 0.0, 1.0]), np.radians(40.0)), poses[:, 3:])
    res = solver.track(turned, q + 0.003, bounds=[0, 0, 0, np.inf, np.inf, np.inf])
    assert res.success.all() and (res.starts == 0).all()
    reached = robot.fk(res.joints[:, 0])[:, 0]
    assert np.linalg.norm(reached[:, :3] - poses[:, :3], axis=1).max() <= 1e-4
    assert np.abs(res.joints[:, 0] - q).max() < 0.05
