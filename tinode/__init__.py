"""tinode: batch inverse kinematics with a conditional continuous normalizing flow.

    robot = tinode.load_robot("panda")
    poses = robot.fk(q)                          # (N, n_ee, 7): x, y, z, qw, qx, qy, qz
    solver = tinode.IKSolver(tinode.load_model("panda"))
    res = solver.solve(poses.reshape(-1, 7), n=10)   # res.joints (N, 10, 7), exact
"""

from .errors import TinodeError
from .kernels.runtime import arch
from .modelfile import IKModel, load_model
from .robot import Robot, load_robot

__all__ = ["IKModel", "IKSolver", "Robot", "Solutions", "TinodeError", "arch", "load_model", "load_robot"]
__version__ = "0.1.0"


def __getattr__(name):
    # The solver pulls in torch; importing it lazily keeps `tinode fk` and
    # `tinode --help` quick.
    if name in ("IKSolver", "Solutions"):
        from . import solver
        return getattr(solver, name)
    raise AttributeError(f"module 'tinode' has no attribute {name!r}")
