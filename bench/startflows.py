"""Models side by side on the same exact-solve jobs, calls alternating: an A/B of start flows.

Two model files that differ in what draws their refinement starts (``tinode
export MODEL OUT --start-flow SMALL.tinode``) solve the same jobs in one
process, each job's timed calls alternating between the models so that a
drift of the machine's speed falls on both alike (this VM's speed varies by
1.6x between runs an hour apart). Jobs, Panda-sized: 1, 10, 100 and 1000
targets with one exact solution each, 1000 targets x 100, 200,000 targets x
1. Per job and model: the median wall time, the exact rate (the solver's own
check; bench/solve.py checks against yourdfpy), targets with every solution,
starts per target, the sample / refine split of the last call, and for
n = 100 the mean pairwise joint distance of the first 100 targets' exact
solutions [rad].

With ``--every-round-alike``, each model also runs as it would without the
distilled first round (tinode.solver.DISTILLED_FIRST_ROUND), every round at
midpoint-2: the A/B of that rule, one model.

    python bench/startflows.py robots/panda.tinode /tmp/panda-other-start.tinode [--threads 0]
    python bench/startflows.py panda --every-round-alike
    python bench/startflows.py panda panda --quick     # seconds, for the tests
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import parser, report  # noqa: E402

# (name, targets, solutions per target, timed calls per model)
JOBS = ((("1 target", 1, 1, 30), ("10 targets", 10, 1, 30), ("100 targets", 100, 1, 10),
         ("1000 targets", 1000, 1, 15), ("1000 x 100", 1000, 100, 3), ("200k targets", 200_000, 1, 2)))
QUICK_JOBS = (("1 target", 1, 1, 2), ("10 targets", 10, 1, 2), ("20 x 5", 20, 5, 1))
DIVERSITY_TARGETS = 100


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("models", nargs="+", help="built-in model names or .tinode files, compared in this order")
    ap.add_argument("--seed", type=int, default=7, help="target seed; call r of every model uses latent seed r + 1")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (default 0: torch's own, one per core)")
    ap.add_argument("--every-round-alike", action="store_true",
                    help="also run each model with its first round drawn like the later ones (midpoint-2)")
    args = ap.parse_args(argv)

    import numpy as np
    import torch

    from tinode.metrics import diversity
    from tinode.modelfile import load_model
    from tinode.solver import IKSolver

    if args.threads:
        torch.set_num_threads(args.threads)
    names, solvers = list(args.models), [IKSolver(load_model(m)) for m in args.models]
    if args.every_round_alike:
        for m in args.models:
            alike = IKSolver(load_model(m))
            alike.starter_distilled = False
            names.append(f"{m} (every round midpoint-2)")
            solvers.append(alike)
    robot = solvers[0].robot
    if any(s.robot.describe() != robot.describe() for s in solvers):
        ap.error("the models must be for the same robot")
    jobs = QUICK_JOBS if args.quick else JOBS
    most = max(k for _, k, _, _ in jobs)
    targets = robot.fk(robot.uniform(most, np.random.default_rng(args.seed))).reshape(most, -1)
    for solver in solvers:  # every kernel variant the jobs load, outside the timings
        for _, k, n, _ in jobs:
            solver.solve(targets[:min(k, 50)], n=n, seed=0)
    rows = []
    for job, k, n, calls in jobs:
        times, last = [[] for _ in solvers], [None] * len(solvers)
        for call in range(calls):
            for i, solver in enumerate(solvers):
                t0 = time.perf_counter()
                last[i] = solver.solve(targets[:k], n=n, seed=call + 1)
                times[i].append(time.perf_counter() - t0)
        for model, solver, t, sol in zip(names, solvers, times, last):
            row = {"job": job, "model": model, "start_flow": solver.starter is not solver.sampler,
                   "targets": k, "per_target": n, "calls": calls, "median_ms": 1000 * float(np.median(t)),
                   "exact_rate": float(sol.success.mean()), "targets_solved": sol.targets_solved,
                   "starts_per_target": float(sol.starts.mean()), "sample_ms": 1000 * sol.timings["sample"],
                   "refine_ms": 1000 * sol.timings["refine"]}
            if n > 1:
                row["diversity"] = diversity(sol.joints[:DIVERSITY_TARGETS], sol.success[:DIVERSITY_TARGETS])
            rows.append(row)
            print(f"{job} {model}: {row['median_ms']:.1f} ms, {100 * row['exact_rate']:.2f} % exact", file=sys.stderr)
    columns = ["job", "model", ("median_ms", "median ms"), ("exact_rate", "exact"),
               ("targets_solved", "targets solved"), ("starts_per_target", "starts / target"),
               ("sample_ms", "sample ms"), ("refine_ms", "refine ms"), ("diversity", "diversity rad")]
    report("startflows", args, rows, columns, title=f"{robot.name}: the same jobs, models alternating")
    return 0


if __name__ == "__main__":
    sys.exit(main())
