"""Big jobs: a streamed solve of millions of targets, a kill and resume, Ray local, a reachability map.

Every row runs `tinode` as a user does, in a fresh process, timed from outside
with its peak resident memory (the child's ru_maxrss). Rows:

- ``in-memory``: 200,000 Panda targets (.h5) as one chunk, one exact solution each.
- ``streamed``: 2,000,000 targets from .h5 in the default chunks, to .h5.
- ``resumed``: the same job killed (SIGKILL) once half its chunks are stored, then
  ``--resume``: the time of the rest, and whether the output equals the straight run's.
- ``single`` / ``ray``: 200,000 targets in chunks, one process against ``--ray local --actors 2``
  (both at one thread per process, so the outputs must be identical).
- ``ray-big``: the 2,000,000-target job on ``--ray local --actors 2``, against ``streamed``
  (one process at its default threads), with the actors' start-up amortized.
- ``reach``: ``tinode reach panda --voxel 0.05 --orientations 64``, and its verdicts on
  1000 random poses of the map rechecked with ten times the start budget.

    python bench/jobs.py                   # the figures of docs/jobs.md (about 30 minutes)
    python bench/jobs.py --quick           # small sizes, for the tests
    python bench/jobs.py --rows streamed resumed

Run it on a quiet machine: every row reports a speed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import parser, report  # noqa: E402

ROWS = ("in-memory", "streamed", "resumed", "single", "ray", "ray-big", "reach")
ENV = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0"}


def _tinode(*args, kill_when=None) -> dict:
    """Run `tinode ARGS` in a child; wall seconds, peak RSS [MB], stderr. ``kill_when()`` true: SIGKILL it."""
    start = time.perf_counter()
    cmd = [sys.executable, "-c", "import sys, resource, subprocess; p = subprocess.run(sys.argv[1:]); "
           "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, file=sys.stderr); sys.exit(p.returncode)",
           sys.executable, "-m", "tinode.cli", *map(str, args)]
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    killed = False
    if kill_when is not None:
        while proc.poll() is None:
            if kill_when():
                os.killpg(proc.pid, signal.SIGKILL)
                killed = True
                break
            time.sleep(0.05)
    err = proc.communicate()[1]
    seconds = time.perf_counter() - start
    lines = err.strip().splitlines()
    rss_kb = int(lines[-1]) if lines and lines[-1].isdigit() else 0
    if proc.returncode != 0 and not killed:
        raise RuntimeError(f"tinode {' '.join(map(str, args))} failed:\n{err[-2000:]}")
    return {"seconds": seconds, "rss_mb": rss_kb / 1024, "stderr": "\n".join(lines[:-1]), "killed": killed}


def _exact(stderr: str) -> float:
    for part in stderr.split(","):
        if "exact" in part and "%" in part:
            return float(part.split("exact")[1].split("%")[0])
    return float("nan")


def _targets(path: Path, count: int, seed: int) -> None:
    import h5py
    import numpy as np

    from tinode import load_robot

    robot = load_robot("panda")
    rng = np.random.default_rng(seed)
    with h5py.File(path, "w") as f:
        data = f.create_dataset("poses", shape=(count, 1, 7), dtype="f8")
        for start in range(0, count, 100_000):
            stop = min(count, start + 100_000)
            data[start:stop] = robot.fk(robot.uniform(stop - start, rng))


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--rows", nargs="+", default=list(ROWS), choices=ROWS)
    ap.add_argument("--big", type=int, default=2_000_000, help="targets of the streamed job")
    ap.add_argument("--small", type=int, default=200_000, help="targets of the in-memory and Ray jobs")
    args = ap.parse_args(argv)
    if args.quick:
        args.big, args.small = 3_000, 1_000
    chunk = ["--chunk", "500"] if args.quick else []
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        small, big = tmp / "small.h5", tmp / "big.h5"
        _targets(small, args.small, 1)
        if {"streamed", "resumed", "ray-big"} & set(args.rows):
            _targets(big, args.big, 2)
        per_s = {}
        if "in-memory" in args.rows:
            r = _tinode("solve", small, "--seed", 0, "--chunk", args.small, "-o", tmp / "mem.h5")
            per_s["in-memory"] = args.small / r["seconds"]
            rows.append({"row": "in-memory", "targets": args.small, "seconds": r["seconds"], "rss_mb": r["rss_mb"],
                         "targets_per_s": per_s["in-memory"], "exact_pct": _exact(r["stderr"])})
        if {"streamed", "resumed"} & set(args.rows):
            r = _tinode("solve", big, "--seed", 0, *chunk, "-o", tmp / "big-out.h5")
            rows.append({"row": "streamed", "targets": args.big, "seconds": r["seconds"], "rss_mb": r["rss_mb"],
                         "targets_per_s": args.big / r["seconds"], "exact_pct": _exact(r["stderr"]),
                         "vs_in_memory": (args.big / r["seconds"]) / per_s["in-memory"] if per_s else None})
        if "resumed" in args.rows:
            out, parts = tmp / "killed.h5", tmp / ".killed.h5.parts"
            size = 500 if args.quick else 20_000
            half = -(-args.big // size) // 2
            first = _tinode("solve", big, "--seed", 0, *chunk, "-o", out,
                            kill_when=lambda: len(list(parts.glob("0*.npz"))) >= half)
            rest = _tinode("solve", big, "--seed", 0, *chunk, "-o", out, "--resume")
            same = (tmp / "big-out.h5").exists() and _same_h5(tmp / "big-out.h5", out)
            rows.append({"row": "resumed", "targets": args.big, "seconds": rest["seconds"], "rss_mb": rest["rss_mb"],
                         "killed_after_s": first["seconds"], "identical": same, "exact_pct": _exact(rest["stderr"])})
        if "single" in args.rows or "ray" in args.rows:
            for name, extra in (("single", []), ("ray", ["--ray", "local", "--actors", "2"])):
                if name not in args.rows:
                    continue
                r = _tinode("solve", small, "--seed", 0, "--threads", 1, *chunk, "-o", tmp / f"{name}.h5", *extra)
                per_s[name] = args.small / r["seconds"]
                rows.append({"row": name, "targets": args.small, "seconds": r["seconds"], "rss_mb": r["rss_mb"],
                             "targets_per_s": per_s[name], "exact_pct": _exact(r["stderr"])})
            if "single" in per_s and "ray" in per_s:
                rows[-1]["vs_single"] = per_s["ray"] / per_s["single"]
                rows[-1]["identical"] = _same_h5(tmp / "single.h5", tmp / "ray.h5")
        if "ray-big" in args.rows:
            r = _tinode("solve", big, "--seed", 0, *chunk, "-o", tmp / "big-ray.h5", "--ray", "local", "--actors", 2)
            rows.append({"row": "ray-big", "targets": args.big, "seconds": r["seconds"], "rss_mb": r["rss_mb"],
                         "targets_per_s": args.big / r["seconds"], "exact_pct": _exact(r["stderr"])})
        if "reach" in args.rows:
            voxel, orient = ("0.2", "8") if args.quick else ("0.05", "64")
            r = _tinode("reach", "panda", "--voxel", voxel, "--orientations", orient, "--seed", 0,
                        "-o", tmp / "map.h5", "--plot", tmp / "map.png")
            check = _recheck(tmp / "map.h5", 100 if args.quick else 1000)
            rows.append({"row": "reach", "seconds": r["seconds"], "rss_mb": r["rss_mb"], "summary": r["stderr"],
                         **check})
    columns = ["row", "targets", ("seconds", "s"), ("rss_mb", "peak RSS MB"), ("targets_per_s", "targets/s"),
               ("exact_pct", "exact %"), ("vs_in_memory", "vs in-memory"), ("vs_single", "vs single"),
               "identical", ("killed_after_s", "killed after s"), ("agree_all_pct", "agree, all %"),
               ("agree_reach_pct", "agree, within reach %")]
    report("jobs", args, rows, columns, title="Big jobs, Panda, one exact solution per target")
    return 0


def _same_h5(a: Path, b: Path) -> bool:
    import h5py
    import numpy as np

    with h5py.File(a) as fa, h5py.File(b) as fb:
        return all(np.array_equal(fa[k][()], fb[k][()]) for k in ("joints", "pos_err_mm", "success"))


def _recheck(path: Path, count: int) -> dict:
    """Re-solve random poses of a map with 10x its start budget and no position shortcut.

    Two samples of ``count``: poses of the whole map (mostly beyond reach, easy
    verdicts) and poses of voxels with some reachable orientation (the hard ones).
    """
    import h5py
    import numpy as np

    from tinode import IKSolver, load_model

    with h5py.File(path) as f:
        g = f["panda_hand"]
        centres, reachable, index = g["centres"][()], g["reachable"][()], g["index"][()]
        quats, budget = f["orientations"][()], int(f.attrs["max_starts"])
    rng = np.random.default_rng(7)
    solver = IKSolver(load_model("panda"))
    out = {}
    for name, voxels in (("all", np.arange(len(centres))), ("reach", np.flatnonzero(index > 0))):
        v, o = rng.choice(voxels, size=count), rng.integers(len(quats), size=count)
        targets = np.concatenate([centres[v], quats[o]], axis=1)
        again = solver.solve(targets, seed=3, max_starts=10 * budget).success[:, 0]
        mapped = reachable[v, o]
        out.update({f"agree_{name}_pct": 100 * float((again == mapped).mean()),
                    f"reachable_{name}": int(mapped.sum()), f"missed_{name}": int((again & ~mapped).sum()),
                    f"false_{name}": int((~again & mapped).sum())})
    return out


if __name__ == "__main__":
    sys.exit(main())
