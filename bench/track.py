"""The control-loop call: IKSolver.track beside TRAC-IK seeded with the previous answer, one run.

Rows (Panda, the built-in model, in-process, nothing else should run):

- ``circle``: the paper's circle (examples/panda_circle.toml, 1000 waypoints: a
  1 kHz loop for a one-second turn), one target a call, each from the previous
  answer: median and p99 microseconds a call, failures, the largest joint step.
  TRAC-IK gets the same waypoints, each call seeded with its previous answer.
- ``batch K``: K robots at once (an RL batch), each from a uniform random
  configuration towards the pose a small random joint motion (normal,
  BATCH_MOTION rad a joint: about 8 mm at the Panda's hand) reaches, so every
  target is reachable: milliseconds a step. (A Cartesian offset of the same
  size sends the targets of poses near the workspace's edge out of reach,
  which no solver can track.)

Every answer is judged by FK of the returned joints (tinode's reported success
and TRAC-IK's own status are not trusted): 0.1 mm, 0.1 deg full angle.

    python bench/track.py [--quick] [--batch K ...]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import common  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
# The batch's joint motion a step [rad, normal per joint]: a policy's step, not a jump.
BATCH_MOTION = 0.01


def _exact(robot, joints, targets) -> np.ndarray:
    from tinode.pose import pose_errors

    pos, rot = pose_errors(targets.reshape(-1, robot.n_ee, 7), robot.fk(joints))
    return (pos.max(-1) <= 0.1) & (rot.max(-1) <= 0.1) & robot.within_limits(joints)


def _circle_tinode(solver, targets, calls) -> dict:
    robot = solver.robot
    q = solver.solve(targets[:1], n=1, seed=0).joints[0, 0]
    times, joints = [], [q]
    for w in range(1, calls):
        t = time.perf_counter()
        res = solver.track(targets[w:w + 1], q)
        times.append(time.perf_counter() - t)
        q = res.joints[0, 0]
        joints.append(q)
    joints = np.array(joints)
    ok = _exact(robot, joints[1:], targets[1:calls])
    return {"solver": "tinode track", "calls": calls - 1, "median_us": 1e6 * float(np.median(times)),
            "p99_us": 1e6 * float(np.percentile(times, 99)), "failures": int((~ok).sum()),
            "largest_step_rad": float(np.abs(np.diff(joints, axis=0)).max())}


def _circle_tracik(robot, targets, start, calls) -> dict | None:
    try:
        from bench.alternatives import TracIK
        ik = TracIK(robot)
    except ImportError:
        return None
    q, times, joints = start, [], [start]
    for w in range(1, calls):
        t = time.perf_counter()
        found, out = ik.solve_from(targets[w], q)
        times.append(time.perf_counter() - t)
        q = out if found else q
        joints.append(q)
    joints = np.array(joints)
    ok = _exact(robot, joints[1:], targets[1:calls])
    return {"solver": "trac-ik (seeded with its previous answer)", "calls": calls - 1,
            "median_us": 1e6 * float(np.median(times)), "p99_us": 1e6 * float(np.percentile(times, 99)),
            "failures": int((~ok).sum()), "largest_step_rad": float(np.abs(np.diff(joints, axis=0)).max())}


def _batch(solver, k: int, repeats: int, rng) -> list[dict]:
    """tinode's rows for a batch of k robots, and TRAC-IK's: the same targets one call a robot."""
    robot = solver.robot
    current = robot.uniform(k, rng)
    moved = np.clip(current + rng.normal(scale=BATCH_MOTION, size=current.shape), robot.lower, robot.upper)
    targets = robot.fk(moved).reshape(k, -1)
    timing = common.time_call(lambda: solver.track(targets, current), repeats=repeats)
    res = timing.result
    ok = _exact(robot, res.joints[:, 0], targets)
    rows = [{"solver": "tinode track", "batch": k, "median_ms": 1000 * timing.median,
             "failures": int((~ok).sum()), "from_the_flow": int((res.starts > 0).sum()),
             "largest_step_rad": float(np.abs(res.joints[:, 0] - current).max())}]
    try:
        from bench.alternatives import TracIK
        ik = TracIK(robot)
    except ImportError:
        return rows
    t0 = time.perf_counter()
    answers = [ik.solve_from(target, q) for target, q in zip(targets, current)]
    took = time.perf_counter() - t0
    joints = np.array([out if found else q for (found, out), q in zip(answers, current)])
    ok = _exact(robot, joints, targets)
    rows.append({"solver": "trac-ik (seeded with the current configuration, a call a robot)", "batch": k,
                 "median_ms": 1000 * took, "failures": int((~ok).sum()), "from_the_flow": None,
                 "largest_step_rad": float(np.abs(joints - current).max())})
    return rows


def main() -> None:
    import tinode
    from tinode.pathspec import load_spec
    from tinode.solver import IKSolver

    ap = common.parser(__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, nargs="*", default=[1, 10, 4096])
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    model = tinode.load_model("panda")
    solver = IKSolver(model)
    spec = load_spec(REPO / "examples" / "panda_circle.toml", model.ee_links)
    targets = spec.targets.reshape(spec.waypoints, -1)
    calls = 50 if args.quick else len(targets)
    tinode_row = _circle_tinode(solver, targets, calls)
    rows = [tinode_row]
    start = solver.solve(targets[:1], n=1, seed=0).joints[0, 0]
    tracik = _circle_tracik(model.robot, targets, start, calls)
    if tracik is not None:
        rows.append(tracik)
    rng = np.random.default_rng(0)
    batches = [row for k in args.batch for row in _batch(solver, k, 2 if args.quick else args.repeats, rng)]
    goals = [{"goal": "track, 1 target, median microseconds a call (<= 100)", "measured": tinode_row["median_us"],
              "met": tinode_row["median_us"] <= 100},
             {"goal": "1 kHz circle: failures (0)", "measured": tinode_row["failures"],
              "met": tinode_row["failures"] == 0},
             {"goal": "1 kHz circle: largest joint step rad (<= 0.05)", "measured": tinode_row["largest_step_rad"],
              "met": tinode_row["largest_step_rad"] <= 0.05}]
    goals += [{"goal": f"track, {b['batch']} targets, ms a step (<= 5)", "measured": b["median_ms"],
               "met": b["median_ms"] <= 5} for b in batches if b["batch"] == 4096 and b["solver"] == "tinode track"]
    common.report("track", args, rows, ["solver", "calls", ("median_us", "median us"), ("p99_us", "p99 us"),
                                        "failures", ("largest_step_rad", "largest step rad")],
                  title="One target a call along the paper's circle, from the previous answer", batches=batches,
                  goals=goals)
    print()
    print(common.markdown_table(batches, ["solver", "batch", ("median_ms", "median ms"), "failures",
                                          ("from_the_flow", "from the flow"), ("largest_step_rad", "largest step")]))
    common.print_goals(goals)


if __name__ == "__main__":
    main()
