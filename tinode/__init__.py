"""tinode: batch inverse kinematics with a conditional continuous normalizing flow.

    robot = tinode.load_robot("panda")
    poses = robot.fk(q)                          # (N, n_ee, 7): x, y, z, qw, qx, qy, qz
    solver = tinode.IKSolver(tinode.load_model("panda"))
    res = solver.solve(poses.reshape(-1, 7), n=10)   # res.joints (N, 10, 7), exact
"""

from .errors import TinodeError

__all__ = ["IKModel", "IKSolver", "Robot", "Solutions", "TinodeError", "arch", "load_model", "load_robot"]
__version__ = "0.1.0"

# Where each public name lives. They are imported on first use: the robot pulls
# in Taichi and the solver torch, and `tinode --help` or a command that needs
# neither should not wait for them.
_LAZY = {"arch": "kernels.runtime", "IKModel": "modelfile", "load_model": "modelfile", "Robot": "robot",
         "load_robot": "robot", "IKSolver": "solver", "Solutions": "solver"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'tinode' has no attribute {name!r}")
