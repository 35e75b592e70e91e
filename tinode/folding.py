"""Joint ranges wider than a full turn, folded to one turn for the flow.

A revolute joint whose range exceeds 2 pi reaches every pose it can reach at
least twice: q and q ± 2 pi give the same FK. The flow learns such a joint in a
window of exactly one turn centred in its range, so each solution appears once
(a 7-joint arm with four ±2 pi joints, factorized, 10 minutes of training: 109 deg
raw unfolded, 10 deg folded; docs/training.md, "The diagnosis"). The window lies inside the limits, so a
folded value is always a valid configuration; which turn a solution finally
takes (q or q ± 2 pi) is chosen afterwards: refinement stays near its start,
and :func:`unwrap` makes a trajectory continuous.

Folding a uniform draw over k full turns gives a uniform draw over the window,
so training data drawn within the limits and folded is what the flow sees.
"""

from __future__ import annotations

import math

import numpy as np

from .arrays import beside, float64, namespace, numpy_on_cpu

TURN = 2 * math.pi
# A range counts as wider than a turn only beyond rounding (a continuous joint is exactly -pi..pi).
_SLACK = 1e-9


def folded_joints(lower: np.ndarray, upper: np.ndarray, joint_types) -> np.ndarray:
    """(dof,) bool: revolute joints whose range exceeds one turn."""
    revolute = np.array([t == "revolute" for t in joint_types], dtype=bool)
    return revolute & (np.asarray(upper) - np.asarray(lower) > TURN + _SLACK)


def flow_limits(lower: np.ndarray, upper: np.ndarray, folded: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The flow's (lower, upper) per joint [rad, m]: the limits, or a one-turn window centred in them."""
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    mid = (lower + upper) / 2
    return np.where(folded, mid - TURN / 2, lower), np.where(folded, mid + TURN / 2, upper)


def fold(q: np.ndarray, flow_lower: np.ndarray, folded: np.ndarray) -> np.ndarray:
    """(..., dof) joints with each folded joint moved by whole turns into its window (same FK)."""
    q = float64(q)
    flow_lower, folded = beside(flow_lower, q), beside(folded, q)
    return namespace(q).where(folded, flow_lower + (q - flow_lower) % TURN, q)


def unwrap(traj: np.ndarray, lower: np.ndarray, upper: np.ndarray, folded: np.ndarray) -> np.ndarray:
    """(..., n_way, dof) trajectories with folded joints moved by whole turns to follow on from the waypoint before.

    Each waypoint's folded joints take the turn nearest their predecessor's
    value that stays within the limits, so a path that crosses a window's edge
    stays continuous instead of jumping by 2 pi. The pose of every waypoint is
    unchanged.
    """
    out = np.array(traj, dtype=np.float64, copy=True)
    if not np.any(folded) or out.shape[-2] < 2:
        return out
    cols = np.flatnonzero(folded)
    lo, hi = np.asarray(lower)[cols], np.asarray(upper)[cols]
    for w in range(1, out.shape[-2]):
        prev, cur = out[..., w - 1, cols], out[..., w, cols]
        best = cur + TURN * np.round((prev - cur) / TURN)
        # Nearest turn first; if it leaves the limits, the next one towards the range.
        best = np.where(best > hi, best - TURN, best)
        best = np.where(best < lo, best + TURN, best)
        out[..., w, cols] = np.where((best >= lo) & (best <= hi), best, cur)
    return out


class FlowSpace:
    """The joint space the flow lives in: each joint's flow limits mapped to [-1, 1].

    Args:
        lower, upper: (dof,) the robot's joint limits.
        folded: (dof,) bool, joints folded to a one-turn window (see :func:`folded_joints`).
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, folded: np.ndarray):
        self.folded = np.asarray(folded, dtype=bool)
        self.lower, self.upper = flow_limits(lower, upper, self.folded)
        self._mid, self._half = (self.upper + self.lower) / 2, (self.upper - self.lower) / 2

    @classmethod
    def of(cls, robot, fold: bool = True) -> "FlowSpace":
        """The space of ``robot``, with wide joints folded unless ``fold`` is False."""
        folded = folded_joints(robot.lower, robot.upper, robot.joint_types) if fold else np.zeros(robot.dof, bool)
        return cls(robot.lower, robot.upper, folded)

    @numpy_on_cpu
    def normalize(self, q: np.ndarray) -> np.ndarray:
        """(..., dof) joints [rad, m] -> folded, normalized (..., dof) float64 in [-1, 1] (numpy or a tensor)."""
        q = fold(q, self.lower, self.folded)
        return (q - beside(self._mid, q)) / beside(self._half, q)

    @numpy_on_cpu
    def denormalize(self, x: np.ndarray) -> np.ndarray:
        """(..., dof) normalized values, clamped to [-1, 1], -> joints [rad, m] within the flow limits."""
        # Clipped after the affine map too, so the ends land on the limits exactly, not a rounding past them.
        x = float64(x)
        lower, upper, mid, half = (beside(a, x) for a in (self.lower, self.upper, self._mid, self._half))
        return namespace(x).clip(x * half + mid, lower, upper)
