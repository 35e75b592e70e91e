"""The IK alternatives: each adapter's reported exact rate is what an independent yourdfpy check finds,
and the checker itself rejects what it must."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench import alternatives as alt  # noqa: E402
from bench import common  # noqa: E402
from tinode import load_robot  # noqa: E402

N_TARGETS = 6
PER_TARGET = 2


@pytest.fixture(scope="module")
def panda():
    return load_robot("panda")


@pytest.fixture(scope="module")
def targets(panda):
    return alt.make_targets(panda, N_TARGETS, seed=11)


@pytest.fixture(scope="module")
def checker(panda):
    return alt.Checker(panda)


def _recount_exact(robot, targets, joints) -> int:
    """Exact answers counted from scratch: yourdfpy FK, rotation angle from the trace, URDF limits."""
    urdf = common.load_yourdfpy(robot.urdf_text)
    limits = {j.name: (j.limit.lower, j.limit.upper) for j in urdf.robot.joints if j.type == "revolute"}
    w, x, y, z = targets[:, 3:7].T
    R_target = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)
    count = 0
    for t in range(joints.shape[0]):
        for q in joints[t]:
            if not np.all(np.isfinite(q)):
                continue
            inside = all(lo - 1e-9 <= v <= hi + 1e-9
                         for v, (lo, hi) in zip(q, (limits[n] for n in robot.joint_names)))
            urdf.update_cfg(dict(zip(robot.joint_names, q)))
            T = urdf.get_transform(frame_to=robot.ee_links[0], frame_from=robot.base)
            pos_mm = 1000 * np.linalg.norm(T[:3, 3] - targets[t, :3])
            cos = np.clip((np.trace(R_target[t].T @ T[:3, :3]) - 1) / 2, -1, 1)
            count += inside and pos_mm <= 0.1 and np.degrees(np.arccos(cos)) <= 0.1
    return count


@pytest.mark.parametrize("cls", alt.ADAPTERS, ids=lambda c: c.name)
def test_reported_exact_rate_is_the_independent_rate(cls, panda, targets, checker):
    pytest.importorskip(cls.module, reason=f"{cls.package} not installed (pip install -e .[bench])")
    goals, _ = targets
    row, sols, verdict = alt.evaluate(cls(panda), goals, PER_TARGET, seed=5, checker=checker)
    assert sols.joints.shape == (N_TARGETS, PER_TARGET, panda.dof)
    assert sols.found.shape == (N_TARGETS, PER_TARGET) and sols.wall_s > 0
    exact = _recount_exact(panda, goals, sols.joints)
    assert row["exact_rate"] == exact / (N_TARGETS * PER_TARGET)
    assert row["claimed_rate"] == sols.found.mean()
    # Every solver finds some exact answers on reachable targets, and its own
    # claims mostly agree with the check: a convention slip (quaternion order,
    # joint order, base frame) would break both.
    assert exact > 0
    assert np.mean(sols.found == verdict.exact) >= 0.75


def test_checker_accepts_the_configurations_that_made_the_targets(panda, targets, checker):
    goals, q = targets
    verdict = checker.check(goals, q[:, None, :])
    assert verdict.exact.all() and verdict.exact_rate == 1.0
    assert verdict.pos_mm.max() < 1e-6 and verdict.rot_deg.max() < 1e-6


def test_checker_rejects_a_perturbed_solution(panda, targets, checker):
    goals, q = targets
    bad = q.copy()
    # Turn the base joint 0.01 rad toward the middle of its range: the hand
    # turns 0.01 rad about the base z axis, 0.573 deg, over the 0.1 deg rule.
    bad[:, 0] += np.where(bad[:, 0] > 0, -0.01, 0.01)
    verdict = checker.check(goals, bad[:, None, :])
    assert not verdict.exact.any() and verdict.within_limits.all()
    np.testing.assert_allclose(verdict.rot_deg[:, 0], np.degrees(0.01), rtol=1e-9)
    # A position-only slip is caught too: 0.2 mm along x at the same rotation.
    shifted = goals.copy()
    shifted[:, 0] += 2e-4
    verdict = checker.check(shifted, q[:, None, :])
    assert not verdict.exact.any()
    np.testing.assert_allclose(verdict.pos_mm[:, 0], 0.2, rtol=1e-6)


def test_checker_rejects_solutions_outside_the_limits(panda, targets, checker):
    goals, q = targets
    # Joint 1 turned by a full turn reaches the same pose but leaves its limits.
    wrapped = q.copy()
    wrapped[:, 0] += np.where(wrapped[:, 0] > 0, -2 * np.pi, 2 * np.pi)
    verdict = checker.check(goals, wrapped[:, None, :])
    assert verdict.pos_mm.max() < 1e-6 and verdict.rot_deg.max() < 1e-6
    assert not verdict.within_limits.any() and not verdict.exact.any()
    # Just past a limit (1e-6 rad), checked against the pose it actually reaches.
    past = q[:1].copy()
    past[0, 3] = panda.upper[3] + 1e-6
    verdict = checker.check(panda.fk(past)[:, 0], past[:, None, :])
    assert verdict.pos_mm[0, 0] < 1e-6 and not verdict.exact[0, 0]
    # Missing answers (NaN) are never exact.
    missing = np.full((1, 1, panda.dof), np.nan)
    assert not checker.check(goals[:1], missing).exact.any()
