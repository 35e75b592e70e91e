"""02: a Cartesian circle as one continuous joint trajectory, exact at every waypoint.

examples/panda_circle.toml is NODE IK's Panda circle (radius 0.15 m, hand down,
1000 waypoints). plan_path draws a few candidate trajectories from the flow (one
latent each, held along the path, so neighbouring waypoints get neighbouring
solutions), refines every waypoint, and keeps the candidates that are exact
everywhere and never move a joint more than max_step between waypoints.

Output:
    waypoints: 1000
    closed: True                      a circle ends where it began; that last step counts too
    candidates: 4                     trajectories tried
    accepted: 4                       of them exact and continuous
    largest step rad: 0.0032          largest joint change between neighbouring waypoints (closing step too)
    step limit rad: 0.1               the max_step it had to keep
    max pos err mm: 0.0997            worst over the waypoints of the chosen trajectory
    max rot err deg: 0.0209
"""

import numpy as np

import tinode
from tinode.pathspec import load_spec
from tinode.trajectory import plan_path

solver = tinode.IKSolver(tinode.load_model("panda"))
# A spec has one shape per end effector, in the model's order: it needs the model's end-effector links.
spec = load_spec("examples/panda_circle.toml", solver.robot.ee_links)
max_step = 0.1                                # rad per joint between waypoints: no jumps
# Four candidates (the default is 8) are plenty on this circle and halve the sampling.
path = plan_path(solver, spec, candidates=4, max_step=max_step, seed=0)
if path.joints is None:                       # no candidate passed (not expected on this circle)
    raise SystemExit("no continuous exact trajectory found")

steps = np.abs(np.diff(path.joints, axis=0, append=path.joints[:1]))   # append: the closing step
print(f"waypoints: {len(path.joints)}")
print(f"closed: {spec.closed}")
print(f"candidates: {path.candidates}")
print(f"accepted: {len(path.accepted)}")
print(f"largest step rad: {steps.max():.4f}")
print(f"step limit rad: {max_step}")
print(f"max pos err mm: {path.pos_err_mm.max():.4f}")
print(f"max rot err deg: {path.rot_err_deg.max():.4f}")
