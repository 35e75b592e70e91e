"""01: many exact IK solutions for many targets with the built-in Panda model.

Targets are the forward kinematics of random configurations, so every one is
reachable; the solver draws diverse starts from the trained flow and refines
each to 0.1 mm / 0.1 deg.

Output:
    targets: 50                       target poses solved
    solutions per target: 4
    exact rate: 1.000                 share of the 200 solutions within the tolerances
    max pos err mm: 0.0988            worst error over the exact solutions (tolerance 0.1)
    max rot err deg: 0.0486           (full geodesic angle; tolerance 0.1)
    fk check mm: 0.0006               one solution's FK against its target, compared here by hand
    fk check deg: 0.0000
"""

import numpy as np

import tinode

model = tinode.load_model("panda")            # built in; a `tinode train` file loads the same way
robot = model.robot
rng = np.random.default_rng(0)
q = robot.uniform(50, rng)                    # random configurations within the joint limits
targets = robot.fk(q).reshape(50, 7)          # (50, 1, 7) -> one row x, y, z, qw, qx, qy, qz per target

res = tinode.IKSolver(model).solve(targets, n=4, seed=0)
ok = res.success                              # (50, 4): exact and within the limits
print(f"targets: {len(targets)}")
print(f"solutions per target: {res.joints.shape[1]}")
print(f"exact rate: {res.exact_rate:.3f}")
print(f"max pos err mm: {res.pos_err_mm[ok].max():.4f}")
print(f"max rot err deg: {res.rot_err_deg[ok].max():.4f}")

# Check one answer ourselves: its FK lands on its target (the solver's own errors are not taken on trust).
reached = robot.fk(res.joints[0, 0]).reshape(7)
print(f"fk check mm: {1000 * np.linalg.norm(reached[:3] - targets[0, :3]):.4f}")
dot = abs(reached[3:] @ targets[0, 3:])        # quaternions w first; q and -q are the same rotation
print(f"fk check deg: {np.degrees(2 * np.arccos(min(dot, 1.0))):.4f}")
