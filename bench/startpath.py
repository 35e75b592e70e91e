"""Paths from a given start configuration (`tinode path ... --start`): how often one is found, and why not.

For each model and path, S start configurations that do not depend on the
model: uniform random configurations refined (Levenberg-Marquardt, 100
iterations) onto the path's first waypoint, the first exact one per start
(its own seed). On a circle each start gets its own first waypoint: the
circle is rolled so that start i begins at waypoint i N / S, so the starts
lie along the whole circle; a line always begins at its first end. Each goes
through ``plan_path(start=..., seed=0)`` with the CLI's defaults (8
candidates, 4 rounds, max step 0.1); a start passes when a continuous, exact
path comes back whose first waypoint is within the max step of it (checked
again here from the trajectory). The variants switch the parts of
``tinode.trajectory``'s start handling on one by one:

- ``before``: none (the behaviour before 2026-12-17: candidates around the
  start's latent, midpoint-2 in every round, not moved);
- ``shift``: each raw candidate moved by a constant to begin at the start;
- ``follow``: and the continuation from the start when the first round fails;
- ``all``: and RK4-8 / RK4-16 for the later rounds (plan_path's default).

    python bench/startpath.py [--models panda runs/panda.tinode tocabi] [--starts 24] [--variants before all]
    python bench/startpath.py --quick
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import parser, report  # noqa: E402

LINE = {"line": [{"start": [0.45, -0.15, 0.45], "end": [0.45, 0.15, 0.45], "orientation": [0, 1, 0, 0]}]}
VARIANTS = {"before": (False, False, False), "shift": (True, False, False), "follow": (True, True, False),
            "all": (True, True, True)}


def specs_for(model, waypoints: int) -> dict:
    """The paths a model's starts are tried on: its paper circle(s), and a line for the Panda."""
    from tinode.pathspec import load_spec
    from bench.path import PAPER_SPECS

    name = model.robot.name
    out = {}
    if name in PAPER_SPECS:
        out["circle"] = load_spec(PAPER_SPECS[name], model.ee_links, waypoints)
    if name == "panda":
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "line.json"
            path.write_text(json.dumps({"waypoints": max(waypoints // 5, 20), **LINE}))
            out["line"] = load_spec(path, model.ee_links)
    return out


def start_on(solver, target: np.ndarray, seed: int) -> np.ndarray:
    """(dof,) an exact IK solution of one target from uniform seeds: independent of the flow."""
    rng = np.random.default_rng(seed)
    robot = solver.robot
    while True:
        q0 = robot.uniform(256, rng)
        res = solver.refine(q0, np.repeat(target[None], 256, axis=0), 0.1, 0.1, 100)
        if res.ok.any():
            return res.q[np.flatnonzero(res.ok)[0]]


def set_variant(name: str) -> None:
    import tinode.trajectory as trajectory

    shift, follow, ladder = VARIANTS[name]
    trajectory.START_SHIFT, trajectory.FOLLOW = shift, follow
    trajectory.LATER_INTEGRATORS = (("rk4", 8), ("rk4", 16)) if ladder else ()


def try_starts(model, kind: str, spec, n_starts: int, variant: str, seed: int) -> dict:
    from tinode.pathspec import PathSpec
    from tinode.solver import IKSolver
    from tinode.trajectory import is_continuous, plan_path

    set_variant(variant)
    solver = IKSolver(model)
    n_way = spec.waypoints
    shifts = [i * n_way // n_starts for i in range(n_starts)] if spec.closed else [0] * n_starts
    passed, tries, chosen, misses, times = 0, [], {}, [], []
    for i, shift in enumerate(shifts):
        rolled = PathSpec(targets=np.roll(spec.targets, -shift, axis=0), closed=spec.closed)
        start = start_on(solver, rolled.targets[0], seed + i)
        t0 = time.perf_counter()
        res = plan_path(solver, rolled, start=start, seed=0)
        times.append(time.perf_counter() - t0)
        ok = res.joints is not None
        if ok:  # the verdict again, from the trajectory itself
            ok = bool(np.abs(res.joints[0] - start).max() <= 0.1 and is_continuous(res.joints, 0.1, rolled.closed)
                      and (res.pos_err_mm <= 0.1).all() and (res.rot_err_deg <= 0.1).all())
        passed += ok
        tries.append(len(res.tries))
        key = res.chosen_from or "none"
        chosen[key] = chosen.get(key, 0) + 1
        misses.append(res.tries[0]["start_miss"])
        print(f"{model.robot.name} {kind} {variant} start {i} (waypoint {shift}): {'pass' if ok else 'FAIL'}, "
              f"tries {' '.join(t['source'] + ':' + str(t['accepted']) for t in res.tries)}, "
              f"start miss {misses[-1]:.3f}, {times[-1]:.1f} s", file=sys.stderr, flush=True)
    set_variant("all")
    return {"robot": model.robot.name, "model": str(model.path), "path": kind, "waypoints": n_way,
            "variant": variant, "starts": n_starts, "passed": passed, "tries_mean": float(np.mean(tries)),
            "chosen_from": ", ".join(f"{k} x{v}" for k, v in sorted(chosen.items())),
            "start_miss_median": float(np.median(misses)), "start_miss_max": float(np.max(misses)),
            "seconds_median": float(np.median(times)), "seconds_max": float(np.max(times))}


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["panda", "tocabi"])
    ap.add_argument("--starts", type=int, default=24)
    ap.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=["before", "all"])
    ap.add_argument("--paths", nargs="+", choices=["circle", "line"], default=["circle", "line"])
    ap.add_argument("--seed", type=int, default=0, help="seed of the first start configuration (then +1 each)")
    args = ap.parse_args(argv)

    from tinode import load_model

    waypoints = 100 if args.quick else 1000
    n_starts = 3 if args.quick else args.starts
    rows = []
    for source in args.models:
        model = load_model(source)
        for kind, spec in specs_for(model, waypoints).items():
            if kind not in args.paths:
                continue
            for variant in args.variants:
                rows.append(try_starts(model, kind, spec, n_starts, variant, args.seed))
    columns = ["robot", "model", "path", "variant", "starts", "passed", ("tries_mean", "rounds (mean)"),
               ("chosen_from", "chosen from"), ("start_miss_median", "start miss median"),
               ("start_miss_max", "start miss max"), ("seconds_median", "s per path (median)"),
               ("seconds_max", "s max")]
    report("startpath", args, rows, columns, title=f"Paths from a start configuration, {waypoints} waypoints")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
