"""IKSolver: exact and diverse solutions, raw mode, unreachable targets, repeatability, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import tinode
from tinode import TinodeError
from tinode.metrics import diversity
from tinode.pose import as_targets, pose_errors
from tinode.solver import IKSolver
from conftest import REPO
from reference import independent_errors, yourdfpy_fk


@pytest.fixture(scope="module")
def solver(panda_model):
    return IKSolver(panda_model)


@pytest.fixture(scope="module")
def targets(panda_model):
    robot = panda_model.robot
    return robot.fk(robot.uniform(50, np.random.default_rng(7))).reshape(50, 7)


def _independent_errors(robot, joints, targets):
    return independent_errors(REPO / "robots" / "panda.urdf", robot, joints, targets)


def test_n_exact_solutions_per_target(solver, targets):
    res = solver.solve(targets, n=5, seed=0)
    robot = solver.robot
    assert res.joints.shape == (50, 5, 7) and res.success.shape == (50, 5)
    assert res.targets_solved >= 0.99
    assert robot.within_limits(res.joints).all()
    pos, rot = _independent_errors(robot, res.joints, targets)
    assert (pos[res.success] <= 0.1).all() and (rot[res.success] <= 0.1).all()
    # The reported errors are the independent ones.
    np.testing.assert_allclose(res.pos_err_mm, pos, atol=1e-6)
    # Five solutions of one target are five different configurations.
    assert diversity(res.joints, res.success) > 0.3
    assert res.starts.sum() >= 250


def test_raw_mode_is_clamped_and_honest(solver, targets):
    res = solver.solve(targets, n=3, refine=False, seed=1)
    robot = solver.robot
    assert robot.within_limits(res.joints).all()
    assert (res.iterations == 0).all() and (res.starts == 3).all()
    pos, rot = _independent_errors(robot, res.joints, targets)
    np.testing.assert_allclose(res.pos_err_mm, pos, atol=1e-6)
    np.testing.assert_array_equal(res.success, (pos <= 0.1) & (rot <= 0.1))


def test_raw_samples_beyond_a_limit_are_drawn_again(solver):
    """The flow's samples clamped onto a joint limit are redrawn from fresh latents (REDRAWS); the others stay."""
    from tinode.solver import raw_integrator

    robot, integrator = solver.robot, raw_integrator(solver.model)
    poses = robot.fk(robot.uniform(50, np.random.default_rng(0)))

    def on_a_limit(q, joints=slice(None)):
        q = q[..., joints]
        return ((q <= robot.lower[joints]) | (q >= robot.upper[joints])).any(-1)
    z = np.random.default_rng(5).standard_normal((1000, 7), dtype=np.float32)
    clamped = solver.flow(poses, z, integrator, repeats=20)
    redrawn = solver.sample_raw(poses, np.full(50, 20), 1.0, np.random.default_rng(5), integrator)
    assert on_a_limit(clamped).mean() > 0.05 and on_a_limit(redrawn).mean() < 0.01
    kept = ~on_a_limit(clamped)
    np.testing.assert_array_equal(redrawn[kept], clamped[kept])    # the same latents, the same samples
    assert robot.within_limits(redrawn).all()
    # The raw output of a solve is redrawn alike; a locked joint on its limit is no reason to redraw.
    res = solver.solve(poses.reshape(50, 7), n=20, refine=False, seed=1)
    assert on_a_limit(res.joints).mean() < 0.01
    others = [0, 1, 2, 4, 5, 6]
    held = solver.flow(poses, z[:200], integrator, repeats=4, held={3: float(robot.lower[3])})
    locked = solver.solve(poses.reshape(50, 7), n=4, refine=False, seed=1,
                          locked={"panda_joint4": float(robot.lower[3])})
    assert (locked.joints[..., 3] == robot.lower[3]).all()
    assert on_a_limit(locked.joints, others).mean() < on_a_limit(held, others).mean() / 2


def test_unreachable_target_fails_loudly(solver, targets):
    far = targets[:2].copy()
    far[1, :3] = [3.0, 0.0, 0.5]          # 3 m away: outside the Panda's reach
    res = solver.solve(far, n=2, seed=2, max_starts=6)
    assert res.success[0].all()
    assert not res.success[1].any()
    assert (res.pos_err_mm[1] > 1000).all()  # the error is reported, not hidden
    assert res.starts[1] == 6                  # the start budget bounds the work


def test_starts_of_a_large_round_give_up_and_a_target_left_short_is_refined_in_full(solver, targets, monkeypatch):
    from tinode import solver as solver_module

    far = targets[:40].copy()
    far[5, :3] = [3.0, 0.0, 0.5]          # unreachable
    rounds = []
    refine = IKSolver.refine

    def recorded(self, q0, *args, **kwargs):
        res = refine(self, q0, *args, **kwargs)
        rounds.append((kwargs.get("give_up", False), res.iters.cpu().numpy()))   # a solve's are tensors
        return res
    monkeypatch.setattr(IKSolver, "refine", recorded)
    # One round of 160 starts (above SMALL_ROUND: its starts may give up), the whole budget.
    res = solver.solve(far, n=1, seed=2, max_starts=4, starts_per_solution=4.0)
    assert 4 * len(far) > solver_module.SMALL_ROUND
    give_up, iters = rounds[0]
    assert give_up and (iters[20:24] == solver_module.GIVE_UP_AFTER).all()   # target 5's four starts
    # Its least wrong start was refined on, so it had the full 30 iterations; the error is reported.
    assert not res.success[5, 0] and res.iterations[5, 0] == 30 and res.pos_err_mm[5, 0] > 1000
    assert len(rounds) == 2 and not rounds[1][0]
    assert res.success[np.arange(40) != 5].mean() > 0.9


def test_a_target_whose_flow_starts_keep_failing_gets_uniform_starts(panda_model, targets):
    """A flow that sends every latent to the joints' lower limits solves nothing itself; once a
    target's starts have failed (UNIFORM_BELOW), its later starts are uniform within the limits."""
    solver = IKSolver(panda_model)
    robot = solver.robot
    drawn = []

    def astray(targets, z, **kwargs):
        drawn.append(len(z))
        return torch.as_tensor(np.tile(robot.lower, (len(z), 1)))
    solver.starter.sample = astray
    res = solver.solve(targets[:20], n=1, seed=5)
    assert res.targets_solved >= 0.95
    pos, rot = _independent_errors(robot, res.joints, targets[:20])
    assert (pos[res.success] <= 0.1).all() and (rot[res.success] <= 0.1).all()
    # The flow drew the first rounds, up to the point each target counted as astray; no start of
    # the lower limits is exact, so every exact solution came from a uniform start.
    assert 0 < sum(drawn) < res.starts.sum()
    assert (res.starts <= 32).all()
    # The same targets through the shipped flow: every start is the flow's.
    drawn.clear()
    fair = IKSolver(panda_model)
    inner = fair.starter.sample
    fair.starter.sample = lambda *a, **kw: drawn.append(len(a[1])) or inner(*a, **kw)
    res = fair.solve(targets[:20], n=1, seed=5)
    assert res.targets_solved == 1.0 and sum(drawn) == res.starts.sum()


def test_seed_repeats_and_quaternion_sign_is_irrelevant(solver, targets):
    a = solver.solve(targets[:5], n=2, seed=3)
    b = solver.solve(targets[:5], n=2, seed=3)
    np.testing.assert_array_equal(a.joints, b.joints)
    flipped = targets[:5].copy()
    flipped[:, 3:] *= -1
    c = solver.solve(flipped, n=2, seed=3)
    np.testing.assert_allclose(c.joints, a.joints, atol=1e-9)


def test_single_target_shape(solver, targets):
    res = solver.solve(targets[0], n=4, seed=4)
    assert res.joints.shape == (1, 4, 7)


@pytest.mark.parametrize("bad,needle", [
    (np.zeros((3, 6)), "shape"),
    (np.array([[0, 0, 0.5, np.nan, 0, 0, 0]]), "non-finite"),
    (np.array([[0, 0, 0.5, 0, 0, 0, 0]]), "zero quaternion"),
])
def test_bad_targets(bad, needle):
    with pytest.raises(TinodeError, match=needle):
        as_targets(bad, 1)


def test_tocabi_dual_arm(tocabi_model):
    robot = tocabi_model.robot
    poses = robot.fk(robot.uniform(20, np.random.default_rng(8)))
    res = IKSolver(tocabi_model).solve(poses.reshape(20, 14), n=3, seed=5)
    assert res.joints.shape == (20, 3, 19)
    assert res.targets_solved >= 0.95
    reached = robot.fk(res.joints.reshape(-1, 19)).reshape(20, 3, 2, 7)
    pos, rot = pose_errors(poses[:, None], reached)
    assert (pos.max(-1)[res.success] <= 0.1).all() and (rot.max(-1)[res.success] <= 0.1).all()


def test_bfloat16_products_still_give_exact_solutions(panda_model, targets):
    half = IKSolver(panda_model, backend="taichi-split", matmul="bfloat16")
    full = IKSolver(panda_model, backend="taichi-split", matmul="float32")
    res = half.solve(targets, n=5, seed=0)
    assert res.targets_solved >= 0.99
    pos, rot = _independent_errors(half.robot, res.joints, targets)
    assert (pos[res.success] <= 0.1).all() and (rot[res.success] <= 0.1).all()
    # The raw starts move by bfloat16 rounding only [rad]: typically ~1e-3, well
    # below the flow's own error (a 40 mm median is ~0.05 rad of joint motion).
    # The same latents through both (a raw solve's redraws would pick different rows to redraw).
    z = np.random.default_rng(0).standard_normal((len(targets) * 5, 7), dtype=np.float32)
    poses, integrator = as_targets(targets, 1), full.integrator(refine=False)
    moved = np.abs(half.flow(poses, z, integrator, repeats=5) - full.flow(poses, z, integrator, repeats=5))
    # A few may move further: in the factorized flow a wrist reads its frame from the upstream
    # sample, and near a wrist singularity or a +-pi seam a tiny change there picks another branch.
    assert 0 < np.median(moved) < 5e-3 and np.quantile(moved, 0.99) < 0.05


def test_near_returns_the_reference_when_it_already_reaches(solver):
    robot = solver.robot
    q_true = robot.uniform(1000, np.random.default_rng(21))
    res = solver.solve(robot.fk(q_true).reshape(1000, 7), n=1, near=q_true, seed=0)
    assert (np.abs(res.joints[:, 0] - q_true).max(axis=1) <= 1e-3).mean() >= 0.999
    five = solver.solve(robot.fk(q_true[:100]).reshape(100, 7), n=5, near=q_true[:100], seed=1)
    dist = np.linalg.norm(five.joints - q_true[:100, None], axis=2)
    assert (np.diff(dist, axis=1) >= 0).all() and five.success.mean() >= 0.99
    # Without the reference, the first solution is almost never the reference itself.
    plain = solver.solve(robot.fk(q_true[:100]).reshape(100, 7), n=5, seed=1)
    assert np.linalg.norm(plain.joints - q_true[:100, None], axis=2).min(axis=1).mean() > dist[:, 0].mean()


def test_distinct_solutions_are_far_apart_and_exact(solver, targets):
    robot = solver.robot
    res = solver.solve(targets, n=10, min_distance=0.5, seed=2)
    # 92 % of these targets get their 10 within the start budget on average (seeds 0-5, 88-94 %
    # each, the round sizing of 2026-12-18 and the one before alike).
    assert res.targets_solved >= 0.85
    for t in range(len(targets)):
        q = res.joints[t, res.success[t]]
        pair = np.linalg.norm(q[:, None] - q[None], axis=2) + 10 * np.eye(len(q))
        assert pair.min() >= 0.5
    pos, rot = _independent_errors(robot, res.joints, targets)
    assert (pos[res.success] <= 0.1 + 1e-6).all() and (rot[res.success] <= 0.1 + 1e-6).all()


def test_near_and_distinct_refuse_bad_values(solver, targets):
    with pytest.raises(TinodeError, match=r"near must have shape \(7,\) or \(50, 7\)"):
        solver.solve(targets, near=np.zeros((3, 7)))
    with pytest.raises(TinodeError, match="non-finite"):
        solver.solve(targets, near=np.full(7, np.nan))
    with pytest.raises(TinodeError, match="min_distance: must not be negative"):
        solver.solve(targets, min_distance=-1)
    with pytest.raises(TinodeError, match="need refinement"):
        solver.solve(targets, near=np.zeros(7), refine=False)


def test_locked_joint_keeps_its_value_exactly(solver):
    robot = solver.robot
    q = robot.uniform(1000, np.random.default_rng(9))
    q[:, 0] = 0.3
    targets = robot.fk(q).reshape(1000, 7)
    res = solver.solve(targets, n=1, locked={"panda_joint1": 0.3}, seed=0)
    assert (res.joints[..., 0] == 0.3).all()
    assert res.exact_rate >= 0.99
    pos, rot = _independent_errors(robot, res.joints[:100], targets[:100])
    ok = res.success[:100]
    assert (pos[ok] <= 0.1 + 1e-6).all() and (rot[ok] <= 0.1 + 1e-6).all()
    raw = solver.solve(targets[:5], n=2, locked={"panda_joint1": 0.3}, refine=False, seed=0)
    assert (raw.joints[..., 0] == 0.3).all()
    with pytest.raises(TinodeError, match="unknown joint 'elbow'"):
        solver.solve(targets[:2], locked={"elbow": 0.0})
    with pytest.raises(TinodeError, match="outside its limits"):
        solver.solve(targets[:2], locked={"panda_joint4": 0.5})


def _turned_about_z(poses, angles):
    """(k, 7) poses turned about their own z axes by (k,) angles [rad]."""
    out = poses.copy()
    out[:, 3:] = tinode.pose.quat_mul(poses[:, 3:], tinode.pose.axis_angle_quat(np.array([0.0, 0, 1]), angles))
    return out


def test_position_only_bounds_reach_positions_with_any_rotation(solver):
    robot = solver.robot
    rng = np.random.default_rng(31)
    targets = robot.fk(robot.uniform(1000, rng)).reshape(1000, 7)
    targets[:, 3:] = tinode.pose.axis_angle_quat(rng.standard_normal((1000, 3)), rng.uniform(0, np.pi, 1000))
    res = solver.solve(targets, n=1, seed=0, bounds=[0, 0, 0, np.inf, np.inf, np.inf])
    pos, rot = _independent_errors(robot, res.joints, targets)
    assert ((pos[:, 0] <= 0.1) & res.success[:, 0]).mean() >= 0.99
    assert (res.rot_err_deg == 0).all()                       # rotation is free: no error beyond it
    # And the random rotations were not met: the starts lean towards them (the flow sees them; the
    # distilled start flow of 2026-12-18 more than the one before: median 17.6 against over 30 deg),
    # refinement does not pursue them.
    assert (rot[:, 0] > 1.0).mean() > 0.8, np.median(rot)
    # Unbounded, most of those targets (position reachable, rotation not) fail.
    assert solver.solve(targets[:200], n=1, seed=0).exact_rate < 0.9


def test_free_rotation_about_the_tool_axis(solver):
    robot = solver.robot
    rng = np.random.default_rng(32)
    poses = robot.fk(robot.uniform(300, rng)).reshape(300, 7)
    targets = _turned_about_z(poses, rng.uniform(-np.pi, np.pi, 300))
    res = solver.solve(targets, n=2, seed=0, bounds=[0, 0, 0, 0, 0, np.inf])
    assert res.exact_rate >= 0.99
    k, n, dof = res.joints.shape
    T = yourdfpy_fk(REPO / "robots" / "panda.urdf", robot.joint_names, robot.ee_links, robot.base,
                    res.joints.reshape(k * n, dof))[:, 0]
    z_target = tinode.pose.quat_to_matrix(np.repeat(targets[:, 3:], n, 0))[:, :, 2]
    tilt = np.degrees(np.arccos(np.clip((T[:, :3, 2] * z_target).sum(-1), -1, 1)))
    pos = 1000 * np.linalg.norm(T[:, :3, 3] - np.repeat(targets[:, :3], n, 0), axis=-1)
    ok = res.success.ravel()
    assert tilt[ok].max() <= 0.1 and pos[ok].max() <= 0.1


def test_bounds_per_end_effector_on_tocabi(tocabi_model):
    robot = tocabi_model.robot
    rng = np.random.default_rng(33)
    poses = robot.fk(robot.uniform(100, rng))
    poses[:, 0, 3:] = tinode.pose.axis_angle_quat(rng.standard_normal((100, 3)), rng.uniform(0, np.pi, 100))
    bounds = [[0, 0, 0, np.inf, np.inf, np.inf], [0, 0, 0, 0, 0, 0]]  # left: position only; right: whole pose
    res = IKSolver(tocabi_model).solve(poses.reshape(100, 14), n=1, seed=0, bounds=bounds)
    assert res.exact_rate >= 0.97
    reached = robot.fk(res.joints[:, 0])
    pos, rot = pose_errors(poses, reached)
    ok = res.success[:, 0]
    assert pos[ok].max() <= 0.1 and rot[ok, 1].max() <= 0.1
    assert (rot[:, 0] > 1.0).mean() > 0.8, np.median(rot[:, 0])    # the left arm's rotation was free


def test_bad_bounds_are_refused(solver, targets):
    with pytest.raises(TinodeError, match="bounds: need 6 values"):
        solver.solve(targets, bounds=[0, 0, 0, 0, 0])
    with pytest.raises(TinodeError, match="must not be negative"):
        solver.solve(targets, bounds=[0, 0, 0, 0, 0, -1])


def test_near_moves_the_nearest_solution_along_the_null_space(solver, monkeypatch):
    """References off every solution: the null-space rounds bring the first solution nearer, still exact."""
    import tinode.solver as solver_module

    robot = solver.robot
    rng = np.random.default_rng(41)
    q_true = robot.uniform(300, rng)
    ref = np.clip(q_true + 0.3 * rng.standard_normal(q_true.shape), robot.lower, robot.upper)
    targets = robot.fk(q_true).reshape(300, 7)
    polished = solver.solve(targets, n=1, near=ref, seed=0)
    monkeypatch.setattr(solver_module, "NEAR_ROUNDS", 0)
    plain = solver.solve(targets, n=1, near=ref, seed=0)
    d_polished = np.linalg.norm(polished.joints[:, 0] - ref, axis=1)
    d_plain = np.linalg.norm(plain.joints[:, 0] - ref, axis=1)
    assert (d_polished <= d_plain + 1e-12).all() and d_polished.mean() < d_plain.mean() - 1e-3
    assert polished.exact_rate >= 0.99
    pos, rot = _independent_errors(robot, polished.joints, targets)
    ok = polished.success
    assert (pos[ok] <= 0.1 + 1e-6).all() and (rot[ok] <= 0.1 + 1e-6).all()
    np.testing.assert_allclose(polished.pos_err_mm, pos, atol=1e-6)


@pytest.mark.parametrize("k, n, starts_per_solution, per_target", [(4, 2, 2.0, 9), (40, 2, 2.0, 4), (200, 1, 1.2, 1)])
def test_rounds_are_sized_at_the_mean_and_small_ones_for_a_sure_finish(solver, monkeypatch, k, n,
                                                                      starts_per_solution, per_target):
    """At a 50 % exact rate, n = 2 plans 2 / 0.5 = 4 starts a target; a round of at most SMALL_ROUND
    planned starts takes (2 + 2.33 sqrt(2 x 0.5)) / 0.5 -> 9 instead. n = 1 at 83 % plans one start
    (the mean plus one deviation would have been two)."""
    from tinode import solver as solver_module

    sizes = []
    refine = IKSolver.refine

    def counted(self, q0, *args, **kwargs):
        sizes.append(len(q0))
        return refine(self, q0, *args, **kwargs)
    monkeypatch.setattr(IKSolver, "refine", counted)
    assert 4 * 4 <= solver_module.SMALL_ROUND < min(40 * 4, 200)
    robot = solver.robot
    targets = robot.fk(robot.uniform(k, np.random.default_rng(7))).reshape(k, 7)
    res = solver.solve(targets, n=n, seed=3, starts_per_solution=starts_per_solution)
    # A small round on the CPU is refined by the held refinement (_quick), in one round.
    first = sizes[0] if sizes else int(res.starts.sum())
    assert first == k * per_target
    assert res.targets_solved == 1.0


def test_a_small_solve_is_one_round_on_held_buffers(solver, targets, monkeypatch):
    """A few targets without controls are solved in one round by _quick: n exact solutions each by
    yourdfpy's FK, repeatable by seed; only a target that round leaves short enters the round loop."""
    seen = []
    rounds = IKSolver._rounds

    def counted(self, job, n):
        seen.append(len(job.targets))
        return rounds(self, job, n)
    monkeypatch.setattr(IKSolver, "_rounds", counted)
    assert solver.starter.numpy_ready(5 * 5)     # 5 starts a target: the fused kernel's batch
    res = solver.solve(targets[:5], n=3, seed=11)
    again = solver.solve(targets[:5], n=3, seed=11)
    other = solver.solve(targets[:5], n=3, seed=12)
    assert all(k < 5 for k in seen)
    assert res.joints.shape == (5, 3, 7) and res.success.all()
    pos, rot = _independent_errors(solver.robot, res.joints, targets[:5])
    assert (pos <= 0.1 + 1e-6).all() and (rot <= 0.1 + 1e-6).all()
    np.testing.assert_allclose(res.pos_err_mm, pos, atol=1e-6)
    assert res.starts.min() >= 3 and np.median(res.starts) == res.starts.min()
    np.testing.assert_array_equal(res.joints, again.joints)
    assert np.abs(res.joints - other.joints).max() > 1e-3


@pytest.mark.parametrize("settings", [{"min_distance": 0.1}, {"near": "q"}, {"locked": {"panda_joint1": 0.2}},
                                      {"far": True}])
def test_controls_and_targets_left_short_go_to_the_round_loop(solver, targets, monkeypatch, settings):
    """What the one-round path does not do (distinct solutions, a reference, locked joints), and a
    target no start reaches, are solved by the round loop: the answers are the full solve's."""
    entered = []
    rounds = IKSolver._rounds

    def counted(self, job, n):
        entered.append(n)
        return rounds(self, job, n)
    monkeypatch.setattr(IKSolver, "_rounds", counted)
    poses = targets[:2].copy()
    kw = dict(settings)
    if kw.pop("far", False):
        poses[1, :3] = 10.0                    # out of reach
    if kw.get("near") == "q":
        kw["near"] = solver.robot.uniform(2, np.random.default_rng(0))
    res = solver.solve(poses, n=1, seed=5, **kw)
    assert entered == [1]
    assert res.starts.min() >= 1
    if settings.get("far"):
        assert res.success[0].all() and not res.success[1].any()
    else:
        assert res.success.all()


def test_an_arm_without_redundancy_gets_its_isolated_solutions_exactly(tmp_path):
    """examples/arm6_offset.urdf (a UR5's offsets, five +-2 pi joints, up to eight isolated solutions a
    target), a flow trained for a few steps: every answer exact by yourdfpy and within the limits, four of
    them pairwise 0.5 rad apart (other branches, or the same one a turn away)."""
    from tinode.distributed import World
    from tinode.settings import TrainSettings
    from tinode.train import Trainer

    urdf = REPO / "examples" / "arm6_offset.urdf"
    robot = tinode.load_robot(str(urdf))
    settings = TrainSettings(width=16, depth=2, batch=64, steps=20, val_every="0", checkpoint_every="0",
                             val_targets=20, chunk=512).validate()
    Trainer(robot, settings, tmp_path / "arm6.tinode", World("cpu")).run()
    s = IKSolver(tinode.load_model(tmp_path / "arm6.tinode"))
    targets = robot.fk(robot.uniform(12, np.random.default_rng(3))).reshape(12, 7)
    res = s.solve(targets, n=4, seed=0, min_distance=0.5)
    assert res.targets_solved >= 11 / 12 and robot.within_limits(res.joints).all()
    pos, rot = independent_errors(urdf, robot, res.joints, targets)
    assert (pos[res.success] <= 0.1).all() and (rot[res.success] <= 0.1).all()
    for joints, ok in zip(res.joints, res.success):
        q = joints[ok]
        gaps = np.linalg.norm(q[:, None] - q[None], axis=-1)[np.triu_indices(len(q), 1)]
        assert (gaps >= 0.5 - 1e-9).all()
