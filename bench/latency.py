"""Where the time of a one-pose solve goes: the command line cold and warm, and a fresh process phase by phase.

- ``help``: wall seconds of ``tinode --help``, each in a fresh process (it loads
  the command table alone: no torch, no Taichi, no command's module); the
  median of several.

- ``cli``: wall seconds of ``tinode solve POSE.csv -n 1 --seed 0 -o OUT.csv`` on a
  one-pose CSV (the first pose of examples/panda_poses.csv, or --model's robot
  at a random configuration), each in a fresh process. Per run a new, empty
  Taichi offline cache ("cold": a new user's first run), then two runs on the
  cache it filled ("warm": every later run). Every run's output must be the
  same bytes, or the script stops.
- ``phases``: the same job inside one fresh process, phase by phase, cold and
  cached as above: the interpreter's start, torch's import, tinode's imports,
  the device choice (Taichi's init), the model's load, the solver's
  construction, the first solve (Taichi's front end compiles the kernels or
  loads them from the cache) and the median of 50 later solves of 1 and of 10
  targets.

    python bench/latency.py [--model NAME|FILE] [--runs 3] [--threads 1] [--json PATH] [--quick]
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import parser, report  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
WARM_RUNS = 2
LATER_SOLVES, QUICK_LATER_SOLVES = 50, 3
HELP_RUNS, QUICK_HELP_RUNS = 11, 5


def probe(model_name: str, later: int, started: float) -> dict:
    """Seconds per phase of a one-pose solve in this (fresh) process; ``started``: the parent's clock at launch."""
    laps, mark = {"interpreter": time.time() - started}, time.perf_counter()

    def lap(name):
        nonlocal mark
        now = time.perf_counter()
        laps[name], mark = now - mark, now

    import numpy as np
    import torch  # noqa: F401

    lap("import torch")
    from tinode.device import select
    from tinode.modelfile import load_model
    from tinode.solver import IKSolver

    lap("import tinode")
    select("cpu")
    lap("device (Taichi init)")
    model = load_model(model_name)
    lap("load model")
    solver = IKSolver(model)
    lap("solver")
    targets = model.robot.fk(model.robot.uniform(10, np.random.default_rng(0)))
    mark = time.perf_counter()
    solver.solve(targets[:1], n=1, seed=0)
    lap("first solve")
    for k in (1, 10):
        times, parts = [], []
        for _ in range(later):
            t0 = time.perf_counter()
            res = solver.solve(targets[:k], n=1, seed=0)
            times.append(time.perf_counter() - t0)
            parts.append(res.timings)
        laps[f"later solve, {k} target(s), median"] = statistics.median(times)
        # Where a later solve's time goes, by the solver's own clocks: drawing starts from the
        # flow, the refinement (kernel launches included), and the rest (inputs, round sizing,
        # keeping, the answer).
        for part in ("sample", "refine"):
            laps[f"later solve, {k} target(s): {part}"] = statistics.median(t[part] for t in parts)
        laps[f"later solve, {k} target(s): the rest"] = statistics.median(
            t["total"] - t["sample"] - t["refine"] for t in parts)
    return laps


def one_pose_csv(model_name: str, path: Path) -> None:
    """The first pose of examples/panda_poses.csv for the Panda, else a pose of ``model_name``'s robot."""
    if model_name == "panda":
        lines = (REPO / "examples" / "panda_poses.csv").read_text().splitlines()
        path.write_text("\n".join(lines[:2]) + "\n")
        return
    import numpy as np

    from tinode.csvfiles import pose_columns, write_csv
    from tinode.modelfile import load_model

    robot = load_model(model_name).robot
    pose = robot.fk(robot.uniform(1, np.random.default_rng(0))).reshape(1, -1)
    write_csv(path, pose_columns(robot.ee_links, robot.n_ee > 1), list(pose.T))


def help_runs(runs: int, env: dict) -> list[dict]:
    """Wall seconds of `tinode --help` in ``runs`` fresh processes (the console script, as a user runs it)."""
    rows = []
    for run in range(runs):
        t0 = time.perf_counter()
        proc = subprocess.run([str(Path(sys.executable).parent / "tinode"), "--help"], env=env,
                              capture_output=True, text=True, timeout=120)
        wall = time.perf_counter() - t0
        if proc.returncode != 0 or "Commands:" not in proc.stdout:
            raise SystemExit(f"tinode --help failed: {proc.stderr[-2000:]}")
        rows.append({"section": "help", "run": run, "cache": "-", "phase": "tinode --help, wall", "s": wall})
    return rows


def cli_runs(model_name: str, runs: int, env: dict) -> list[dict]:
    """Wall seconds of `tinode solve` on one pose, per run: a cold cache, then warm ones on the same cache."""
    rows, reference = [], None
    with tempfile.TemporaryDirectory(prefix="tinode-latency-") as tmp:
        tmp = Path(tmp)
        csv = tmp / "pose.csv"
        one_pose_csv(model_name, csv)
        for run in range(runs):
            cache = tmp / f"cache{run}"
            for state in ["cold"] + ["warm"] * WARM_RUNS:
                out = tmp / "out.csv"
                t0 = time.perf_counter()
                proc = subprocess.run([str(Path(sys.executable).parent / "tinode"), "solve", str(csv), "-m", model_name,
                                       "-n", "1", "--seed", "0", "-o", str(out)],
                                      env={**env, "TI_OFFLINE_CACHE_FILE_PATH": str(cache)},
                                      capture_output=True, text=True, timeout=600)
                wall = time.perf_counter() - t0
                if proc.returncode != 0:
                    raise SystemExit(f"tinode solve failed: {proc.stderr[-2000:]}")
                data = out.read_bytes()
                if reference is None:
                    reference = data
                elif data != reference:
                    raise SystemExit(f"tinode solve wrote different bytes on run {run} ({state})")
                rows.append({"section": "cli", "run": run, "cache": state, "phase": "tinode solve, wall",
                             "s": wall})
    return rows


def phase_runs(model_name: str, runs: int, later: int, env: dict) -> list[dict]:
    """The phases of :func:`probe`, per run: a fresh process on a cold cache, then one on the cache it filled."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="tinode-latency-") as tmp:
        for run in range(runs):
            cache = Path(tmp) / f"cache{run}"
            for state in ("cold", "cached"):
                proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--probe", model_name,
                                       str(later), repr(time.time())],
                                      env={**env, "TI_OFFLINE_CACHE_FILE_PATH": str(cache)},
                                      capture_output=True, text=True, timeout=600)
                if proc.returncode != 0:
                    raise SystemExit(f"latency.py --probe failed: {proc.stderr[-2000:]}")
                laps = json.loads(proc.stdout.strip().splitlines()[-1])
                rows += [{"section": "phases", "run": run, "cache": state, "phase": k, "s": v}
                         for k, v in laps.items()]
    return rows


def summary(rows: list[dict]) -> list[dict]:
    """Median and range over runs, per section, cache state and phase, in first-seen order."""
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["section"], r["cache"], r["phase"]), []).append(r["s"] * 1e3)
    return [{"section": s, "cache": c, "phase": p, "median ms": statistics.median(v), "min ms": min(v),
             "max ms": max(v), "runs": len(v)} for (s, c, p), v in groups.items()]


def main(argv=None) -> int:
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--probe":
        model_name, later, started = sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
        print(json.dumps(probe(model_name, later, started)))
        return 0
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--model", default="panda", help="built-in model name or .tinode file (default panda)")
    ap.add_argument("--runs", type=int, default=3, help="cold caches per section (default 3, 1 quick)")
    ap.add_argument("--threads", type=int, default=0,
                    help="CPU threads for torch and Taichi in the children (default 0: their own, all cores)")
    args = ap.parse_args(argv)
    runs = 1 if args.quick else args.runs
    env = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0"}
    if args.threads:
        env.update(OMP_NUM_THREADS=str(args.threads), TI_CPU_MAX_NUM_THREADS=str(args.threads))
    rows = help_runs(QUICK_HELP_RUNS if args.quick else HELP_RUNS, env)
    rows += cli_runs(args.model, runs, env)
    rows += phase_runs(args.model, runs, QUICK_LATER_SOLVES if args.quick else LATER_SOLVES, env)
    table = summary(rows)
    report("latency", args, table, ["section", "cache", "phase", "median ms", "min ms", "max ms", "runs"],
           runs=rows, model=args.model, threads=args.threads or None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
