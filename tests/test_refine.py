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
from refine_reference import problems
from refine_reference import refine as reference_refine

from tinode import robots
from tinode.kernels.refine import refine
from tinode.pose import matrix_to_quat, pose_errors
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
    """Random seeds and targets, 8 iterations for every sample (tolerances never met)."""
    robot = load_robot(name, ee=ee)
    _, targets, q0 = problems(robot, 200, rng, None)
    kw = dict(tol_pos=-1.0, tol_rot=-1.0, max_iters=8)
    got = run(robot, q0, targets, **kw)
    want = reference_refine(robot.chain, q0, targets, robot.lower, robot.upper, **kw)
    assert np.all(got.iters == 8)
    assert_same(got, want)
    # Uniform seeds run into limits: the held-joint re-solve was exercised.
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


def assert_within_limits_and_honest(robot, res, targets):
    """Results within limits; reported errors equal the independent ones; converged means exact."""
    assert np.all((res.q >= robot.lower) & (res.q <= robot.upper))
    pos, rot = independent_errors(robot, res.q, targets)
    np.testing.assert_allclose(res.pos_err, pos, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.rot_err, rot, rtol=0, atol=1e-8)
    c = res.converged
    assert np.all(pos[c] <= TOL_POS + 1e-12) and np.all(rot[c] <= TOL_ROT + 1e-9)


def test_panda_near_seeds_converge_within_10_iterations(panda, rng):
    q_true, targets, q0 = problems(panda, 1000, rng, 3.0)
    res = run(panda, q0, targets, max_iters=10)
    assert res.converged.mean() >= 0.999
    assert_within_limits_and_honest(panda, res, targets)
    # Refinement stays near its seed: the seeds were a few degrees off one solution.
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


def test_limits_hold_when_the_target_needs_a_joint_beyond_them(panda, rng):
    q_true = panda.sample(200, rng)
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
    for workers in (1, 7, 50):
        assert_same(run(tocabi, q0, targets, workers=workers), base, atol=0)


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


def test_bench_quick_run_keeps_working(tmp_path):
    """bench/refine.py --quick: every row present, the two implementations iterate alike."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from bench import refine as bench

    out = tmp_path / "refine.json"
    bench.main(["--quick", "--json", str(out)])
    record = json.loads(out.read_text())
    assert {(r["robot"], r["threads"]) for r in record["speed"]} >= {("panda", 1), ("tocabi", 1)}
    for r in record["speed"]:
        # Same algorithm, same seeds: the same mean iteration count to 1e-12.
        assert r["taichi_mean_iters"] == pytest.approx(r["torch_mean_iters"], abs=1e-12)
        assert r["taichi_us_per_iter"] > 0 and r["torch_us_per_iter"] > 0
    for r in record["convergence"] + record["choices"]:
        shares = [r[f"<={k}"] for k in bench.CHECKPOINTS]
        assert shares == sorted(shares)
    near = [r for r in record["convergence"] if r["seeds"] == f"near {bench.NEAR_DEG:g} deg"]
    assert len(near) == 2 and all(r["<=10"] >= 0.99 for r in near)
    assert {r["variant"] for r in record["choices"]} == set(bench.QUICK_VARIANTS)
