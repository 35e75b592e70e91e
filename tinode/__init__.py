"""tinode: batch inverse kinematics with a conditional continuous normalizing flow.

    robot = tinode.load_robot("panda")
    poses = robot.fk(q)                  # (N, n_ee, 7): x, y, z, qw, qx, qy, qz
"""

from .errors import TinodeError
from .kernels.runtime import arch
from .modelfile import IKModel, load_model
from .robot import Robot, load_robot

__all__ = ["IKModel", "Robot", "TinodeError", "arch", "load_model", "load_robot"]
__version__ = "0.1.0"
