"""Cartesian circles to exact, continuous joint paths: tinode.trajectory.plan_path against TRAC-IK.

The paper's paths (DESIGN.md): the Panda circle (centre (0.5545, 0, 0.4745) m,
radius 0.15 m, y-z plane, hand down, 1000 waypoints) and the TOCABI dual
circles (left centre (0.7, 0.3, 0.5), right (0.7, -0.3, 0.5), radius 0.15,
normal (0, -1, 0), in antiphase). Rows:

- ``tinode``: ``plan_path`` per setting (K candidates, integrator, steps); the
  time to an accepted path sums the calls (seed, seed + 1, ...) until one
  accepts a candidate, after an untimed first call (Taichi compiles or loads
  its kernels there; reported as ``first_call_s``), median over ``--repeats``;
- ``trac-ik`` (Panda): waypoint by waypoint, each call started from the previous
  waypoint's answer, the first from a random start; ``--tries`` runs, each
  from its own random start; the time to an accepted path sums the tries
  until one passes.

A path is accepted when every waypoint is exact and no joint moves more than
``--max-step`` (0.1 rad) between waypoints, the closing segment included
(``tinode.trajectory.is_continuous``). The chosen path of every row is checked again
here, independently: yourdfpy FK at every waypoint (``bench.alternatives.Checker``)
and the step rule. ``phase_s`` splits tinode's time into sampling, refinement
and the rest (FK of every waypoint for the error check, continuity, selection).

    python bench/path.py [--quick] [--model NAME|FILE] [--tocabi-model NAME|FILE] [--settings K:M:S,...]
                         [--tries T] [--threads T] [--profile] [--joints NPZ] [--json PATH]
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import alternatives as alt  # noqa: E402
from bench import common  # noqa: E402
from bench import solve as bsolve  # noqa: E402

REPO = Path(__file__).resolve().parent.parent

WAYPOINTS, QUICK_WAYPOINTS = 1000, 100
# (candidates K, integrator, steps) per tinode row; the first is plan_path's and the CLI's default
# (K 8 per round, midpoint 2 steps), the others spend more or less on sampling, where most time goes.
PANDA_SETTINGS = [(8, "midpoint", 2), (32, "rk4", 4), (8, "rk4", 4), (8, "euler", 2), (4, "euler", 2)]
TOCABI_SETTINGS = [(8, "midpoint", 2), (32, "rk4", 4), (8, "euler", 2)]
QUICK_PANDA_SETTINGS = [(8, "midpoint", 2), (4, "euler", 2)]
QUICK_TOCABI_SETTINGS = [(4, "midpoint", 2)]
TRIES, QUICK_TRIES = 5, 2
MAX_ATTEMPTS, QUICK_MAX_ATTEMPTS = 5, 1
MAX_STEP = 0.1
GOAL_PANDA_S = 2.0
# The paper's circles, as the examples give them to `tinode path circle`.
PAPER_SPECS = {"panda": REPO / "examples" / "panda_circle.toml", "tocabi": REPO / "examples" / "tocabi_circles.toml"}


def paper_spec(name: str, ee_links, waypoints: int):
    """The paper's circle(s) of robot ``name`` ('panda' or 'tocabi') at ``waypoints`` waypoints."""
    from tinode.pathspec import load_spec

    return load_spec(PAPER_SPECS[name], ee_links, waypoints)


def verify(checker, spec, traj: np.ndarray | None, max_step: float) -> dict:
    """The independent check of one trajectory: yourdfpy at every waypoint and the step rule."""
    from tinode.metrics import error_summary
    from tinode.trajectory import is_continuous, largest_step

    if traj is None:
        return {"checked_exact_rate": None, "checked_largest_step": None, "checked_accepted": False}
    verdict = checker.check(spec.targets.reshape(spec.waypoints, -1), traj[:, None, :])
    step = float(largest_step(traj, spec.closed))
    return {"checked_exact_rate": verdict.exact_rate, "checked_largest_step": step,
            "checked_accepted": bool(verdict.exact.all() and is_continuous(traj, max_step, spec.closed)),
            "checked_pos_mm": error_summary(verdict.pos_mm), "checked_rot_deg": error_summary(verdict.rot_deg),
            "_exact": verdict.exact[:, 0]}


def tinode_path(solver, spec, robot_name: str, candidates: int, max_step: float, seed: int, repeats: int,
                max_attempts: int, latent_std: float) -> tuple[dict, object]:
    """Time plan_path to an accepted path; returns (row, the accepted PathResult or the last one)."""
    from tinode.integration import name as integrator_name
    from tinode.trajectory import plan_path

    def run(s):
        return plan_path(solver, spec, candidates=candidates, max_step=max_step, seed=s, latent_std=latent_std)

    start = time.perf_counter()
    run(seed)
    first = time.perf_counter() - start
    sequences = []
    for _ in range(repeats if first <= common.LONG_CALL_S else 1):
        results, times = [], []
        for a in range(max_attempts):
            start = time.perf_counter()
            results.append(run(seed + a))
            times.append(time.perf_counter() - start)
            if results[-1].joints is not None:
                break
        sequences.append((sum(times), times, results))
    total, times, results = sorted(sequences, key=lambda s: s[0])[len(sequences) // 2]
    res = results[-1]
    phases = {key: sum(r.timings[key] for r in results) for key in ("sample", "refine", "total")}
    phases["other"] = phases["total"] - phases["sample"] - phases["refine"]
    row = {"robot": robot_name, "method": "tinode plan_path", "integrator": integrator_name(solver.integrator(True)),
           "waypoints": spec.waypoints, "candidates": res.candidates, "candidates_per_round": candidates,
           "attempts": len(results),
           "found": res.joints is not None,
           "time_s": total, "times_s": times, "repeat_totals_s": [s[0] for s in sequences],
           "first_call_s": first, "phase_s": phases,
           "per_attempt": [{"seed": seed + a, "accepted": len(r.accepted), "rejected_error": r.rejected_error,
                            "rejected_step": r.rejected_step, "rejected_both": r.rejected_both,
                            "raw_continuous": r.raw_continuous} for a, r in enumerate(results)],
           "accepted": len(res.accepted), "rejected_error": res.rejected_error,
           "rejected_step": res.rejected_step, "rejected_both": res.rejected_both,
           "raw_continuous_frac": res.raw_continuous / res.candidates,
           "largest_step": None if res.joints is None else res.largest_step}
    return row, res


def tracik_path(adapter, spec, tries: int, max_step: float, seed: int, checker) -> tuple[dict, np.ndarray]:
    """TRAC-IK waypoint by waypoint, each call started from the previous answer; ``tries`` random first starts.

    Returns:
        (row, the first accepted trajectory, else the last try's), accepted meaning
        every waypoint exact by the yourdfpy check and every step within ``max_step``.
    """
    from tinode.trajectory import is_continuous

    rng = np.random.default_rng(seed)
    goals = spec.targets[:, 0]
    outcomes, chosen = [], None
    for _ in range(tries):
        traj = np.empty((spec.waypoints, adapter.robot.dof))
        found = np.zeros(spec.waypoints, dtype=bool)
        q = adapter._random_start(rng)
        start = time.perf_counter()
        for w, goal in enumerate(goals):
            ok, q_new = adapter.solve_from(goal, q)
            found[w] = ok
            if ok:
                q = q_new
            traj[w] = q_new
        wall = time.perf_counter() - start
        exact = checker.check(goals, traj[:, None, :]).exact[:, 0]
        smooth = bool(is_continuous(traj, max_step, spec.closed))
        outcomes.append({"time_s": wall, "found_rate": float(found.mean()), "exact_rate": float(exact.mean()),
                         "continuous": smooth, "accepted": bool(exact.all() and smooth)})
        if chosen is None and outcomes[-1]["accepted"]:
            chosen = traj
    first_ok = next((i for i, o in enumerate(outcomes) if o["accepted"]), None)
    row = {"robot": adapter.robot.name, "method": "trac-ik, started from the previous waypoint",
           "waypoints": spec.waypoints, "candidates": tries, "attempts": len(outcomes) if first_ok is None
           else first_ok + 1, "found": first_ok is not None,
           "time_s": sum(o["time_s"] for o in outcomes[:(len(outcomes) if first_ok is None else first_ok + 1)]),
           "time_per_try_s": statistics.median(o["time_s"] for o in outcomes),
           "accepted": sum(o["accepted"] for o in outcomes),
           "rejected_error": sum(o["exact_rate"] < 1 for o in outcomes),
           "rejected_step": sum(not o["continuous"] for o in outcomes),
           "rejected_both": sum(o["exact_rate"] < 1 and not o["continuous"] for o in outcomes),
           "tries": outcomes, "options": adapter.options()}
    return row, chosen if chosen is not None else traj


def _finish(row: dict, check: dict, spec, saved, row_id: str, traj) -> dict:
    row["id"] = row_id
    row.update({k: v for k, v in check.items() if not k.startswith("_")})
    if saved is not None and traj is not None:
        saved[f"{row_id}/joints"] = traj
        saved[f"{row_id}/targets"] = spec.targets.reshape(spec.waypoints, -1)
        saved[f"{row_id}/exact"] = check["_exact"]
        saved[f"{row_id}/closed"] = np.array(spec.closed)
    return row


def profile_plan(solver, spec, candidates: int, seed: int, latent_std: float, top: int = 12) -> list[dict]:
    """cProfile of one plan_path call: the functions with the most cumulative time."""
    import cProfile
    import pstats

    from tinode.trajectory import plan_path

    prof = cProfile.Profile()
    prof.enable()
    plan_path(solver, spec, candidates=candidates, seed=seed, latent_std=latent_std)
    prof.disable()
    stats = pstats.Stats(prof)
    rows = []
    for (file, line, func), (_, calls, tottime, cumtime, _) in stats.stats.items():
        rows.append({"function": f"{Path(file).name}:{line}({func})", "calls": calls, "self_s": tottime,
                     "cumulative_s": cumtime})
    return sorted(rows, key=lambda r: -r["cumulative_s"])[:top]


ROW_COLUMNS = ["robot", "method", "integrator", "waypoints", "candidates", "attempts",
               ("time_s", "time to accepted s"),
               ("first_call_s", "first call s"), "accepted", ("rejected_error", "rej. error"),
               ("rejected_step", "rej. step"), ("rejected_both", "rej. both"),
               ("raw_continuous_frac", "raw continuous"), ("largest_step", "largest step rad"),
               ("checked_exact_rate", "waypoints exact (checked)"), ("checked_accepted", "accepted (checked)")]


def parse_settings(text: str) -> list[tuple[int, str, int]]:
    """'32:rk4:4,8:euler:2' -> [(32, 'rk4', 4), (8, 'euler', 2)] (candidates, integrator, steps)."""
    out = []
    for item in text.split(","):
        k, method, steps = item.split(":")
        out.append((int(k), method, int(steps)))
    return out


def robot_rows(model, info_key: str, spec, settings, args, repeats: int, attempts: int, saved, profile_out):
    """One tinode row per setting for one robot; the first setting is profiled when asked."""
    from tinode.solver import IKSolver

    checker = alt.Checker(model.robot)
    rows = []
    for i, (k, method, steps) in enumerate(settings):
        solver = IKSolver(model, steps=steps, method=method)
        row, res = tinode_path(solver, spec, info_key, k, args.max_step, args.seed, repeats, attempts,
                               args.latent_std)
        rows.append(_finish(row, verify(checker, spec, res.joints, args.max_step), spec, saved,
                            f"tinode-{info_key}-K{k}-{method}{steps}", res.joints))
        if i == 0 and profile_out is not None:
            profile_out += profile_plan(solver, spec, k, args.seed, args.latent_std)
    return rows, checker


def main(argv=None) -> int:
    ap = common.parser(__doc__.splitlines()[0])
    ap.add_argument("--model", default="panda", help="Panda model: built-in name or .tinode file (default: "
                                                     "the built-in panda model)")
    ap.add_argument("--tocabi-model", default="tocabi", help="TOCABI model, likewise ('none' skips it)")
    ap.add_argument("--waypoints", type=int, default=None, help=f"waypoints (default {WAYPOINTS})")
    ap.add_argument("--settings", type=parse_settings, default=None,
                    help="Panda tinode rows as K:integrator:steps,... (default "
                         + ",".join(f"{k}:{m}:{n}" for k, m, n in PANDA_SETTINGS) + ")")
    ap.add_argument("--tocabi-settings", type=parse_settings, default=None,
                    help="TOCABI rows, likewise (default "
                         + ",".join(f"{k}:{m}:{n}" for k, m, n in TOCABI_SETTINGS) + ")")
    ap.add_argument("--tries", type=int, default=None, help=f"TRAC-IK random first starts (default {TRIES})")
    ap.add_argument("--max-step", type=float, default=MAX_STEP, help="continuity limit [rad] (default 0.1)")
    ap.add_argument("--latent-std", type=float, default=1.0, help="tinode's latent std (default 1.0)")
    ap.add_argument("--repeats", type=int, default=None, help="timed sequences per tinode row (default 3)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (default 0: torch's own, one per core)")
    ap.add_argument("--seed", type=int, default=3, help="latent and start seed")
    ap.add_argument("--profile", action="store_true", help="also cProfile one call of the first Panda setting")
    ap.add_argument("--joints", type=Path, default=None,
                    help="write the checked trajectories to this .npz (default beside the JSON with --quick)")
    args = ap.parse_args(argv)
    q = args.quick
    waypoints = args.waypoints or (QUICK_WAYPOINTS if q else WAYPOINTS)
    settings = args.settings or (QUICK_PANDA_SETTINGS if q else PANDA_SETTINGS)
    tocabi_settings = args.tocabi_settings or (QUICK_TOCABI_SETTINGS if q else TOCABI_SETTINGS)
    tries = args.tries or (QUICK_TRIES if q else TRIES)
    repeats = args.repeats if args.repeats is not None else (1 if q else 3)
    attempts = QUICK_MAX_ATTEMPTS if q else MAX_ATTEMPTS
    threads = bsolve.set_threads(args.threads)

    json_path = args.json or common.default_json_path("path", q)
    joints_path = args.joints or (json_path.with_suffix(".npz") if q else None)
    saved = {} if joints_path else None
    load_start = os.getloadavg()[0]
    models, profile, skipped = {}, [] if args.profile else None, []

    model, models["panda"] = bsolve.load(args.model)
    spec = paper_spec("panda", model.ee_links, waypoints)
    rows, checker = robot_rows(model, "panda", spec, settings, args, repeats, attempts, saved, profile)
    reason = alt.unavailable_reason(alt.TracIK)
    if reason:
        skipped.append({"row": "trac-ik panda", "reason": reason})
    else:
        row, traj = tracik_path(alt.TracIK(model.robot), spec, tries, args.max_step, args.seed, checker)
        rows.append(_finish(row, verify(checker, spec, traj, args.max_step), spec, saved, "trac-ik-panda", traj))
    if args.tocabi_model.lower() != "none":
        model, models["tocabi"] = bsolve.load(args.tocabi_model)
        rows += robot_rows(model, "tocabi", paper_spec("tocabi", model.ee_links, waypoints), tocabi_settings, args,
                           repeats, attempts, saved, None)[0]
    if saved is not None:
        bsolve.write_npz(joints_path, saved)
    met = goals(rows, waypoints)
    common.report("path", args, rows, ROW_COLUMNS,
                  title=f"Circles of {waypoints} waypoints to exact joint paths (max step {args.max_step} rad)",
                  models=models, max_step=args.max_step, seed=args.seed, latent_std=args.latent_std,
                  profile=profile or [], skipped=skipped, goals=met, threads=threads, load_avg_start=load_start,
                  load_avg_end=os.getloadavg()[0], joints_file=str(joints_path) if joints_path else None)
    for info in models.values():
        print(bsolve.model_line(info))
    print("\n## Where tinode's time goes (s, summed over the attempts)\n")
    print(common.markdown_table([{"robot": r["robot"], "integrator": r["integrator"], "candidates": r["candidates"],
                                  **r["phase_s"]} for r in rows if "phase_s" in r],
                                ["robot", "integrator", "candidates", "sample", "refine", "other", "total"]))
    if profile:
        print("\n## cProfile of one Panda plan_path call, first setting\n")
        print(common.markdown_table(profile, ["function", "calls", "self_s", "cumulative_s"]))
    print(f"\nthreads {threads}; load average {load_start:.2f} at the start, {os.getloadavg()[0]:.2f} at the end")
    for s in skipped:
        print(f"skipped {s['row']}: {s['reason']}")
    common.print_goals(met)
    return 0


def goals(rows: list[dict], waypoints: int) -> list[dict]:
    """Issue 6's goal, for plan_path's default setting and for the fastest accepted Panda setting."""
    panda = [r for r in rows if r["robot"] == "panda" and r["method"] == "tinode plan_path"]
    out = []
    for label, row in (("first setting", panda[0]),
                       ("fastest setting", min(panda, key=lambda r: (not r["checked_accepted"], r["time_s"])))):
        out.append({"goal": f"Panda circle, {waypoints} waypoints, accepted exact path in <= {GOAL_PANDA_S:g} s "
                            f"({label}: K {row['candidates']}, {row['integrator']})",
                    "measured": row["time_s"],
                    "met": bool(row["checked_accepted"] and row["time_s"] <= GOAL_PANDA_S)})
    return out


if __name__ == "__main__":
    sys.exit(main())
