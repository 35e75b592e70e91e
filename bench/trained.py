"""A robot of the user's own, trained by a plain `tinode train`: its solves with and without the start flow.

Trains ``--robot`` (default examples/arm7_wide.urdf, an arm with four ±2 pi joints)
with exactly what a user runs, ``tinode train ROBOT --time T --threads 1 -o
FILE`` (its own process; the run ends with the start flow `tinode train` now
distills within the budget, docs/training.md), then solves 1000 targets (FK of
seeded uniform configurations) with one exact solution each, in one process,
calls alternating: ``IKSolver(model)`` (the start flow draws the refinement
starts) and ``IKSolver(model, start_flow=False)`` (the full flow draws them, as
every trained model did before), beside TRAC-IK (pytracik, one call per target
from a random start) and the built-in Panda model on its own 1000 targets (the
built-in speed the trained robot should reach). Exact rates by the
independent check (yourdfpy FK, 0.1 mm, 0.1 deg, the URDF's limits) of each
setting's last call; throughput as exact solutions per second against
TRAC-IK's. The 1-minute load average is recorded at the start
(``load_avg_start``), at the report (``machine``) and at the end
(``load_avg_end``): on a shared CPU the training takes fewer steps and every
time is slower than on a quiet one.

    python bench/trained.py [--time 4m] [--robot URDF] [--model FILE] [--targets 1000] [--json PATH]
    python bench/trained.py --quick         # arm6_offset for seconds, 20 targets: what the tests run
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import common  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
ROBOT, QUICK_ROBOT = REPO / "examples" / "arm7_wide.urdf", REPO / "examples" / "arm6_offset.urdf"
TARGETS, QUICK_TARGETS = 1000, 20
CALLS, QUICK_CALLS = 7, 2
# --quick trains for seconds at the small sizes of the tests' runs.
QUICK_TRAIN = ("--time", "8s", "--width", "32", "--depth", "2", "--batch", "256", "--val-every", "0",
               "--val-targets", "100", "--chunk", "4096")


def train(robot: Path, time_text: str, out: Path, quick: bool) -> dict:
    """Run `tinode train` as a user does; its command, wall time and the summary its file stores."""
    from tinode.modelfile import read_model_file

    cmd = [sys.executable, "-m", "tinode.cli", "train", str(robot), "--threads", "1", "-o", str(out)]
    cmd += list(QUICK_TRAIN) if quick else ["--time", time_text]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True,
                          env=dict(os.environ, ENABLE_TAICHI_HEADER_PRINT="0"))
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"tinode train failed:\n{proc.stderr[-3000:]}")
    sys.stderr.write(proc.stderr)
    data = read_model_file(out)
    t, st = data["training"], (data.get("start_flow") or {}).get("training") or {}
    last = t["history"][-1]["raw"][0] if t["history"] else None
    return {"command": "tinode " + " ".join(cmd[3:]), "wall_s": wall, "main_steps": t["step"],
            "main_s": t["elapsed_s"], "start_flow_steps": st.get("step"), "start_flow_s": st.get("elapsed_s"),
            "start_flow_pairs": (st.get("settings") or {}).get("distill_pairs"),
            "raw_median_mm_std1": None if last is None else last["pos_mm"]["median"],
            "raw_median_deg_std1": None if last is None else last["rot_deg"]["median"]}


def solve_rows(model_path, targets, calls: int, label: str, checker) -> list[dict]:
    """One exact solution per target with the start flow and without, calls alternating."""
    import numpy as np

    from tinode.modelfile import load_model
    from tinode.solver import IKSolver

    model = load_model(model_path)
    settings = [("start flow", IKSolver(model))] if model.start_flow is not None else []
    settings.append(("full flow", IKSolver(model, start_flow=False)))
    for _, solver in settings:  # the kernels a job of this size loads, outside the timings
        solver.solve(targets[:50], n=1, seed=0)
        solver.solve(targets, n=1, seed=0)
    times, last = [[] for _ in settings], [None] * len(settings)
    for call in range(calls):
        for i, (_, solver) in enumerate(settings):
            t0 = time.perf_counter()
            last[i] = solver.solve(targets, n=1, seed=call + 1)
            times[i].append(time.perf_counter() - t0)
    rows = []
    for (name, solver), t, sol in zip(settings, times, last):
        verdict = checker.check(targets, np.asarray(sol.joints).reshape(len(targets), 1, -1))
        median = float(np.median(t))
        rows.append({"model": label, "starts_from": name, "targets": len(targets), "calls": calls,
                     "median_s": median, "best_s": float(min(t)), "exact_rate": verdict.exact_rate,
                     "own_exact_rate": float(np.asarray(sol.success).mean()),
                     "exact_per_s": float(verdict.exact.sum()) / median,
                     "starts_per_target": float(np.asarray(sol.starts).mean()),
                     "sample_s": sol.timings["sample"], "refine_s": sol.timings["refine"],
                     "start_integrator": "-".join(map(str, solver.integrator(True, first_round=True)))})
    return rows


def tracik_row(robot, targets, seed: int, checker) -> dict | None:
    from bench import alternatives as alt

    if alt.unavailable_reason(alt.TracIK) is not None:
        return None
    row, _, _ = alt.evaluate(alt.TracIK(robot), targets, 1, seed, checker)
    return {"model": robot.name, "starts_from": "trac-ik (random start)", "targets": len(targets), "calls": 1,
            "median_s": row["wall_s"], "exact_rate": row["exact_rate"], "exact_per_s": row["exact_per_s"]}


def main(argv=None) -> int:
    ap = common.parser(__doc__.splitlines()[0])
    ap.add_argument("--time", default="4m", help="tinode train's --time (default 4m)")
    ap.add_argument("--robot", type=Path, default=None, help="URDF to train (default examples/arm7_wide.urdf)")
    ap.add_argument("--model", type=Path, default=None, help="solve with this trained file instead of training")
    ap.add_argument("--targets", type=int, default=None, help=f"targets (default {TARGETS})")
    ap.add_argument("--seed", type=int, default=7, help="seed of the targets")
    ap.add_argument("--no-panda", action="store_true", help="leave out the built-in Panda's row")
    args = ap.parse_args(argv)

    import torch

    from bench import alternatives as alt
    from tinode.modelfile import load_model

    torch.set_num_threads(1)
    load_start = round(os.getloadavg()[0], 2)
    k = args.targets or (QUICK_TARGETS if args.quick else TARGETS)
    calls = QUICK_CALLS if args.quick else CALLS
    robot_file = args.robot or (QUICK_ROBOT if args.quick else ROBOT)
    with tempfile.TemporaryDirectory(prefix="tinode-trained-") as tmp:
        training = None
        path = args.model
        if path is None:
            path = Path(tmp) / "trained.tinode"
            training = train(robot_file, args.time, path, args.quick)
        robot = load_model(path).robot
        targets, _ = alt.make_targets(robot, k, args.seed)
        checker = alt.Checker(robot)
        rows = solve_rows(path, targets, calls, robot.name, checker)
    trac = tracik_row(robot, targets, args.seed, checker)
    if trac is not None:
        rows.append(trac)
    if not args.no_panda:
        from tinode import load_robot

        panda = load_robot("panda")
        p_targets, _ = alt.make_targets(panda, k, args.seed)
        rows += [dict(r, model="panda (built-in)") for r in solve_rows("panda", p_targets, calls, "panda",
                                                                      alt.Checker(panda))
                 if r["starts_from"] == "start flow"]
    base = trac["exact_per_s"] if trac else None
    for r in rows:
        r["x_tracik"] = None if not base else r["exact_per_s"] / base
    columns = ["model", ("starts_from", "starts from"), "targets", ("median_s", "median s"), ("exact_rate", "exact"),
               ("exact_per_s", "exact / s"), ("x_tracik", "x TRAC-IK"), ("starts_per_target", "starts / target"),
               ("sample_s", "sample s"), ("refine_s", "refine s"), ("start_integrator", "first round")]
    if training:
        print(f"trained: {training['main_steps']} steps in {training['main_s']:.0f} s, start flow "
              f"{training['start_flow_steps']} steps in {training['start_flow_s'] or 0:.0f} s "
              f"({training['start_flow_pairs']} pairs); `{training['command']}` took {training['wall_s']:.0f} s wall",
              file=sys.stderr)
    common.report("trained", args, rows, columns,
                  title=f"{robot.name}: 1 exact solution per target, start flow against the full flow",
                  training=training, load_avg_start=load_start, load_avg_end=round(os.getloadavg()[0], 2),
                  model=None if args.model is None else str(args.model))
    return 0


if __name__ == "__main__":
    sys.exit(main())
