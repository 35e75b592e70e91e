"""The chain-factorized flow: the split rule, the frames between factors, folding, sampling, likelihood."""

from __future__ import annotations

import tempfile

import numpy as np
import pytest
import torch
import yourdfpy

from tinode import TinodeError, load_robot
from tinode.chainflow import ChainFlow, ChainSampler, FlowInputs, configs_for
from tinode.factors import (SPHERICAL_SHARE, WRIST_SHIFT_SHARE, axes_offset, conditions, describe, from_description,
                            robot_reach, split, stages, wrist_offsets, wrist_points, wrists)
from tinode.flow import log_prob
from tinode.errors import SettingError
from tinode.folding import TURN, FlowSpace, fold, unwrap
from tinode.kernels import fk as kfk
from tinode.settings import TrainSettings

from conftest import REPO, upstream
from reference import pose_matrices, yourdfpy_fk

ARM7 = REPO / "examples" / "arm7_wide.urdf"
ARM6 = REPO / "examples" / "arm6_offset.urdf"


def joint_names(robot, factor):
    return [robot.joint_names[j] for j in factor.joints]


def path_joints(robot, e):
    """Active-joint index of every chain node on end effector e's path, base first (-1: a fixed joint)."""
    nodes = np.flatnonzero(robot.chain.node_int[:, kfk.I_ANC + e])
    return [int(robot.chain.node_int[k, kfk.I_QIDX]) for k in nodes]


def child_link_poses(robot, joints, q):
    """(N, len(joints), 4, 4) yourdfpy poses of the child links of these active joints at (N, dof) q."""
    with tempfile.NamedTemporaryFile("w", suffix=".urdf") as fh:
        fh.write(robot.urdf_text)
        fh.flush()
        urdf = yourdfpy.URDF.load(fh.name, load_meshes=False, build_collision_scene_graph=False)
        child = {j.name: j.child for j in urdf.robot.joints}
        return yourdfpy_fk(fh.name, robot.joint_names, [child[robot.joint_names[j]] for j in joints], robot.base, q)


def test_split_panda_is_shoulder_and_elbow_then_wrist():
    robot = load_robot("panda")
    up, wrist = split(robot)
    assert joint_names(robot, up) == [f"panda_joint{i}" for i in range(1, 5)] and up.ee is None
    assert joint_names(robot, wrist) == [f"panda_joint{i}" for i in range(5, 8)] and wrist.ee == 0
    assert up.cond_dim(1) == 9 and wrist.cond_dim(1) == 6


def test_split_tocabi_waist_then_each_arm_then_each_wrist():
    robot = load_robot("tocabi")
    factors = split(robot)
    waist, arm_l, arm_r, wrist_l, wrist_r = factors
    assert joint_names(robot, waist) == ["Waist1_Joint", "Waist2_Joint", "Upperbody_Joint"]
    assert waist.ee is None and waist.cond_dim(2) == 18
    for arm, wrist, side, e in ((arm_l, wrist_l, "L", 0), (arm_r, wrist_r, "R", 1)):
        assert joint_names(robot, arm) == [f"{side}_{n}_Joint" for n in ("Shoulder1", "Shoulder2", "Shoulder3",
                                                                          "Armlink", "Elbow")]
        assert arm.ee == e and not arm.rotation_only and arm.cond_dim(2) == 9
        assert joint_names(robot, wrist) == [f"{side}_Forearm_Joint", f"{side}_Wrist1_Joint", f"{side}_Wrist2_Joint"]
        assert wrist.ee == e and wrist.rotation_only and wrist.cond_dim(2) == 6
    # The arms hang from the waist's last link; each wrist from its arm's.
    assert arm_l.frame_node == arm_r.frame_node >= 0
    assert stages(robot.chain, factors) == [[0], [1, 2], [3, 4]]
    # Without the arm level: waist and arms together, then the wrists.
    up, left, right = split(robot, arms=False)
    assert up.dof == 13 and stages(robot.chain, (up, left, right)) == [[0], [1, 2]]


def test_split_keeps_one_flow_where_no_wrist_can_orient_the_tool():
    planar = load_robot("planar3")
    (only,) = split(planar)
    assert only.joints == (0, 1, 2) and only.ee is None
    (single,) = split(load_robot("panda"), wrist=0)
    assert single.dof == 7
    with pytest.raises(TinodeError, match="wrist: end effector 'tool'"):
        split(planar, wrist=3)  # all three joints: none would stay upstream


def test_split_explicit_wrist_size_and_bad_values():
    robot = load_robot("panda")
    up, wrist = split(robot, wrist=2)
    assert up.dof == 5 and joint_names(robot, wrist) == ["panda_joint6", "panda_joint7"]
    with pytest.raises(TinodeError, match="wrist"):
        split(robot, wrist=7)
    with pytest.raises(TinodeError, match="wrist"):
        split(robot, wrist=-1)


@pytest.mark.parametrize("name, ee", [("panda", None), ("tocabi", None), ("panda_arm.urdf", "panda_hand"),
                                      ("dyros_tocabi.urdf", ["L_Wrist2_Link", "R_Wrist2_Link"])])
def test_wrist_frames_match_yourdfpy_link_poses(name, ee, rng):
    """FK between the factors places each factor's frame link where yourdfpy puts that link (real URDFs too)."""
    robot = load_robot(upstream(name) if name.endswith(".urdf") else name, ee=ee)
    factors = split(robot)
    inputs = FlowInputs(robot, FlowSpace.of(robot), factors)
    q = robot.uniform(20, rng)
    frames = inputs.frames(q)
    # A factor's frame link is the child of the last joint above it on its end effector's path.
    above = []
    for f in factors[1:]:
        path = path_joints(robot, f.ee)
        first = next(k for k, j in enumerate(path) if j in f.joints)
        above.append([j for j in path[:first] if j >= 0][-1])
    ref = child_link_poses(robot, above, q)
    np.testing.assert_allclose(pose_matrices(frames), ref, atol=1e-9)


def test_wrist_condition_is_the_target_rotation_seen_from_the_frame(rng):
    robot = load_robot("panda")
    factors = split(robot)
    q = robot.uniform(50, rng)
    poses = robot.fk(q)
    inputs = FlowInputs(robot, FlowSpace.of(robot), factors)
    up, wrist = conditions(factors, poses, inputs.frames(q)).values()
    assert up.shape == (50, 9) and wrist.shape == (50, 6)
    # Columns of a rotation: unit length and orthogonal.
    a, b = wrist[:, :3], wrist[:, 3:]
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose((a * b).sum(axis=1), 0, atol=1e-12)
    # Of true joints it depends on the wrist joints alone: other upstream joints, same wrist, same condition.
    q2 = q.copy()
    q2[:, :4] = robot.uniform(50, rng)[:, :4]
    _, again = conditions(factors, robot.fk(q2), inputs.frames(q2)).values()
    np.testing.assert_allclose(again, wrist, atol=1e-9)
    assert np.abs(up - conditions(factors, robot.fk(q2), inputs.frames(q2))[0]).max() > 1e-3


def test_wrist_pose_condition_and_frame_noise(rng):
    """wrist_condition='pose' gives the wrist its relative position too; frame noise moves only framed conditions."""
    robot = load_robot("panda")
    factors = split(robot, wrist_condition="pose")
    assert [f.cond_dim(1) for f in factors] == [9, 9] and not factors[1].rotation_only
    described = describe(robot, factors)
    assert described[1]["condition"] == "pose" and from_description(robot, described, "test") == factors
    q = robot.uniform(200, rng)
    poses = robot.fk(q)
    exact = FlowInputs(robot, FlowSpace.of(robot), factors)
    noisy = FlowInputs(robot, FlowSpace.of(robot), factors, frame_noise=0.05)
    qn, conds = exact(q, poses)
    qn2, conds2 = noisy(q, poses, np.random.default_rng(3))
    np.testing.assert_array_equal(qn2, qn)                    # the joints to learn stay the true ones
    np.testing.assert_array_equal(conds2[0], conds[0])        # the first factor has no frame
    moved = np.abs(conds2[1] - conds[1]).max(axis=1)
    assert moved.min() > 0 and np.median(moved) < 0.2         # every frame moved, by a small amount
    _, again = noisy(q, poses, np.random.default_rng(3))
    np.testing.assert_array_equal(again[1], conds2[1])        # fixed by the generator
    _, without = noisy(q, poses)
    np.testing.assert_array_equal(without[1], conds[1])       # no generator, no noise (sampling, evaluation)
    with pytest.raises(TinodeError, match="wrist condition"):
        split(robot, wrist_condition="position")


def _axes_miss_by_yourdfpy(robot, joints, q) -> float:
    """axes_offset's figure from yourdfpy's joint frames: per configuration the least-squares point of
    the axis lines (sum over axes of (I - a a^T) (c - p) = 0) and its largest distance from one, median."""
    with tempfile.NamedTemporaryFile("w", suffix=".urdf") as fh:
        fh.write(robot.urdf_text)
        fh.flush()
        urdf = yourdfpy.URDF.load(fh.name, load_meshes=False, build_collision_scene_graph=False)
        axis = {j.name: np.asarray(j.axis, dtype=float) for j in urdf.robot.joints}
    frames = child_link_poses(robot, joints, q)                         # a joint's frame is its child link's
    miss = []
    for per_config in frames:
        points = per_config[:, :3, 3]
        axes = np.stack([T[:3, :3] @ axis[robot.joint_names[j]] for T, j in zip(per_config, joints)])
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        P = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
        c = np.linalg.lstsq(P.sum(0), np.einsum("kij,kj->i", P, points), rcond=None)[0]
        miss.append(max(np.linalg.norm(Pk @ (c - p)) for Pk, p in zip(P, points)))
    return float(np.median(miss))


@pytest.mark.parametrize("name, spherical", [(str(ARM7), True), (str(ARM6), False), ("panda", False)])
def test_auto_wrist_sees_the_pose_where_its_axes_miss_a_common_point(name, spherical):
    """axes_offset against yourdfpy's joint axes; 'auto' gives the spherical wrist the rotation, an offset one the pose."""
    robot = load_robot(name)
    factors = split(robot, wrist_condition="auto", wrist_point=True, reach=None)
    wrist = factors[wrists(robot.chain, factors)[0]]
    q = robot.uniform(64, np.random.default_rng(0))                    # axes_offset's configurations
    ref = _axes_miss_by_yourdfpy(robot, wrist.joints, q)
    assert axes_offset(robot, wrist.ee, wrist.joints) == pytest.approx(ref, abs=1e-6)
    reach = robot_reach(robot)
    # The limits of the rule's threshold, far from these robots: 0.0002 m against 0.047-0.053 m.
    assert (ref < 0.1 * SPHERICAL_SHARE * reach) if spherical else (ref > 3 * SPHERICAL_SHARE * reach)
    assert wrist.rotation_only == spherical and wrist.condition == ("rotation" if spherical else "pose+wrist")
    assert [f.rotation_only for f in split(robot, wrist_condition="rotation", reach=None)] == [
        f is wrist for f in factors]                                    # 'rotation' as before, whatever the wrist
    # The reach: largest base-to-tool distance over the same kind of sample, within the arm's link lengths.
    assert np.linalg.norm(robot.fk(q)[..., :3], axis=-1).max() <= reach < 1.3


def test_automatic_wrist_shift_is_a_share_of_the_reach():
    panda, arm7 = load_robot("panda"), load_robot(str(ARM7))
    auto = TrainSettings(steps=1).validate()
    assert auto.wrist_condition == "auto" and auto.wrist_shift is None
    pose = split(panda, wrist_condition="auto", wrist_point=True, reach=None)
    assert auto.shift_for(panda, pose) == pytest.approx(WRIST_SHIFT_SHARE * robot_reach(panda), abs=5e-4)
    assert 0.05 < auto.shift_for(panda, pose) < 0.07               # the 0.06 m the shipped wrists trained with
    assert auto.shift_for(arm7, split(arm7, wrist_condition="auto", reach=None)) == 0.0   # a spherical wrist: none
    assert TrainSettings(steps=1, wrist_shift=0.02).shift_for(panda, pose) == 0.02
    with pytest.raises(SettingError, match="wrist_shift: no wrist of arm7_wide sees the pose"):
        TrainSettings(steps=1, wrist_shift=0.02).shift_for(arm7, split(arm7, wrist_condition="auto", reach=None))
    with pytest.raises(SettingError, match="wrist_shift: moves the frame"):
        TrainSettings(steps=1, wrist_condition="rotation", wrist_shift=0.02).validate()


def test_wrists_are_the_factors_holding_each_last_joint():
    panda, tocabi = load_robot("panda"), load_robot("tocabi")
    assert wrists(panda.chain, split(panda, reach=None)) == [2]
    factors = split(tocabi, reach=None)
    found = wrists(tocabi.chain, factors)
    assert [joint_names(tocabi, factors[k])[-1] for k in found] == ["L_Wrist2_Joint", "R_Wrist2_Joint"]
    assert wrists(panda.chain, split(panda, wrist=0)) == []


def test_wrist_shift_moves_only_where_a_pose_wrist_sees_the_target(rng):
    """The shift translates the wrist's frame: its rotation columns stay exact, its position and wrist point
    move by one vector of the shift's std, and no other factor's condition changes."""
    robot = load_robot("panda")
    factors = split(robot, wrist_condition="pose", wrist_point=True, reach=None)
    assert [f.condition for f in factors] == ["pose+wrist"] * 3
    q = robot.uniform(4000, rng)
    poses = robot.fk(q)
    _, exact = FlowInputs(robot, FlowSpace.of(robot), factors)(q, poses)
    shifted = FlowInputs(robot, FlowSpace.of(robot), factors, wrist_shift=0.03)
    _, moved = shifted(q, poses, np.random.default_rng(4))
    for k in (0, 1):
        np.testing.assert_array_equal(moved[k], exact[k])
    wrist_before, wrist_after = exact[2].astype(np.float64), moved[2].astype(np.float64)
    np.testing.assert_allclose(wrist_after[:, 3:9], wrist_before[:, 3:9], atol=1e-6)   # rotation columns
    shift = wrist_after[:, :3] - wrist_before[:, :3]
    np.testing.assert_allclose(wrist_after[:, 9:12] - wrist_before[:, 9:12], shift, atol=1e-5)
    assert np.std(shift) == pytest.approx(0.03, rel=0.05)                              # in the frame: a rotation
    _, sampling = shifted(q, poses)
    np.testing.assert_array_equal(sampling[2], exact[2])                               # no generator, no shift
    rotation = split(robot, reach=None)
    _, plain = FlowInputs(robot, FlowSpace.of(robot), rotation, wrist_shift=0.03)(q, poses, np.random.default_rng(4))
    _, plain0 = FlowInputs(robot, FlowSpace.of(robot), rotation)(q, poses)
    np.testing.assert_array_equal(plain[2], plain0[2])                                 # a rotation wrist: nothing


@pytest.mark.parametrize("name", ["panda", "tocabi", str(ARM7)])
def test_wrist_point_is_where_the_last_joint_sits_for_every_configuration(name, rng):
    """The target pose alone places it: yourdfpy's pose of the last joint's child link, at random joints."""
    robot = load_robot(name)
    offsets = wrist_offsets(robot)
    q = robot.uniform(30, rng)
    points = wrist_points(robot.fk(q), offsets)
    last = [[j for j in path_joints(robot, e) if j >= 0][-1] for e in range(robot.n_ee)]
    ref = child_link_poses(robot, last, q)
    np.testing.assert_allclose(points, ref[..., :3, 3], atol=1e-9)
    if name == "panda":  # joint 7 sits 0.107 m behind the hand, along its z axis
        np.testing.assert_allclose(offsets, [[0, 0, -0.107]], atol=1e-12)


def test_wrist_point_conditions_and_model_description(rng):
    robot = load_robot("tocabi")
    factors = split(robot, wrist_point=True)
    assert [f.condition for f in factors] == ["pose+wrist"] * 3 + ["rotation"] * 2
    assert [f.cond_dim(2) for f in factors] == [24, 12, 12, 6, 6]
    assert from_description(robot, describe(robot, factors), "test") == factors
    inputs = FlowInputs(robot, FlowSpace.of(robot), factors)
    q = robot.uniform(20, rng)
    poses = robot.fk(q)
    conds = conditions(factors, poses, inputs.frames(q), offsets=inputs.offsets)
    plain = conditions(split(robot), poses, inputs.frames(q))
    np.testing.assert_array_equal(conds[0][:, :18], plain[0])
    np.testing.assert_allclose(conds[0][:, 18:].reshape(20, 2, 3), wrist_points(poses, inputs.offsets))
    # An arm sees its wrist point from its shoulder: TOCABI's end effector is the last joint's link itself.
    np.testing.assert_allclose(conds[1][:, 9:], conds[1][:, :3], atol=1e-12)


def test_reach_factors_place_the_wrist_from_the_link_above_them(rng):
    robot = load_robot("panda")
    factors = split(robot, wrist_point=True, reach=3)
    assert [f.joints for f in factors] == [(0,), (1, 2, 3), (4, 5, 6)]
    shoulder, reach, wrist = factors
    assert shoulder.ee is None and reach.ee == 0 and not reach.rotation_only and reach.wrist_point
    assert stages(robot.chain, factors) == [[0], [1], [2]]
    assert from_description(robot, describe(robot, factors), "m") == factors
    # The reach factor's condition depends on joint 1 only through its frame: another joint 1, same condition
    # once joints 2-7 are the same; the shoulder's condition is the target's alone.
    inputs = FlowInputs(robot, FlowSpace.of(robot), factors)
    q = robot.uniform(20, rng)
    conds = conditions(factors, robot.fk(q), inputs.frames(q), offsets=inputs.offsets)
    q2 = q.copy()
    q2[:, 0] = robot.uniform(20, rng)[:, 0]
    again = conditions(factors, robot.fk(q2), inputs.frames(q2), offsets=inputs.offsets)
    np.testing.assert_allclose(again[1], conds[1], atol=1e-9)
    assert np.abs(again[0] - conds[0]).max() > 1e-3
    # TOCABI: each arm's last three joints above its wrist, the rest of the arm above them.
    tocabi = load_robot("tocabi")
    names = [joint_names(tocabi, f) for f in split(tocabi, wrist_point=True, reach=3)]
    assert names[1] == ["L_Shoulder1_Joint", "L_Shoulder2_Joint"]
    assert names[3] == ["L_Shoulder3_Joint", "L_Armlink_Joint", "L_Elbow_Joint"]
    with pytest.raises(TinodeError, match="reach: end effector 'panda_hand' has 4 joints above its wrist"):
        split(robot, reach=4)
    with pytest.raises(TinodeError, match="no wrist factor"):
        split(load_robot("planar3"), reach=1)
    with pytest.raises(TinodeError, match="reach"):
        split(robot, wrist=0, reach=3)


def test_automatic_reach_takes_three_joints_wherever_they_fit():
    # The default: the Panda and TOCABI as with reach=3; where three joints would leave none above the
    # wrist (a 6-joint arm) or there is no wrist (planar3), no reach factor and no error.
    for robot in (load_robot("panda"), load_robot("tocabi")):
        assert split(robot, wrist_point=True, reach=None) == split(robot, wrist_point=True, reach=3)
    six = load_robot("panda", base="panda_link1")
    assert six.dof == 6 and split(six, reach=None) == split(six, reach=0) and len(split(six, reach=0)) == 2
    with pytest.raises(TinodeError, match="3 joints above its wrist"):
        split(six, reach=3)
    planar = load_robot("planar3")
    assert split(planar, reach=None) == split(planar, reach=0)
    with pytest.raises(TinodeError, match="reach: must be 0"):
        split(load_robot("panda"), reach=-1)


def test_an_arm_sees_its_target_from_its_shoulder(rng):
    """TOCABI's arm factors: relative position and rotation, which depend on the arm's own joints only."""
    robot = load_robot("tocabi")
    factors = split(robot)
    inputs = FlowInputs(robot, FlowSpace.of(robot), factors)
    q = robot.uniform(30, rng)
    conds = conditions(factors, robot.fk(q), inputs.frames(q))
    assert [conds[k].shape[1] for k in range(5)] == [18, 9, 9, 6, 6]
    q2 = q.copy()
    q2[:, list(factors[0].joints)] = robot.uniform(30, rng)[:, list(factors[0].joints)]  # another waist
    again = conditions(factors, robot.fk(q2), inputs.frames(q2))
    for k in (1, 2, 3, 4):
        np.testing.assert_allclose(again[k], conds[k], atol=1e-9)
    assert np.abs(again[0] - conds[0]).max() > 1e-3


def test_folding_round_trips_on_an_arm_with_4pi_joints(rng):
    robot = load_robot(str(ARM7))
    space = FlowSpace.of(robot)
    assert space.folded.tolist() == [True, False, True, False, True, False, True]
    np.testing.assert_allclose(space.upper - space.lower, np.where(space.folded, TURN, robot.upper - robot.lower))
    assert robot.within_limits(space.lower) and robot.within_limits(space.upper)
    q = robot.uniform(500, rng)
    folded = fold(q, space.lower, space.folded)
    # Same pose, within the window and the limits, and only whole turns away.
    np.testing.assert_allclose(robot.fk(folded)[..., :3], robot.fk(q)[..., :3], atol=1e-9)
    from tinode.pose import pose_errors
    assert pose_errors(robot.fk(q), robot.fk(folded))[1].max() < 1e-6
    assert ((folded >= space.lower - 1e-12) & (folded <= space.upper + 1e-12)).all()
    turns = (folded - q) / TURN
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)
    assert np.array_equal(folded[:, ~space.folded], q[:, ~space.folded])
    # Normalize/denormalize is the fold.
    np.testing.assert_allclose(space.denormalize(space.normalize(q)), folded, atol=1e-12)


def test_flow_space_of_an_arm_without_wide_joints_is_its_limits(rng):
    robot = load_robot("panda")
    space = FlowSpace.of(robot)
    assert not space.folded.any()
    np.testing.assert_array_equal(space.lower, robot.lower)
    q = robot.uniform(100, rng)
    x = space.normalize(q)
    assert x.min() >= -1 and x.max() <= 1
    np.testing.assert_allclose(space.denormalize(x), q, atol=1e-12)
    # Raw network output beyond [-1, 1] comes back clamped to the limits.
    np.testing.assert_array_equal(space.denormalize(np.full((1, 7), 3.0))[0], robot.upper)


def test_unwrap_follows_the_previous_waypoint_within_limits():
    robot = load_robot(str(ARM7))
    space = FlowSpace.of(robot)
    # Joint 1 sweeps through its window's edge at +pi; folded, it jumps by a turn.
    sweep = np.linspace(2.5, 4.0, 30)
    traj = np.zeros((30, robot.dof))
    traj[:, 0] = fold(sweep[:, None] * np.eye(robot.dof)[0], space.lower, space.folded)[:, 0]
    assert np.abs(np.diff(traj[:, 0])).max() > 6
    out = unwrap(traj, robot.lower, robot.upper, space.folded)
    np.testing.assert_allclose(out[:, 0], sweep, atol=1e-12)
    # Never past the limits: near the upper limit the next turn would leave them, so the value stays.
    edge = np.zeros((2, robot.dof))
    edge[:, 0] = [6.2, -0.2]
    assert unwrap(edge, robot.lower, robot.upper, space.folded)[1, 0] == pytest.approx(-0.2 + TURN)
    edge[:, 0] = [6.2, 0.5]
    assert unwrap(edge, robot.lower, robot.upper, space.folded)[1, 0] == pytest.approx(0.5)


def tiny_flow(robot, width=24, seed=0, **split_kw):
    torch.manual_seed(seed)
    factors = split(robot, **split_kw)
    flow = ChainFlow(factors, configs_for(robot, factors, width, 2, "silu"))
    with torch.no_grad():  # a non-trivial field: default init is near zero in the last layer's gates
        for p in flow.parameters():
            p.mul_(3.0)
    return flow.eval()


@pytest.mark.parametrize("name, split_kw", [("panda", {}), ("tocabi", {}), (str(ARM7), {}),
                                            ("panda", {"wrist_condition": "pose"}), ("panda", {"wrist_point": True}),
                                            ("panda", {"wrist_point": True, "reach": 3})])
def test_torch_and_taichi_sampling_agree(name, split_kw, rng):
    robot = load_robot(name)
    flow = tiny_flow(robot, **split_kw)
    space = FlowSpace.of(robot)
    targets = robot.fk(robot.uniform(6, rng))
    z = rng.standard_normal((6 * 5, robot.dof)).astype(np.float32)
    ref = ChainSampler(robot, space, flow, backend="torch").sample(targets, z, 3, "rk4", repeats=5)
    for backend in ("taichi-fused", "taichi-split"):
        out = ChainSampler(robot, space, flow, backend=backend).sample(targets, z, 3, "rk4", repeats=5)
        np.testing.assert_allclose(out, ref, atol=2e-4)
    assert robot.within_limits(ref).all()
    # The wrist really reads the upstream sample: a different upstream latent changes the wrist's joints.
    wrist = list(flow.factors[1].joints)
    z2 = z.copy()
    z2[:, list(flow.factors[0].joints)] += 1.0
    moved = ChainSampler(robot, space, flow, backend="torch").sample(targets, z2, 3, "rk4", repeats=5)
    assert np.abs(moved[:, wrist] - ref[:, wrist]).max() > 1e-3


def test_log_prob_is_the_sum_of_the_factors(rng):
    robot = load_robot("tocabi")
    flow = tiny_flow(robot)
    space = FlowSpace.of(robot)
    inputs = FlowInputs(robot, space, flow.factors)
    q = robot.uniform(16, rng)
    qn, conds = inputs(q, robot.fk(q))
    qn, conds = torch.from_numpy(qn).double(), [torch.from_numpy(c).double() for c in conds]
    flow = flow.double()
    total = flow.log_prob(qn, conds, steps=4, method="rk4", trace="exact")
    parts = [log_prob(net, qn[:, list(f.joints)], c, steps=4, method="rk4", trace="exact")
             for net, f, c in zip(flow.nets, flow.factors, conds)]
    assert len(parts) == 5
    torch.testing.assert_close(total, sum(parts))
    # A wrist's condition changes the total by exactly the change of that factor's density.
    wrist = qn[:, list(flow.factors[1].joints)]
    other = log_prob(flow.nets[1], wrist, conds[1].flip(0), steps=4, method="rk4", trace="exact")
    changed = flow.log_prob(qn, [conds[0], conds[1].flip(0), *conds[2:]], steps=4, method="rk4", trace="exact")
    torch.testing.assert_close(changed - total, other - parts[1])
    assert float((other - parts[1]).detach().abs().max()) > 1e-6 and bool(torch.isfinite(total).all())


def test_short_training_learns_rotation_only_when_factorized(tmp_path):
    """Panda, equal steps: the factorized flow orients the hand, one flow over all joints does not (yet).

    The wrist sees the rotation alone here: the automatic pose wrist, its frame shifted, orients the hand
    more slowly in the first few hundred steps (64 against 45 deg at these 600) and catches up within
    minutes (docs/history.md, "The automatic wrist": 1.15 against 1.21 deg at ten)."""
    from tinode.distributed import World
    from tinode.progress import Progress
    from tinode.settings import TrainSettings
    from tinode.train import Trainer

    torch.set_num_threads(1)
    robot = load_robot("panda")
    rotation = {}
    for wrist in ("auto", "0"):
        settings = TrainSettings(width=64, depth=3, batch=1024, steps=600, warmup=50, lr=2e-3, val_every="0",
                                 checkpoint_every="0", val_targets=300, val_stds=(0.5,), chunk=65536,
                                 wrist=wrist, wrist_condition="rotation").validate()
        trainer = Trainer(robot, settings, tmp_path / f"{wrist}.tinode", World("cpu"))
        trainer.progress = Progress(enabled=False)
        trainer.run()
        rotation[wrist] = trainer.metrics["raw"][0]["rot_deg"]["median"]
    assert rotation["auto"] < 60.0, rotation  # 45 deg here; random joints give about 130
    assert rotation["auto"] < 0.5 * rotation["0"], rotation
