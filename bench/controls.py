"""Everyday IK controls on the Panda: what each costs beside a plain solve, and "nearest" beside TRAC-IK's Distance mode.

Targets: FK of seeded uniform configurations (``bench.alternatives.make_targets``);
references, where a row needs them, are those configurations moved by normal
noise of ``--ref-noise`` rad per joint (clipped to the limits), so a reference
is near one solution without reaching its target. Rows:

- ``cost``: tinode in-process, median of ``--repeats`` calls after a warm-up
  call, n = 1 unless stated: plain; ``near``; ``locked`` (panda_joint1 held at
  0.3, targets made with it there); ``bounds`` position only (the targets'
  rotations replaced by random ones) and free about the tool's z (the targets
  turned about their own z by a random angle); plain and ``distinct`` (D = 0.5)
  at n = 10. Every answer is judged by yourdfpy's FK (beyond the bounds where
  there are some, ``tinode.pose.bounded_errors``).
- ``nearest``: the same targets and references, tinode ``solve(n=1, near=refs)``
  against TRAC-IK (pytracik) in Distance mode started from the reference (it
  runs its whole timeout and returns the solution nearest its start): exact
  rate by the same judge, joint distance of the answer to its reference, wall
  time and targets per second. TRAC-IK in Speed mode from the reference is
  there too, as what a one-solution solver gives from the current state.

    python bench/controls.py [--quick] [--targets K] [--repeats R] [--json PATH]
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import alternatives as alt  # noqa: E402
from bench import common  # noqa: E402

TARGETS, QUICK_TARGETS = 1000, 20
LOCK_JOINT, LOCK_VALUE = "panda_joint1", 0.3
DISTINCT_N, DISTINCT_D = 10, 0.5
TRACIK_TIMEOUT_S = 0.005
POSITION_ONLY = [0, 0, 0, np.inf, np.inf, np.inf]
FREE_Z = [0, 0, 0, 0, 0, np.inf]
GOAL_COST = 1.5  # every control's n = 1 time within this factor of the plain solve's


def cost_rows(solver, checker, targets, q_true, refs, repeats: int, seed: int) -> list[dict]:
    """One row per control: median wall time of ``repeats`` calls and the judged exact rate."""
    from tinode.pose import axis_angle_quat, quat_mul

    robot, rng = solver.robot, np.random.default_rng(seed)
    k = len(targets)
    q_lock = q_true.copy()
    q_lock[:, robot.joint_names.index(LOCK_JOINT)] = LOCK_VALUE
    locked_targets = robot.fk(q_lock)[:, 0]
    any_rotation = targets.copy()
    any_rotation[:, 3:] = axis_angle_quat(rng.standard_normal((k, 3)), rng.uniform(0, np.pi, k))
    turned = targets.copy()
    turned[:, 3:] = quat_mul(targets[:, 3:], axis_angle_quat(np.array([0.0, 0, 1]), rng.uniform(-np.pi, np.pi, k)))
    jobs = [
        ("plain", 1, targets, {}, None),
        ("near", 1, targets, {"near": refs}, None),
        (f"locked {LOCK_JOINT}={LOCK_VALUE}", 1, locked_targets, {"locked": {LOCK_JOINT: LOCK_VALUE}}, None),
        ("bounds: position only", 1, any_rotation, {"bounds": POSITION_ONLY}, POSITION_ONLY),
        ("bounds: free about z", 1, turned, {"bounds": FREE_Z}, FREE_Z),
        ("plain", DISTINCT_N, targets, {}, None),
        (f"distinct {DISTINCT_D}", DISTINCT_N, targets, {"min_distance": DISTINCT_D}, None),
    ]
    rows = []
    for name, n, goal, options, bounds in jobs:
        timing = common.time_call(lambda: solver.solve(goal, n=n, seed=seed, **options), repeats=repeats)
        res = timing.result
        exact = checker.check(goal, res.joints, bounds).exact
        rows.append({"control": name, "n": n, "targets": k, "time_s": timing.median, "first_call_s": timing.first,
                     "per_target_us": 1e6 * timing.median / k, "exact_rate": float(exact.mean()),
                     "targets_solved": float(exact.all(axis=1).mean()), "starts": int(res.starts.sum())})
    for row in rows:
        base = next(r for r in rows if r["control"] == "plain" and r["n"] == row["n"])
        row["x_plain"] = row["time_s"] / base["time_s"]
    return rows


def nearest_rows(solver, checker, targets, refs, seed: int, quick: bool) -> tuple[list[dict], list[str]]:
    """tinode's near mode beside TRAC-IK's Distance and Speed modes from the same references."""
    k = len(targets)
    answers, skipped = [], []
    timing = common.time_call(lambda: solver.solve(targets, n=1, near=refs, seed=seed), repeats=1 if quick else 3)
    answers.append(("tinode", "solve(n=1, near=reference)", timing.result.joints, timing.median))
    reason = alt.unavailable_reason(alt.TracIK)
    if reason is not None:
        skipped.append(f"trac-ik: {reason}")
    else:
        for mode in ("Distance", "Speed"):
            tracik = alt.TracIK(solver.robot, timeout_s=TRACIK_TIMEOUT_S, solve_type=mode)
            joints = np.full((k, 1, solver.robot.dof), np.nan)
            start = time.perf_counter()
            for t in range(k):
                found, q = tracik.solve_from(targets[t], refs[t])
                if found:
                    joints[t, 0] = q
            answers.append(("trac-ik", f"{mode} mode, start = reference, {1000 * TRACIK_TIMEOUT_S:g} ms timeout",
                            joints, time.perf_counter() - start))
    rows = []
    for solver_name, setting, joints, wall in answers:
        exact = checker.check(targets, joints).exact[:, 0]
        dist = np.linalg.norm(joints[:, 0] - refs, axis=1)
        rows.append({"solver": solver_name, "setting": setting, "targets": k, "exact_rate": float(exact.mean()),
                     "dist_mean": float(dist[exact].mean()) if exact.any() else None,
                     "dist_median": float(np.median(dist[exact])) if exact.any() else None,
                     "time_s": wall, "targets_per_s": k / wall})
    return rows, skipped


def main(argv=None) -> int:
    ap = common.parser(__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=None, help=f"targets (default {TARGETS}, {QUICK_TARGETS} quick)")
    ap.add_argument("--repeats", type=int, default=None, help="timed calls per cost row (default 3, 1 quick)")
    ap.add_argument("--ref-noise", type=float, default=0.3, help="reference = true joints + N(0, this) rad")
    ap.add_argument("--seed", type=int, default=7, help="target seed; references and latents derive from it")
    args = ap.parse_args(argv)
    k = args.targets or (QUICK_TARGETS if args.quick else TARGETS)
    repeats = args.repeats if args.repeats is not None else (1 if args.quick else 3)

    from tinode import IKSolver, load_model

    model = load_model("panda")
    robot, solver = model.robot, IKSolver(model)
    checker = alt.Checker(robot)
    targets, q_true = alt.make_targets(robot, k, args.seed)
    rng = np.random.default_rng(args.seed + 1)
    refs = np.clip(q_true + args.ref_noise * rng.standard_normal(q_true.shape), robot.lower, robot.upper)
    load = os.getloadavg()[0]
    cost = cost_rows(solver, checker, targets, q_true, refs, repeats, args.seed)
    nearest, skipped = nearest_rows(solver, checker, targets, refs, args.seed, args.quick)
    worst = max(r["x_plain"] for r in cost if r["control"] != "plain")
    tinode, tracik = nearest[0], next((r for r in nearest if r["setting"].startswith("Distance")), None)
    goals = [{"goal": f"every control's time within {GOAL_COST}x the plain solve's", "measured": worst,
              "met": worst <= GOAL_COST}]
    if tracik is not None and tracik["dist_mean"] is not None:
        goals.append({"goal": "near: mean joint distance below TRAC-IK Distance mode's",
                      "measured": tinode["dist_mean"] / tracik["dist_mean"],
                      "met": tinode["dist_mean"] < tracik["dist_mean"]})
        goals.append({"goal": "near: throughput above TRAC-IK Distance mode's",
                      "measured": tinode["targets_per_s"] / tracik["targets_per_s"],
                      "met": tinode["targets_per_s"] > tracik["targets_per_s"]})
    columns = ["control", "n", "targets", ("time_s", "time s"), ("per_target_us", "us / target"),
               ("x_plain", "x plain"), ("exact_rate", "exact"), ("targets_solved", "targets solved"), "starts"]
    common.report("controls", args, cost, columns, title=f"Controls on {k} Panda targets, judged by yourdfpy",
                  nearest=nearest, skipped=skipped, goals=goals, ref_noise=args.ref_noise, seed=args.seed,
                  load_avg_start=load, load_avg_end=os.getloadavg()[0])
    print(f"\n## Nearest to a reference (true joints + N(0, {args.ref_noise}) rad)\n")
    print(common.markdown_table(nearest, ["solver", "setting", ("exact_rate", "exact"),
                                          ("dist_mean", "mean dist rad"), ("dist_median", "median dist rad"),
                                          ("time_s", "time s"), ("targets_per_s", "targets / s")]))
    for s in skipped:
        print(f"skipped {s}")
    common.print_goals(goals)
    return 0


if __name__ == "__main__":
    sys.exit(main())
