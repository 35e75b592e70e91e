"""Deprecated: the old name of :mod:`tinode.trajectory` (Cartesian paths to joint trajectories).

``from tinode.path import plan_path`` still works, with a DeprecationWarning;
import from :mod:`tinode.trajectory` instead.
"""

import warnings

from .trajectory import (CHOICES, START_SPREAD, PathResult, is_continuous, joint_motion, largest_step, plan_path,
                         segments)

__all__ = ["CHOICES", "START_SPREAD", "PathResult", "is_continuous", "joint_motion", "largest_step", "plan_path",
           "segments"]

warnings.warn("tinode.path is deprecated: import from tinode.trajectory instead", DeprecationWarning, stacklevel=2)
