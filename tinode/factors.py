"""Where the flow is split along the kinematic chain, and what each factor is conditioned on.

One flow over all joints must learn how the wrist angles that give a rotation
depend on the rotation of everything upstream, a product of many rotations;
at this project's compute it learns none of it (docs/training.md, "The
diagnosis"). Factorized along the chain,

    p(q | target) = p(q_upstream | target) * prod_e p(q_wrist_e | R_frame_e(q_upstream)^T R_target_e),

each wrist factor only has to orient its end effector from wherever the
upstream sample left the wrist's base frame, which it learns as easily as a
lone 3-joint wrist. The frame comes from FK of the upstream joints, exact and
cheap; during training it is FK of the true upstream joints (teacher forcing),
so the factors train independently.

The split rule (:func:`split`, written up in docs/training.md): per end
effector, its last ``wrist`` active joints (3 by default) form a wrist factor
when they are revolute, move that end effector only, leave at least one joint
upstream, and their axes span every rotation direction (rank 3 of the
Jacobian's angular rows at random configurations; a planar arm's parallel
axes do not, and keeps one flow). With several end effectors, the joints
they share (a waist) form the first factor, conditioned on every target
pose, and each end effector's remaining joints a factor of their own,
conditioned on its target pose seen from the link where its branch leaves the
shared joints (the same idea one level up: an arm learns to reach in its own
shoulder frame). With one end effector everything above the wrist is the
first factor. A robot with no wrist that qualifies and one end effector keeps
a single factor. With ``reach`` (automatic in training's defaults) the three
joints just above each wrist then become a reach factor of their own,
conditioned on the target seen from the link above them, where more joints
stay above it (on the Panda, a TOCABI arm and a ±2 pi arm it lowered the raw
position error in equal training time, docs/training.md "The reach study").
Sampling runs the factors in stages (:func:`stages`), one batched FK of the
next stage's frame links between stages.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import beside, cast, float64, namespace, numpy_on_cpu
from .choices import WRIST_CONDITIONS
from .errors import TinodeError
from .kernels import fk as _fk
from .pose import FEATURES_PER_EE, pose_features, quat_to_matrix
from .robot import node_frames_chain

WRIST_JOINTS = 3
# Joints of an automatic reach factor: three place a point (split's reach).
AUTO_REACH = 3
# A wrist whose axes pass within this share of the robot's reach of one point is
# spherical: a rotation then gives the tool's position too, and the wrist sees the
# rotation alone under "auto" (offsets: Panda 0.053 m, TOCABI 0.026 m, a UR-like
# arm 0.047 m, all 4-5 % of their reach; examples/arm7_wide.urdf 0.0002 m).
SPHERICAL_SHARE = 0.01
# The automatic wrist shift as a share of the robot's reach: 0.059 m on the Panda,
# 0.057-0.060 m on TOCABI's arms, the 0.06 m their shipped wrists were trained with.
WRIST_SHIFT_SHARE = 0.05
_REACH_SAMPLES = 256
# Features of a wrist factor's condition: the first two columns of the relative rotation.
WRIST_FEATURES = 6
# Smallest singular value of the wrist's angular Jacobian, median over random
# configurations, for its axes to count as spanning rotation (unit axes: 1 when
# orthogonal, 0 when parallel).
_RANK_TOL = 0.05
_RANK_SAMPLES = 64


@dataclass(frozen=True)
class Factor:
    """One conditional flow of the factorized model.

    Attributes:
        joints: active-joint indices this factor samples, in robot order.
        ee: None for a factor conditioned on every end effector's target pose in
            the base frame; else the end effector whose target, seen from
            ``frame_node``'s link, conditions it.
        rotation_only: the condition is the target rotation alone (a wrist), not the whole pose.
        frame_node: the chain node whose link frame the target is seen from (-1: the base).
        wrist_point: a pose condition also holds each target's wrist point
            (:func:`wrist_offsets`), seen from the same frame.
    """

    joints: tuple[int, ...]
    ee: int | None = None
    rotation_only: bool = False
    frame_node: int = -1
    wrist_point: bool = False

    @property
    def dof(self) -> int:
        return len(self.joints)

    def cond_dim(self, n_ee: int) -> int:
        per_ee = FEATURES_PER_EE + 3 * self.wrist_point
        if self.ee is None:
            return per_ee * n_ee
        return WRIST_FEATURES if self.rotation_only else per_ee

    @property
    def condition(self) -> str:
        """What the model file calls this factor's condition: 'rotation', 'pose' or 'pose+wrist'."""
        return "rotation" if self.rotation_only else "pose+wrist" if self.wrist_point else "pose"


def _path_nodes(chain: _fk.Chain, e: int) -> np.ndarray:
    """Chain nodes on end effector e's path, base first (depth-first order keeps a path ascending)."""
    return np.flatnonzero(chain.node_int[:, _fk.I_ANC + e])


def _wrist(robot, e: int, size: int) -> tuple[tuple[int, ...], int] | str:
    """(joints, frame node) of end effector e's wrist of ``size`` joints, or why it cannot be one."""
    chain = robot.chain
    nodes = _path_nodes(chain, e)
    qidx = chain.node_int[nodes, _fk.I_QIDX]
    distinct = list(dict.fromkeys(int(j) for j in qidx if j >= 0))
    if len(distinct) <= size:
        return f"its path has {len(distinct)} joints, so none would stay upstream of a {size}-joint wrist"
    wrist = set(distinct[-size:])
    first = int(np.flatnonzero([j in wrist for j in qidx])[0])
    if any(j >= 0 and j not in wrist for j in qidx[first:]):
        return "an upstream joint (a mimic) moves below the wrist"
    others = [k for k in range(robot.n_ee) if k != e]
    for k, j in zip(nodes, qidx):
        if j in wrist and any(chain.node_int[k, _fk.I_ANC + o] for o in others):
            return f"wrist joint {robot.joint_names[j]!r} also moves another end effector"
    for j in wrist:
        if robot.joint_types[j] != "revolute":
            return f"wrist joint {robot.joint_names[j]!r} is prismatic"
    if first == 0:
        return "the wrist would start at the base"
    return tuple(sorted(wrist)), int(nodes[first - 1])


def _spans_rotation(robot, e: int, joints: tuple[int, ...]) -> bool:
    rng = np.random.default_rng(0)
    jac = robot.jacobian(robot.uniform(_RANK_SAMPLES, rng))[:, e, 3:, list(joints)]
    smallest = np.linalg.svd(jac, compute_uv=False)[:, -1]
    return float(np.median(smallest)) > _RANK_TOL


def robot_reach(robot) -> float:
    """The robot's reach [m]: the largest distance of an end effector from the base over seeded uniform
    configurations, the length scale of the automatic settings that need one."""
    poses = robot.fk(robot.uniform(_REACH_SAMPLES, np.random.default_rng(0)))
    return float(np.linalg.norm(poses[..., :3], axis=-1).max())


def axes_offset(robot, e: int, joints: tuple[int, ...]) -> float:
    """How far [m] revolute ``joints``' axes miss a common point, median over random configurations:
    0 for a spherical wrist, of the order of the wrist's offsets otherwise.

    Per configuration, the point nearest every axis in the least-squares sense,
    and its largest distance from one: a point c lies on axis i (unit direction
    w_i, Jacobian column v_i = w_i x (p_ee - p_i) at the end effector p_ee) when
    w_i x (c - p_ee) = -v_i, and |w_i x (c - p_ee) + v_i| is its distance from it.
    """
    jac = robot.jacobian(robot.uniform(_RANK_SAMPLES, np.random.default_rng(0)))[:, e][..., list(joints)]
    lin, ang = np.moveaxis(jac[:, :3], 2, 1), np.moveaxis(jac[:, 3:], 2, 1)      # (N, k, 3) each
    x, y, z = ang[..., 0], ang[..., 1], ang[..., 2]
    zero = np.zeros_like(x)
    cross = np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)
    A = cross.reshape(len(jac), -1, 3)                                                 # (N, 3k, 3)
    b = -lin.reshape(len(jac), -1)
    c = np.linalg.pinv(A) @ b[..., None]                                              # (N, 3, 1): c - p_ee
    miss = np.linalg.norm((A @ c)[..., 0].reshape(len(jac), -1, 3) + lin, axis=-1)   # distance from each axis
    return float(np.median(miss.max(axis=1)))


def _frame_before(chain: _fk.Chain, e: int, joints) -> int:
    """The path node just above the first node of end effector e's path that moves one of ``joints`` (-1: the base)."""
    nodes = _path_nodes(chain, e)
    first = int(np.flatnonzero(np.isin(chain.node_int[nodes, _fk.I_QIDX], list(joints)))[0])
    return -1 if first == 0 else int(nodes[first - 1])


def _arm(robot, e: int, taken: set) -> tuple[int, ...]:
    """End effector e's joints that no other end effector shares and no wrist holds."""
    chain = robot.chain
    others = [_fk.I_ANC + k for k in range(robot.n_ee) if k != e]
    on_others = np.flatnonzero(chain.node_int[:, others].any(axis=1))
    shared = {int(j) for j in chain.node_int[on_others, _fk.I_QIDX]}
    own = {int(j) for j in chain.node_int[_path_nodes(chain, e), _fk.I_QIDX] if j >= 0}
    return tuple(sorted(own - shared - taken))


def split(robot, wrist: int | None = None, arms: bool = True, wrist_condition: str = "rotation",
          wrist_point: bool = False, reach: int | None = 0) -> tuple[Factor, ...]:
    """The factors of a flow for ``robot``, in sampling order.

    First the joints shared by several end effectors (a waist) or, with one end
    effector, everything upstream of the wrist; then, with several end effectors
    and ``arms``, each end effector's own joints above its wrist, conditioned on
    its target seen from the link where it leaves the shared joints; then each wrist.

    Args:
        robot: the Robot.
        wrist: None applies the rule of the module docstring with 3-joint
            wrists; 0 keeps one factor over all joints; k > 0 makes every end
            effector's last k joints a wrist (without the rotation-span test),
            and is an error where an end effector cannot have one.
        arms: split a multi-end-effector robot's upstream joints per end effector.
        wrist_condition: what a wrist factor sees of its target from its frame:
            'rotation', 'pose' (the relative position too, which lets it pick
            the wrist branch that also places an offset tool; see
            :class:`tinode.chainflow.FlowInputs` for the frame shift it needs), or
            'auto': 'rotation' for a spherical wrist, 'pose' for one whose axes
            miss a common point by more than :data:`SPHERICAL_SHARE` of the reach.
        wrist_point: the factors above the wrists (and a pose-conditioned wrist)
            also see each target's wrist point (:func:`wrist_offsets`).
        reach: k > 0 makes, per end effector with a wrist, the k joints just above
            it a factor of their own, conditioned on the target (and wrist point)
            seen from the link above them: three joints place a point, so they
            can learn to put the wrist where the target wants it from wherever the
            joints above left their base, as a wrist learns to orient. 0: no such
            factor. None: :data:`AUTO_REACH` joints for every wrist where they fit
            (more joints above the wrist, none of them moving another end effector).
    Raises:
        TinodeError: an explicit ``wrist`` or ``reach`` that does not fit the robot.
    """
    if wrist is not None and wrist < 0:
        raise TinodeError(f"wrist: must be 0 (one factor), a joint count, or automatic, got {wrist}")
    if wrist_condition not in WRIST_CONDITIONS:
        raise TinodeError(f"wrist condition: {wrist_condition!r} is not one of {', '.join(WRIST_CONDITIONS)}")
    if wrist == 0:
        if reach:
            raise TinodeError("reach: places a wrist factor's base, and --wrist 0 keeps one factor over all joints")
        return (Factor(tuple(range(robot.dof))),)
    if reach is not None and reach < 0:
        raise TinodeError(f"reach: must be 0 (none), a joint count, or automatic, got {reach}")
    size = WRIST_JOINTS if wrist is None else int(wrist)
    spherical_within = SPHERICAL_SHARE * robot_reach(robot) if wrist_condition == "auto" else None
    wrists = []
    for e, link in enumerate(robot.ee_links):
        found = _wrist(robot, e, size)
        if isinstance(found, str):
            if wrist is not None:
                raise TinodeError(f"wrist: end effector {link!r} cannot have a {size}-joint wrist factor: {found}")
            continue
        joints, frame = found
        if wrist is None and not _spans_rotation(robot, e, joints):
            continue
        rotation = wrist_condition == "rotation" or (
            spherical_within is not None and axes_offset(robot, e, joints) <= spherical_within)
        wrists.append(Factor(joints, e, rotation, frame, wrist_point and not rotation))
    taken = {j for f in wrists for j in f.joints}
    # Only factors above a wrist see the wrist point: with no wrist there are none.
    wrist_point = wrist_point and bool(wrists)
    arm_factors = []
    if arms and robot.n_ee > 1:
        for e in range(robot.n_ee):
            own = _arm(robot, e, taken)
            if own:
                arm_factors.append(Factor(own, e, False, _frame_before(robot.chain, e, own), wrist_point))
        taken |= {j for f in arm_factors for j in f.joints}
    first = tuple(j for j in range(robot.dof) if j not in taken)
    if reach is None:
        reaches = _reaches(robot, wrists, AUTO_REACH, wrist_point, strict=False)
    else:
        reaches = _reaches(robot, wrists, reach, wrist_point) if reach else []
    moved = {j for f in reaches for j in f.joints}
    first = tuple(j for j in first if j not in moved)
    kept = [(f, tuple(j for j in f.joints if j not in moved)) for f in arm_factors]
    arm_factors = [f if len(rest) == f.dof else Factor(rest, f.ee, False, _frame_before(robot.chain, f.ee, rest),
                                                       f.wrist_point)
                   for f, rest in kept if rest]
    return (((Factor(first, wrist_point=wrist_point),) if first else ()) + tuple(arm_factors) + tuple(reaches)
            + tuple(wrists))


def _reaches(robot, wrists: list, reach: int, wrist_point: bool, strict: bool = True) -> list[Factor]:
    """For each wrist, the ``reach`` joints just above it as one factor (see :func:`split`);
    a wrist where they do not fit is an error if ``strict``, else left without one."""
    if strict and not wrists:
        raise TinodeError("reach: the robot has no wrist factor to place (see --wrist)")
    chain = robot.chain
    factors = []
    for w in wrists:
        nodes = _path_nodes(chain, w.ee)
        path = list(dict.fromkeys(int(j) for j in chain.node_int[nodes, _fk.I_QIDX] if j >= 0))
        above = path[:path.index(min(w.joints, key=path.index))]
        joints = above[-reach:]
        others = [k for k in range(robot.n_ee) if k != w.ee]
        shared = [robot.joint_names[j] for k, j in zip(nodes, chain.node_int[nodes, _fk.I_QIDX])
                  if j in joints and any(chain.node_int[k, _fk.I_ANC + o] for o in others)]
        if strict and len(above) <= reach:
            raise TinodeError(f"reach: end effector {robot.ee_links[w.ee]!r} has {len(above)} joints above its "
                              f"wrist, so none would stay above a {reach}-joint reach factor")
        if strict and shared:
            raise TinodeError(f"reach: joint {shared[0]!r} also moves another end effector")
        if len(above) <= reach or shared:
            continue
        factors.append(Factor(tuple(sorted(joints)), w.ee, False, _frame_before(chain, w.ee, joints), wrist_point))
    return factors


def stages(chain: _fk.Chain, factors: tuple[Factor, ...]) -> list[list[int]]:
    """Factor indices grouped into sampling stages: a factor's frame depends only on earlier stages' joints."""
    stage = []
    for f in factors:
        if f.frame_node < 0:
            stage.append(0)
            continue
        path = _path_nodes(chain, f.ee)
        above = {int(j) for j in chain.node_int[path[path <= f.frame_node], _fk.I_QIDX] if j >= 0}
        stage.append(1 + max((stage[k] for k, g in enumerate(factors[:len(stage)]) if above & set(g.joints)),
                             default=-1))
    return [[k for k, s in enumerate(stage) if s == level] for level in sorted(set(stage))]


def describe(robot, factors: tuple[Factor, ...]) -> list[dict]:
    """JSON-ready factors for the model file: joint names, end effector and condition of each."""
    return [{"joints": [robot.joint_names[j] for j in f.joints],
             "ee": None if f.ee is None else robot.ee_links[f.ee],
             "condition": f.condition} for f in factors]


def from_description(robot, described: list, where: str) -> tuple[Factor, ...]:
    """Factors rebuilt from :func:`describe`'s output, checked against the robot."""
    try:
        factors = []
        for d in described:
            joints = tuple(sorted(robot.joint_names.index(n) for n in d["joints"]))
            condition = d.get("condition", "pose")
            if condition not in ("pose", "rotation", "pose+wrist"):
                raise ValueError(f"unknown condition {condition!r}")
            point = condition == "pose+wrist"
            if d["ee"] is None:
                factors.append(Factor(joints, wrist_point=point))
                continue
            e = robot.ee_links.index(d["ee"])
            factors.append(Factor(joints, e, condition == "rotation", _frame_before(robot.chain, e, joints), point))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise TinodeError(f"{where}: the model's factors do not fit its robot ({exc})") from None
    covered = sorted(j for f in factors for j in f.joints)
    if covered != list(range(robot.dof)):
        raise TinodeError(f"{where}: the model's factors do not cover each joint once")
    return tuple(factors)


def wrists(chain: _fk.Chain, factors) -> list[int]:
    """Indices of the factors that hold their end effector's last joint (the wrists), in order."""
    last = {}
    for f in factors:
        if f.ee is not None and f.ee not in last:
            path = _path_nodes(chain, f.ee)
            last[f.ee] = int([j for j in chain.node_int[path, _fk.I_QIDX] if j >= 0][-1])
    return [k for k, f in enumerate(factors) if f.ee is not None and last[f.ee] in f.joints]


def framed(factors) -> list[Factor]:
    """The factors whose condition is seen from a link's frame, in order (the rows of :func:`frames_chain`)."""
    return [f for f in factors if f.frame_node >= 0]


def frames_chain(chain: _fk.Chain, factors) -> _fk.Chain | None:
    """A chain whose "end effectors" are the frame links of :func:`framed` factors, for one FK launch (None: none)."""
    wrists = framed(factors)
    if not wrists:
        return None
    return node_frames_chain(chain, [f.frame_node for f in wrists])


def wrist_offsets(robot) -> np.ndarray:
    """(n_ee, 3) where each end effector's last joint sits, in the end effector's frame [m].

    The last joint turns its child link about an axis through that link's
    origin, and the end effector rides on the child link, so the point is
    fixed in the end effector's frame: a target pose places it exactly, before
    any joint is known. For a spherical wrist it is the wrist centre, the
    classical split of position from orientation; for an offset wrist (the
    Panda's) it is as close to one as the kinematics give. Upstream factors
    that see it need not work it out from the rotation themselves.
    """
    chain = robot.chain
    probes = []
    for e in range(robot.n_ee):
        nodes = _path_nodes(chain, e)
        moving = nodes[chain.node_int[nodes, _fk.I_QIDX] >= 0]
        probes.append(Factor((), e, frame_node=int(moving[-1]) if len(moving) else -1))
    q = robot.uniform(1, np.random.default_rng(0))
    points = np.zeros((robot.n_ee, 7))
    points[:, 3] = 1.0
    framed_probes = framed(probes)
    if framed_probes:
        placed = _fk.forward(frames_chain(chain, probes), q)[0][0]
        for row, f in enumerate(framed_probes):
            points[f.ee] = placed[row]
    ee = robot.fk(q)[0]
    R = quat_to_matrix(ee[:, 3:7])
    return np.einsum("eji,ej->ei", R, points[:, :3] - ee[:, :3])


def wrist_points(targets: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(..., n_ee, 3) wrist points of (..., n_ee, 7) target poses: p_t + R_t c for :func:`wrist_offsets` c."""
    targets = float64(targets)
    return targets[..., :3] + (quat_to_matrix(targets[..., 3:7]) @ beside(offsets, targets)[..., None])[..., 0]


@numpy_on_cpu
def base_features(factor: Factor, targets: np.ndarray, offsets: np.ndarray | None) -> np.ndarray:
    """(k, cond_dim) condition of a factor seen from the base: every target's pose features, then their wrist points."""
    features = pose_features(targets)
    if not factor.wrist_point:
        return features
    points = cast(wrist_points(targets, offsets).reshape(len(targets), -1), features)
    return namespace(features).concatenate([features, points], -1)


def relative_features(frames: np.ndarray | None, targets: np.ndarray, rotation_only: bool) -> np.ndarray:
    """A target seen from a link: R_f^T (p_t - p_f) and the first two columns of R_f^T R_t, (..., 9); or those columns alone, (..., 6).

    Args:
        frames: (..., 7) poses of the link (None: the base frame).
        targets: (..., 7) target poses of the end effector.
    """
    targets = float64(targets)
    R_t = quat_to_matrix(targets[..., 3:7])
    if frames is None:
        rel, pos = R_t, targets[..., :3]
    else:
        R_f_inv = quat_to_matrix(frames[..., 3:7]).swapaxes(-1, -2)
        rel = R_f_inv @ R_t
        pos = (R_f_inv @ (targets[..., :3] - frames[..., :3])[..., None])[..., 0]
    columns = [rel[..., :, 0], rel[..., :, 1]]
    return namespace(targets).concatenate(columns if rotation_only else [pos] + columns, -1)


@numpy_on_cpu
def conditions(factors, targets: np.ndarray, frames: np.ndarray | None, only=None,
               offsets: np.ndarray | None = None) -> dict[int, np.ndarray]:
    """Factors' condition features (float64), by factor index.

    Args:
        factors: from :func:`split`.
        targets: (N, n_ee, 7) target poses.
        frames: (N, len(framed(factors)), 7) FK poses of the frame links of the
            :func:`framed` factors (None when there are none).
        only: the factor indices to compute (default: all).
        offsets: :func:`wrist_offsets` of the robot, for factors with ``wrist_point``.
    Returns:
        {index: (N, cond_dim)}: pose features of every target for a factor with
        no end effector, its own target seen from its frame otherwise. numpy
        arrays, or tensors on the targets' device (:mod:`tinode.arrays`).
    """
    targets = float64(targets)
    row = {id(f): r for r, f in enumerate(framed(factors))}
    out = {}
    for k, f in enumerate(factors):
        if only is not None and k not in only:
            continue
        if f.ee is None:
            out[k] = base_features(f, targets, offsets)
        else:
            frame = frames[:, row[id(f)]] if f.frame_node >= 0 else None
            out[k] = relative_features(frame, targets[:, f.ee], f.rotation_only)
            if f.wrist_point:
                point = wrist_points(targets, offsets)[:, f.ee]
                if frame is not None:
                    R_f_inv = quat_to_matrix(frame[:, 3:7]).swapaxes(-1, -2)
                    point = (R_f_inv @ (point - frame[:, :3])[..., None])[..., 0]
                out[k] = namespace(targets).concatenate([out[k], point], -1)
    return out
