"""05: collision-free solutions: the Panda's own collision geometry and a table in the scene.

The built-in models carry no collision geometry, so the solver takes it from the
upstream Panda URDF (spheres and cylinders on *_sc links), which lies outside this
repository at ../shared/robots/upstream/panda_arm.urdf. A solution then counts only
when the arm is clear of itself and of the scene; refinement pushes colliding pairs apart.

Output:
    collision: scene                  what was checked: the scene and self-collision
    exact rate: 1.000                 exact and free, over 20 targets x 4 solutions
    free: 80/80                       solutions clear of the arm itself and the table
    min clearance mm: x.x             smallest distance of an exact solution to a collision
    free without the check: 60/80     the same solve with collision="none", checked afterwards
(or, without the upstream file, one line saying it is missing, exit status 1)
"""

from pathlib import Path

import numpy as np

import tinode
from tinode.scene import as_scene

urdf = Path(__file__).resolve().parents[2] / "shared" / "robots" / "upstream" / "panda_arm.urdf"
if not urdf.is_file():
    raise SystemExit(f"05_collisions: {urdf} is missing (the upstream Panda URDF with collision geometry)")

solver = tinode.IKSolver(tinode.load_model("panda"), geometry=str(urdf))
robot = solver.robot
# A table top 2 cm thick just below the base (the base stands on it; that pair is left out, with a note).
scene = as_scene({"box": [{"name": "table", "center": [0.0, 0.0, -0.02], "size": [2.0, 2.0, 0.04]}]})

# Hard targets: from configurations that are free, but only just (1-20 mm from the table or from
# the arm itself), so each has a free solution and many of its other solutions collide.
q = robot.uniform(4000, np.random.default_rng(2))
clearance = solver.clearance(q, "scene", scene)           # mm, self-collision and the scene
q = q[(clearance > 1.0) & (clearance < 20.0)][:20]
targets = robot.fk(q).reshape(len(q), 7)

res = solver.solve(targets, n=4, seed=0, scene=scene)
print(f"collision: {res.collision}")
print(f"exact rate: {res.exact_rate:.3f}")
print(f"free: {int(res.free.sum())}/{res.free.size}")
print(f"min clearance mm: {res.clearance_mm[res.success].min():.1f}")

# The same solve with the check off, its answers checked afterwards: what the check saved us from.
plain = solver.solve(targets, n=4, seed=0, collision="none")
clear = solver.clearance(plain.joints.reshape(-1, robot.dof), "scene", scene)
print(f"free without the check: {int((clear > 0).sum())}/{clear.size}")
