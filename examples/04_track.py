"""04: a control loop: one exact answer per step, each from where the robot is.

The hand runs once round a 5 cm circle (100 steps, orientation held). Each step
calls track(target, current): the solver refines from the current configuration
(fast, and the answer stays close), and only if that fails or would jump more
than max_step (0.1 rad) does it fall back to the flow, nearest solution first.

Output:
    steps: 100
    exact steps: 100                  steps whose answer is within 0.1 mm / 0.1 deg
    fallbacks: 0                      steps that needed the flow (current configuration not enough)
    max joint change rad: 0.0112      largest change of any joint from one step to the next
    median ms per step: 0.4           wall time of a track() call (the median: the first one compiles)
"""

import time

import numpy as np

import tinode

solver = tinode.IKSolver(tinode.load_model("panda"))
robot = solver.robot
current = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])   # a comfortable start, hand in front
start = robot.fk(current).reshape(7)

# Waypoints on a circle in the x-z plane through the start pose, orientation kept.
angles = np.linspace(0, 2 * np.pi, 101)[1:]
targets = np.tile(start, (100, 1))
targets[:, 0] += 0.05 * np.sin(angles)
targets[:, 2] += 0.05 * (np.cos(angles) - 1)

exact, fallbacks, largest, ms = 0, 0, 0.0, []
for target in targets:
    t0 = time.perf_counter()
    res = solver.track(target, current)       # one target, one robot: (1, 1, 7) joints back
    ms.append(1000 * (time.perf_counter() - t0))
    q = res.joints[0, 0]
    exact += bool(res.success[0, 0])
    fallbacks += int(res.starts[0] > 0)       # starts > 0: the flow was asked
    largest = max(largest, float(np.abs(q - current).max()))
    current = q                               # the robot moves; the next step starts here
print(f"steps: {len(targets)}")
print(f"exact steps: {exact}")
print(f"fallbacks: {fallbacks}")
print(f"max joint change rad: {largest:.4f}")
print(f"median ms per step: {np.median(ms):.1f}")
