"""03: steering which solutions come back: near a reference, locked joints, position only, distinct.

Each control is a field of tinode.config.SolveConfig: build one config and reuse it,
or give the fields to solve() as keywords (they override the config's).

Output (one control per block; the values of a run on 20 targets x 4 solutions):
    near exact rate: 1.000
    near distance rad: 0.1291         first solution to the reference (mean joint-space distance)
    plain distance rad: 4.2231        the same for a solve without near, to compare
    locked exact rate: 1.000
    locked max deviation rad: 0       panda_joint1 held at exactly 0.3 rad in every solution
    bounds exact rate: 1.000
    bounds max pos err mm: 0.0700     position only: x, y, z exact ...
    bounds max rotation off deg: 177.9    ... and the hand free to turn away from the target's rotation
    min_distance exact rate: 1.000
    min_distance min gap rad: 0.5836  smallest joint distance between two solutions of a target (>= 0.5)
"""

import numpy as np

import tinode
from tinode.config import SolveConfig

solver = tinode.IKSolver(tinode.load_model("panda"))
robot = solver.robot
q = robot.uniform(20, np.random.default_rng(1))
targets = robot.fk(q).reshape(20, 7)

# near: where the robot is now (here a small offset from the configuration each target came from);
# the solution nearest it comes first.
ref = np.clip(q + 0.05, robot.lower, robot.upper)
res = solver.solve(targets, n=4, seed=0, near=ref)
plain = solver.solve(targets, n=4, seed=0)
print(f"near exact rate: {res.exact_rate:.3f}")
print(f"near distance rad: {np.linalg.norm(res.joints[:, 0] - ref, axis=1).mean():.4f}")
print(f"plain distance rad: {np.linalg.norm(plain.joints[:, 0] - ref, axis=1).mean():.4f}")

# locked: a joint held at one value (a target must stay reachable with it held: these come from
# configurations with that value). A config object, as a program that reuses the setting would keep it.
held = SolveConfig(locked={"panda_joint1": 0.3})
q_held = np.concatenate([np.full((20, 1), 0.3), q[:, 1:]], axis=1)
res = solver.solve(robot.fk(q_held).reshape(20, 7), n=4, seed=0, config=held)
print(f"locked exact rate: {res.exact_rate:.3f}")
print(f"locked max deviation rad: {np.abs(res.joints[..., 0] - 0.3).max():.4g}")

# bounds: a partial pose (TRAC-IK's convention): x, y, z [m] exact, rotation about every axis free.
res = solver.solve(targets, n=4, seed=0, bounds=[0, 0, 0, np.inf, np.inf, np.inf])
reached = robot.fk(res.joints.reshape(-1, 7)).reshape(20, 4, 7)       # fk takes (N, dof): flatten
dot = np.abs((reached[..., 3:] * targets[:, None, 3:]).sum(-1))        # q and -q: the same rotation
print(f"bounds exact rate: {res.exact_rate:.3f}")
print(f"bounds max pos err mm: {res.pos_err_mm.max():.4f}")
print(f"bounds max rotation off deg: {np.degrees(2 * np.arccos(np.minimum(dot, 1))).max():.1f}")

# min_distance: a target's solutions pairwise at least 0.5 rad apart (genuinely different postures).
res = solver.solve(targets, n=4, seed=0, min_distance=0.5)
gaps = np.linalg.norm(res.joints[:, :, None] - res.joints[:, None], axis=-1)   # (20, 4, 4)
print(f"min_distance exact rate: {res.exact_rate:.3f}")
print(f"min_distance min gap rad: {gaps[:, ~np.eye(4, dtype=bool)].min():.4f}")
