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
