"""Refinement kernel: against a torch reference of the same algorithm, and by its results.

Results are checked with an FK that is not the kernel's: yourdfpy on the
built-in URDFs, errors by tinode.pose.pose_errors.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from reference import yourdfpy_fk
import torch
from bench.refine_reference import bounded_residual, fk_jacobian, problems
from bench.refine_reference import refine as reference_refine

from tinode import robots
from tinode.kernels.refine import refine
from tinode.pose import axis_angle_quat, bounded_errors, matrix_to_quat, pose_deviation, pose_errors, quat_mul, quat_to_matrix
from tinode.robot import load_robot

TOL_POS = 1e-4
TOL_ROT = math.radians(0.1)


@pytest.fixture(scope="module")
def panda():
    return load_robot("panda")


@pytest.fixture(scope="module")
def tocabi():
    return load_robot("tocabi")


def independent_errors(robot, q, targets):
    """Worst position [m] and rotation [rad] errors over end effectors, FK by yourdfpy."""
    T = yourdfpy_fk(robots.builtin(robot.name).urdf_path, robot.joint_names, robot.ee_links,
                    robot.base, q)
    reached = np.concatenate([T[..., :3, 3], matrix_to_quat(T[..., :3, :3])], axis=-1)
    pos_mm, rot_deg = pose_errors(targets, reached)
    return pos_mm.max(-1) / 1000, np.radians(rot_deg.max(-1))


def run(robot, q0, targets, **kw):
    return refine(robot.chain, q0, targets, robot.lower, robot.upper, **kw)


def assert_same(a, b, atol=1e-9):
    np.testing.assert_array_equal(a.iters, b.iters)
    np.testing.assert_array_equal(a.converged, b.converged)
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=atol)
    np.testing.assert_allclose(a.pos_err, b.pos_err, rtol=0, atol=atol)
    np.testing.assert_allclose(a.rot_err, b.rot_err, rtol=0, atol=atol)


@pytest.mark.parametrize("name, ee", [
    ("panda", None),                            # 6 residuals < 7 joints: the dual system
    ("tocabi", None),                           # 12 < 19, a branching tree
    ("panda", ("panda_link4", "panda_hand")),   # 12 > 7: the primal system
    ("planar3", None),                          # 6 > 3, unreachable rotations
])
def test_matches_reference_for_fixed_iterations(name, ee, rng):
    """Random starts and targets, 8 iterations for every start (tolerances never met)."""
    robot = load_robot(name, ee=ee)
    _, targets, q0 = problems(robot, 200, rng, None)
    kw = dict(tol_pos=-1.0, tol_rot=-1.0, max_iters=8)
    got = run(robot, q0, targets, **kw)
    want = reference_refine(robot.chain, q0, targets, robot.lower, robot.upper, **kw)
    assert np.all(got.iters == 8)
    assert_same(got, want)
    # Uniform starts run into limits: the held-joint re-solve was exercised.
    on_limit = np.isclose(got.q, robot.lower, rtol=0, atol=0) | np.isclose(got.q, robot.upper,
                                                                            rtol=0, atol=0)
    assert on_limit.any()


@pytest.mark.parametrize("name", ["panda", "tocabi"])
def test_matches_reference_with_convergence_test(name, rng):
    """Seeds 15 degrees off: samples stop at different iterations, exactly as the reference's."""
    robot = load_robot(name)
    _, targets, q0 = problems(robot, 200, rng, 15.0)
    got = run(robot, q0, targets)
    want = reference_refine(robot.chain, q0, targets, robot.lower, robot.upper)
    assert len(np.unique(got.iters)) >= 3
    assert_same(got, want)


# Per-axis bounds that exercise each case: a dead zone, exact, free.
MIXED = [0.01, 0.0, np.inf, 0.05, np.inf, 0.0]


@pytest.mark.parametrize("name, ee", [
    ("panda", None),
    ("panda", ("panda_link4", "panda_hand")),
    ("tocabi", None),
])
def test_bounded_matches_reference_for_fixed_iterations(name, ee, rng):
    robot = load_robot(name, ee=ee)
    _, targets, q0 = problems(robot, 200, rng, None)
    bounds = np.tile(MIXED, (robot.n_ee, 1))
    bounds[-1, :3] = [0.0, 0.02, 0.0]  # a different box per end effector
    kw = dict(tol_pos=-1.0, tol_rot=-1.0, max_iters=8, bounds=bounds)
    got = run(robot, q0, targets, **kw)
    want = reference_refine(robot.chain, q0, targets, robot.lower, robot.upper, **kw)
    assert_same(got, want, atol=1e-8)
    # The reported errors are those beyond the bounds, by an independent FK.
    T = yourdfpy_fk(robots.builtin(robot.name).urdf_path, robot.joint_names, robot.ee_links, robot.base, got.q)
    reached = np.concatenate([T[..., :3, 3], matrix_to_quat(T[..., :3, :3])], axis=-1)
    pos_mm, rot_deg = bounded_errors(targets, reached, bounds)
    np.testing.assert_allclose(got.pos_err, pos_mm.max(-1) / 1000, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.rot_err, np.radians(rot_deg.max(-1)), rtol=0, atol=1e-8)


def test_bounded_jacobian_is_the_derivative_of_the_deviation(panda, rng):
    """Against central differences of tinode.pose.pose_deviation, large rotations included."""
    q = panda.uniform(50, rng)
    targets = panda.fk(panda.uniform(50, rng))
    t = torch.as_tensor(targets[:, :, :3]), torch.as_tensor(quat_to_matrix(targets[:, :, 3:]))
    pos, rot, J = fk_jacobian(panda.chain, torch.as_tensor(q))
    _, Jb, *_ = bounded_residual(pos, rot, J, *t, np.zeros(6), 0.3)
    h = 1e-6
    for j in range(panda.dof):
        dq = np.zeros(panda.dof)
        dq[j] = h
        fd = (pose_deviation(targets, panda.fk(q + dq)) - pose_deviation(targets, panda.fk(q - dq))) / (2 * h)
        np.testing.assert_allclose(-Jb[:, :, :, j].numpy(), fd, rtol=0, atol=1e-5)
    angles = np.linalg.norm(pose_deviation(targets, panda.fk(q))[..., 3:], axis=-1)
    assert angles.max() > 2.5  # rotations near pi were among them


def test_bounds_free_the_axes_they_name(panda, rng):
    """A target turned about its own z axis is met with z free, and only then; position only meets any rotation."""
    q_true, targets, q0 = problems(panda, 300, rng, 10.0)
    turned = targets.copy()
    turned[:, 0, 3:] = quat_mul(targets[:, 0, 3:], axis_angle_quat(np.array([0.0, 0, 1]), rng.uniform(1, 3, 300)))
    free_z = run(panda, q0, turned, bounds=[0, 0, 0, 0, 0, np.inf], max_iters=60)
    assert free_z.converged.mean() >= 0.97
    reached = panda.fk(free_z.q)
    z_t, z_r = quat_to_matrix(turned[:, 0, 3:])[..., 2], quat_to_matrix(reached[:, 0, 3:])[..., 2]
    tilt = np.degrees(np.arccos(np.clip((z_t * z_r).sum(-1), -1, 1)))
    c = free_z.converged
    assert tilt[c].max() <= 0.1 and pose_errors(turned, reached)[0][c].max() <= 0.1
    # The same targets with every axis held: the rotation about z cannot be ignored.
    held = run(panda, q0, turned, max_iters=60)
    assert np.median(held.iters) > np.median(free_z.iters)
    random_rot = turned.copy()
    random_rot[:, 0, 3:] = axis_angle_quat(rng.standard_normal((300, 3)), rng.uniform(0, np.pi, 300))
    position = run(panda, q0, random_rot, bounds=[0, 0, 0, np.inf, np.inf, np.inf], max_iters=60)
    assert position.converged.mean() >= 0.99 and np.all(position.rot_err == 0)
    assert pose_errors(random_rot, panda.fk(position.q))[0][position.converged].max() <= 0.1


def test_bad_bounds_are_refused(panda):
    q0, targets = panda.uniform(2, np.random.default_rng(0)), panda.fk(panda.uniform(2, np.random.default_rng(1)))
    for bad in ([0.0] * 5, [-1.0, 0, 0, 0, 0, 0], [np.nan] * 6):
        with pytest.raises(ValueError):
            run(panda, q0, targets, bounds=bad)


def assert_within_limits_and_honest(robot, res, targets):
    """Results within limits; reported errors equal the independent ones; converged means exact."""
    assert np.all((res.q >= robot.lower) & (res.q <= robot.upper))
    pos, rot = independent_errors(robot, res.q, targets)
    np.testing.assert_allclose(res.pos_err, pos, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.rot_err, rot, rtol=0, atol=1e-8)
    c = res.converged
    assert np.all(pos[c] <= TOL_POS + 1e-12) and np.all(rot[c] <= TOL_ROT + 1e-9)


def test_panda_near_starts_converge_within_10_iterations(panda, rng):
    q_true, targets, q0 = problems(panda, 1000, rng, 3.0)
    res = run(panda, q0, targets, max_iters=10)
    assert res.converged.mean() >= 0.999
    assert_within_limits_and_honest(panda, res, targets)
    # Refinement stays near its start: the starts were a few degrees off one solution.
    assert np.median(np.abs(res.q - q_true).max(-1)) < math.radians(10)


def test_tocabi_dual_arm_targets_converge(tocabi, rng):
    assert tocabi.n_ee == 2 and tocabi.dof == 19
    _, targets, q0 = problems(tocabi, 300, rng, 3.0)
    res = run(tocabi, q0, targets, max_iters=10)
    assert res.converged.mean() >= 0.99
    assert_within_limits_and_honest(tocabi, res, targets)


def test_converged_samples_do_not_change(panda, rng):
    q_true, targets, q0 = problems(panda, 100, rng, 10.0)
    q0[::2] = q_true[::2]  # every other sample starts on its solution
    res = run(panda, q0, targets)
    np.testing.assert_array_equal(res.q[::2], q_true[::2])
    assert np.all(res.iters[::2] == 0) and res.converged[::2].all()
    assert np.all(res.iters[1::2] > 0)
    # Refining a converged result again leaves it exactly as it is.
    again = run(panda, res.q, targets)
    done = res.converged
    np.testing.assert_array_equal(again.q[done], res.q[done])
    assert np.all(again.iters[done] == 0)


def test_unreachable_target_reports_its_error(panda, rng):
    q_true, targets, q0 = problems(panda, 20, rng, 3.0)
    targets[:5, 0, :3] = [5.0, 0.0, 0.0]  # the Panda reaches about 1.2 m
    res = run(panda, q0, targets, max_iters=30)
    assert not res.converged[:5].any()
    assert np.all(res.iters[:5] == 30)
    assert np.all(res.pos_err[:5] > 3.5)
    assert res.converged[5:].all()
    pos, rot = independent_errors(panda, res.q, targets)
    np.testing.assert_allclose(res.pos_err, pos, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.rot_err, rot, rtol=0, atol=1e-8)
    assert np.all((res.q >= panda.lower) & (res.q <= panda.upper))


def test_a_start_far_off_after_give_up_after_iterations_stops_there(panda, rng):
    """Starts that converge by the check run as without it; the others still farther than
    give_up_pos stop at give_up_after iterations, exactly where a run of that many would."""
    q_true, targets, q0 = problems(panda, 200, rng, 60.0)
    targets[:10, 0, :3] = [5.0, 0.0, 0.0]  # unreachable: always far off
    full = run(panda, q0, targets, max_iters=30)
    assert run(panda, q0, targets, max_iters=30, give_up_after=0, give_up_pos=0.0).iters.tolist() == full.iters.tolist()
    short = run(panda, q0, targets, max_iters=6)
    early = run(panda, q0, targets, max_iters=30, give_up_after=6, give_up_pos=3e-3)
    stopped = (early.iters == 6) & ~early.converged
    assert stopped[:10].all() and 10 < stopped.sum() < 200
    np.testing.assert_array_equal(stopped, ~short.converged & (short.pos_err > 3e-3))
    for part, ref in ((stopped, short), (~stopped, full)):
        np.testing.assert_array_equal(early.q[part], ref.q[part])
        np.testing.assert_array_equal(early.iters[part], ref.iters[part])
        np.testing.assert_array_equal(early.pos_err[part], ref.pos_err[part])
    with pytest.raises(ValueError, match="give_up_after"):
        run(panda, q0, targets, give_up_after=-1)


def test_limits_hold_when_the_target_needs_a_joint_beyond_them(panda, rng):
    q_true = panda.uniform(200, rng)
    q_true[:, 3] = panda.upper[3] + rng.uniform(0.3, 1.0, 200)  # joint 4 bent the wrong way
    targets = panda.fk(q_true)
    q0 = np.clip(q_true + math.radians(3) * rng.standard_normal(q_true.shape),
                 panda.lower, panda.upper)
    res = run(panda, q0, targets, max_iters=30)
    assert np.all((res.q >= panda.lower) & (res.q <= panda.upper))
    assert np.any(res.q[:, 3] == panda.upper[3])
    assert not res.converged.all()
    pos, rot = independent_errors(panda, res.q, targets)
    np.testing.assert_allclose(res.pos_err, pos, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.rot_err, rot, rtol=0, atol=1e-8)
    assert np.all(res.converged == ((pos <= TOL_POS) & (rot <= TOL_ROT)))


def test_quaternion_sign_and_scale_and_workers_do_not_matter(tocabi, rng):
    _, targets, q0 = problems(tocabi, 50, rng, 10.0)
    base = run(tocabi, q0, targets)
    flipped = targets.copy()
    flipped[::3, :, 3:] *= -1
    assert_same(run(tocabi, q0, flipped), base, atol=0)
    scaled = targets.copy()
    scaled[:, :, 3:] *= 2.5
    assert_same(run(tocabi, q0, scaled), base)
    for workers in (7, 50):
        assert_same(run(tocabi, q0, targets, workers=workers), base, atol=0)
    # One worker runs the kernel's serial variant, compiled apart: the same up to rounding.
    assert_same(run(tocabi, q0, targets, workers=1), base, atol=1e-12)


def test_the_held_refiner_matches_refine_and_bounds_the_step(panda, rng):
    """Refiner launches on held buffers what refine() launches on fresh ones; with max_step a sample
    that ends farther from its start than that in some joint is not converged, and nothing else changes."""
    from tinode.kernels.refine import Refiner

    _, targets, q0 = problems(panda, 40, rng, 10.0)
    plain = run(panda, q0, targets)
    held = Refiner(panda.chain, 40, panda.lower, panda.upper)(q0, targets)
    # refine() normalizes the quaternions first, the held buffers take them as given: rounding apart.
    assert_same(held, plain, atol=1e-12)
    held = held._replace(q=held.q.copy(), converged=held.converged.copy())
    step = 0.15
    bounded = Refiner(panda.chain, 40, panda.lower, panda.upper, max_step=step)(q0, targets)
    np.testing.assert_array_equal(bounded.q, held.q)
    moved = np.abs(held.q - q0).max(axis=1)
    np.testing.assert_array_equal(bounded.converged, held.converged & (moved <= step))
    assert held.converged[moved > step].any()      # the bound had something to refuse


def test_bad_shapes_and_zero_quaternions_are_refused(panda):
    q0 = np.zeros((3, panda.dof))
    targets = np.tile(panda.fk(q0[:1]), (3, 1, 1))
    with pytest.raises(ValueError, match="q0 must have shape"):
        run(panda, q0[:, :5], targets)
    with pytest.raises(ValueError, match="targets must have shape"):
        run(panda, q0, targets[:2])
    with pytest.raises(ValueError, match="finite"):
        run(panda, np.where(np.eye(3, panda.dof) > 0, np.nan, q0), targets)
    targets[1, 0, 3:] = 0
    with pytest.raises(ValueError, match="zero quaternion"):
        run(panda, q0, targets)
    empty = run(panda, q0[:0], targets[:0])
    assert empty.q.shape == (0, panda.dof) and empty.converged.shape == (0,)


@pytest.mark.bench
def test_bench_quick_run_keeps_working(tmp_path):
    """bench/refine.py --quick: every row present, the two implementations iterate alike."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from bench import refine as bench

    out = tmp_path / "refine.json"
    bench.main(["--quick", "--json", str(out)])
    record = json.loads(out.read_text())
    assert {(r["robot"], r["threads"]) for r in record["speed"]} >= {("panda", 1), ("tocabi", 1)}
    for r in record["speed"]:
        # Same algorithm, same starts: the same mean iteration count to 1e-12.
        assert r["taichi_mean_iters"] == pytest.approx(r["torch_mean_iters"], abs=1e-12)
        assert r["taichi_us_per_iter"] > 0 and r["torch_us_per_iter"] > 0
    for r in record["convergence"] + record["choices"]:
        shares = [r[f"<={k}"] for k in bench.CHECKPOINTS]
        assert shares == sorted(shares)
    near = [r for r in record["convergence"] if r["starts"] == f"near {bench.NEAR_DEG:g} deg"]
    assert len(near) == 2 and all(r["<=10"] >= 0.99 for r in near)
    assert {r["variant"] for r in record["choices"]} == set(bench.QUICK_VARIANTS)
