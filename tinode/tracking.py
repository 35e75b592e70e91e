"""The held half of :meth:`tinode.solver.IKSolver.track`: one control tick's refinement (and the
refinement of a small solve's one round, which holds its buffers the same way).

A controller calls ``track`` a thousand times a second with the same number of
targets and the same settings, so everything that depends only on those is made
once, in a :class:`Tracker`: the refinement's buffers and its launch
(:class:`tinode.kernels.refine.Refiner`), the collision set, the locked limits. A
call is then a few array operations on its inputs, one launch, and the outputs
copied out of the held buffers. The flow's fallback for targets the current
configuration does not reach stays in the solver.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import TinodeError
from .kernels import refine as _refine
from .pose import as_targets

# Below this squared norm a quaternion is no rotation (as_targets refuses it, with its message).
ZERO_QUAT = 1e-18


def track_inputs(robot, targets, current, checked: bool = False) -> tuple[np.ndarray, np.ndarray] | None:
    """((k, n_ee, 7) targets, (k, dof) current configurations), float64, or None.

    The common call (finite (k, 7 n_ee) or (7 n_ee,) poses with non-zero quaternions, and
    (k, dof) or (dof,) finite configurations) costs a few array operations and keeps the
    quaternions' scale (the refinement reads only their direction). Anything else is None,
    or with ``checked`` goes through :func:`tinode.pose.as_targets` (unit quaternions) and the
    shape check, which raise with their messages.

    Raises:
        TinodeError (``checked`` only): bad targets, or ``current`` of another shape or not finite.
    """
    n_ee, dof = robot.n_ee, robot.dof
    flat = np.asarray(targets, dtype=np.float64)
    cur = np.asarray(current, dtype=np.float64)
    if cur.shape == (dof,):
        cur = cur.reshape(1, dof)
    if not checked:
        if 1 <= flat.ndim <= 2 and flat.shape[-1] == 7 * n_ee and cur.shape == (flat.size // (7 * n_ee), dof):
            poses = flat.reshape(-1, n_ee, 7)
            quat = poses[..., 3:]
            # One sum each finds a NaN or inf anywhere (an overflow only sends the call to the full checks).
            if math.isfinite(flat.sum() + cur.sum()) and np.einsum("...i,...i->...", quat, quat).min() > ZERO_QUAT:
                return poses, cur
        return None
    poses = as_targets(targets, n_ee)
    if cur.shape != (len(poses), dof) or not np.isfinite(cur).all():
        raise TinodeError(f"current must be {len(poses)} finite configurations of {dof} joints, "
                          f"got shape {np.shape(current)}")
    return poses, cur


class Tracker:
    """The refinement of ``k`` targets from their current configurations, held between calls.

    Args:
        chain: the robot's kernels.fk.Chain.
        k: targets per call.
        config: the :class:`tinode.config.SolveConfig` (tolerances, iterations, margin).
        limits: (lower, upper) (dof,) joint limits with the locked joints held [rad, m].
        mode, cset: the collision check ('self', 'scene' or 'none') and its compiled
            kernels.collision.CollisionSet (None for 'none').
        max_step: the largest joint change an answer may make [rad, m].
        bounds: None, or (n_ee, 6) per-axis bounds (:func:`tinode.solver.as_bounds`).
    """

    def __init__(self, chain, k: int, config, limits, mode: str, cset, max_step: float, bounds=None):
        self.mode, self.checked = mode, cset is not None
        self.margin_mm = config.margin_mm
        # The bounded residual reads the target's rotation matrix, so its quaternion must be unit.
        self.unit = bounds is not None
        self.refiner = _refine.Refiner(chain, k, *limits, tol_pos=config.tol_pos_mm / 1000.0,
                                       tol_rot=math.radians(config.tol_rot_deg), max_iters=config.max_iters,
                                       bounds=bounds, collision=cset, margin=config.margin_mm / 1000.0,
                                       max_step=max_step)

    def __call__(self, targets: np.ndarray, current: np.ndarray) -> tuple:
        """Refine from ``current`` (k, dof) towards ``targets`` (k, n_ee, 7).

        Returns:
            fresh arrays, not the held buffers: q (k, dof), pos_err_mm (k,), rot_err_deg (k,),
            iters (k,) int32, clearance_mm (k,) (inf beyond the hinge's reach; None unchecked),
            ok (k,): converged, every joint within ``max_step`` of ``current``.
        """
        refiner = self.refiner
        refiner.q0[...] = current
        refiner.targets[...] = targets
        if self.unit:
            quat = refiner.targets[..., 3:]
            quat /= np.sqrt(np.einsum("...i,...i->...", quat, quat))[..., None]
        refiner.launch()
        out = refiner.out
        clear = None
        if self.checked:
            # The kernel measures pairs within the hinge's reach; beyond it every pair is farther.
            clear = np.where(out.clearance >= _refine.FAR, np.inf, 1000.0 * out.clearance)
        return (out.q.copy(), 1000.0 * out.pos_err, (180.0 / math.pi) * out.rot_err, out.iters.copy(), clear,
                out.converged != 0)
