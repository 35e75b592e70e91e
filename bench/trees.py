"""One model, two checkouts of tinode: in-process solve times before and after a change, interleaved.

For a change that must not make the CPU path slower (e.g. the device-resident
round loop): the commit given is checked out into a temporary git worktree and
each checkout runs the same timings in fresh processes, alternately
(before, after, before, after, ...), so a slow spell of a shared machine falls
on both. Both load the same model file (the working tree's, unless --model),
so only the code differs. Per job size (``bench.solve.SIZES``, one exact
solution per target) and for 1000 targets x 100 solutions, each run reports the
median of its timed calls (``bench.solve.SIZE_REPEATS``, after one warm-up
call); the table gives, per checkout, the median and the range over runs.
The first row is each process's first solve, of one target: what a
one-pose command line pays on every run for the kernels the job loads (Taichi's
front end runs in every process; its offline cache, filled by one untimed
process per checkout before the runs, skips only the compile).

    python bench/trees.py COMMIT [--model NAME|FILE] [--runs 2] [--threads 1] [--json PATH]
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

import numpy as np

if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

REPO = Path(__file__).resolve().parent.parent
# The many-solutions job: (targets, solutions per target), and its --quick size.
MANY, QUICK_MANY = (1000, 100), (10, 10)
# Targets of each process's first solve (timed on its own, before the warm-up of the job sizes).
FIRST = 1


def import_from(tree: Path) -> None:
    """Import tinode, all of it, from the checkout ``tree``, not from the editable install.

    The installed package maps tinode.kernels, .cli, .datasets and .robots to
    top-level folders of the repository (pyproject's package-dir) through an
    editable-install finder, which would answer for the other checkout's
    tinode.kernels too (an import of tinode.kernels from the tree's tinode falls
    through to it). So that finder goes, and the tree itself joins tinode's path.
    """
    sys.meta_path[:] = [f for f in sys.meta_path if not getattr(f, "__module__", "").startswith("__editable__")]
    sys.path.insert(0, str(tree))
    import tinode

    tinode.__path__.append(str(tree))


def probe(tree: Path, model_path: str, sizes: list[int], repeats: dict, many: tuple[int, int], seed: int) -> dict:
    """Seconds of the process's first solve, then the median per call for each job size, with the tinode
    of ``tree``, and where each module came from."""
    import_from(tree)
    import tinode.kernels.refine
    from tinode.modelfile import load_model
    from tinode.solver import IKSolver

    model = load_model(model_path)
    solver, robot = IKSolver(model), model.robot
    draw = getattr(robot, "uniform", None) or robot.sample  # older checkouts call it sample

    def timed(targets, n, calls):
        solver.solve(targets, n=n, seed=seed)
        times = []
        for _ in range(calls):
            t0 = time.perf_counter()
            solver.solve(targets, n=n, seed=seed)
            times.append(time.perf_counter() - t0)
        return float(np.median(times))

    t0 = time.perf_counter()
    solver.solve(robot.fk(draw(FIRST, np.random.default_rng(seed))), n=1, seed=seed)
    out = {f"{FIRST} x 1, first solve of a fresh process": time.perf_counter() - t0}
    for size in sizes:
        targets = robot.fk(draw(size, np.random.default_rng(seed + 1000 + size)))
        out[f"{size} x 1"] = timed(targets, 1, repeats.get(size, 1))
    targets = robot.fk(draw(many[0], np.random.default_rng(seed + 2000)))
    out[f"{many[0]} x {many[1]}"] = timed(targets, many[1], 1)
    return {"times": out, "files": [tinode.kernels.refine.__file__, sys.modules["tinode.solver"].__file__]}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--probe"]:  # one run, in a child: nothing of the working tree's tinode imported before
        import torch

        model, config = argv[1], json.loads(argv[2])
        torch.set_num_threads(config["threads"])
        print(json.dumps(probe(Path(config["tree"]), model, config["sizes"],
                               {int(k): v for k, v in config["repeats"].items()}, tuple(config["many"]),
                               config["seed"])))
        return 0
    from bench import common
    from bench.solve import QUICK_SIZES, SIZE_REPEATS, SIZES

    ap = common.parser(__doc__.splitlines()[0])
    ap.add_argument("commit", nargs="?", help="the checkout to compare with the working tree (a commit, tag or branch)")
    ap.add_argument("--model", default=None, help="model file both load (default: the working tree's panda)")
    ap.add_argument("--runs", type=int, default=2, help="processes per checkout, alternating (default 2)")
    ap.add_argument("--threads", type=int, default=1, help="torch and Taichi CPU threads (default 1)")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args(argv)
    if args.commit is None:
        ap.error("a commit to compare with is needed")
    source = Path(args.model) if args.model and Path(args.model).exists() else \
        REPO / "robots" / f"{args.model or 'panda'}.tinode"
    if not source.exists():
        ap.error(f"--model {args.model}: neither a file nor a built-in model")

    sizes = list(QUICK_SIZES if args.quick else SIZES)
    config = {"sizes": sizes, "repeats": {} if args.quick else SIZE_REPEATS, "threads": args.threads,
              "many": QUICK_MANY if args.quick else MANY, "seed": args.seed}
    with tempfile.TemporaryDirectory(prefix="tinode-trees-") as tmp:
        model = Path(tmp) / "model.tinode"
        model.write_bytes(source.read_bytes())
        before = Path(tmp) / "before"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-q", str(before), args.commit],
                       check=True)
        try:
            def run(label, tree, cfg):
                env = {**os.environ, "OMP_NUM_THREADS": str(args.threads),
                       "TI_CPU_MAX_NUM_THREADS": str(args.threads)}
                proc = subprocess.run([sys.executable, "-W", "ignore", str(Path(__file__).resolve()), "--probe",
                                       str(model), json.dumps({**cfg, "tree": str(tree)})], env=env,
                                      capture_output=True, text=True, cwd=tmp)
                if proc.returncode != 0:
                    raise SystemExit(f"{label} run failed: {proc.stderr[-2000:]}")
                out = json.loads(proc.stdout.strip().splitlines()[-1])
                if not all(Path(f).resolve().is_relative_to(Path(tree).resolve()) for f in out["files"]):
                    raise SystemExit(f"{label} run imported tinode from elsewhere: {out['files']}")
                return out["times"]

            trees = (("before", before), ("after", REPO))
            # Fills the offline cache with every kernel the jobs load (the same backends at smaller sizes).
            warm = {**config, "sizes": [min(size, 20_000) for size in sizes], "repeats": {}, "many": QUICK_MANY}
            for label, tree in trees:
                run(label, tree, warm)
            runs = {"before": [], "after": []}
            for i in range(args.runs):
                for label, tree in trees:
                    runs[label].append(run(label, tree, config))
                    print(f"run {i + 1}/{args.runs} {label}: done", file=sys.stderr, flush=True)
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(before)], check=False)
    rows = []
    for job in runs["after"][0]:
        row = {"job": job}
        for label in ("before", "after"):
            ms = [1e3 * r[job] for r in runs[label]]
            row[f"{label}_ms"], row[f"{label}_range"] = statistics.median(ms), f"{min(ms):.4g}-{max(ms):.4g}"
        row["after_over_before"] = row["after_ms"] / row["before_ms"]
        rows.append(row)
    common.report("trees", args, rows, ["job", ("before_ms", "before ms"), ("before_range", "before range"),
                                        ("after_ms", "after ms"), ("after_range", "after range"),
                                        ("after_over_before", "after / before")],
                  title=f"Solve times, {args.commit} (before) against the working tree (after)",
                  commit=args.commit, runs=runs, threads=args.threads)
    return 0


if __name__ == "__main__":
    sys.exit(main())
