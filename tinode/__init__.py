"""tinode: batch inverse kinematics with a conditional continuous normalizing flow.

    robot = tinode.load_robot("panda")
    poses = robot.fk(q)                          # (N, n_ee, 7): x, y, z, qw, qx, qy, qz
    solver = tinode.IKSolver(tinode.load_model("panda"))
    res = solver.solve(poses.reshape(-1, 7), n=10)   # res.joints (N, 10, 7), exact

The public API is the names in ``__all__`` and the modules in :data:`PUBLIC_MODULES`; every other
module (tinode.kernels, tinode.flow, tinode.sampler, ...) is internal and may change without notice
(docs/architecture.md).
"""

import importlib

from .errors import TinodeError

__all__ = ["IKModel", "IKSolver", "Robot", "SolveConfig", "Solutions", "TinodeError", "arch", "load_model", "load_robot",
           "train_model"]
__version__ = "0.1.0"

# The modules users import, each with what it offers users:
PUBLIC_MODULES = (
    "tinode",               # the names above
    "tinode.errors",        # TinodeError, SettingError
    "tinode.robot",         # Robot, load_robot: FK, Jacobians, limits
    "tinode.pose",          # pose errors, quaternions and matrices
    "tinode.modelfile",     # IKModel, load_model, save_model
    "tinode.solver",        # IKSolver, Solutions
    "tinode.config",        # SolveConfig: a solve's tolerances, iterations, starts and controls
    "tinode.trajectory",    # plan_path: Cartesian paths to joint trajectories
    "tinode.pathspec",      # load_spec: the TOML/JSON path specs
    "tinode.scene",         # Scene, load_scene: obstacles
    "tinode.collision",     # CollisionModel: a robot's collision geometry
    "tinode.device",        # select: the device a process runs on
    "tinode.datasets",      # training pairs in HDF5 shards
)

# Where each public name lives. They are imported on first use: the robot pulls
# in Taichi and the solver torch, and `tinode --help` or a command that needs
# neither should not wait for them.
_LAZY = {"arch": "kernels.runtime", "IKModel": "modelfile", "load_model": "modelfile", "Robot": "robot",
         "load_robot": "robot", "IKSolver": "solver", "Solutions": "solver",
         "SolveConfig": "config", "train_model": "train"}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'tinode' has no attribute {name!r}")


def __dir__():
    return sorted({*globals(), *_LAZY})
