"""Batched forward kinematics of the Panda: tinode's Taichi kernel against yourdfpy and plain numpy.

Rows: 100, 10k and 100k configurations (100 and 1000 with --quick) for tinode
float32 and float64 (``Robot.fk``), tinode FK + Jacobian (``Robot.fk_jacobian``;
``out=`` marks float64 calls writing into arrays allocated once, as a loop would),
a numpy implementation vectorized over the batch (written here from yourdfpy's
parse of the URDF, independent of the kernel), and yourdfpy's own FK in a Python
loop (``update_cfg`` + ``get_transform``; on large batches a subset is timed and
the time extrapolated linearly, marked in the table). The numpy implementation is
checked against tinode on every batch and the run fails when they disagree.

Taichi compiles a kernel on its first call; that cost is measured apart, in fresh
processes: once with an empty offline cache (cold compile) and once with the cache
the first process filled (what a user sees from the second run on).

    python bench/fk.py [--quick] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import common  # noqa: E402

ROBOT = "panda"
SIZES = (100, 10_000, 100_000)
QUICK_SIZES = (100, 1_000)
# yourdfpy takes ~0.4 ms per configuration: time this many and extrapolate.
YOURDFPY_SUBSET = 1_000
QUICK_YOURDFPY_SUBSET = 100
# numpy and the kernel evaluate the same float64 formulas; anything above
# rounding noise is a bug in one of them.
AGREE_MM = 1e-6
AGREE_DEG = 1e-6
GOAL_100K_MS = 10.0
GOAL_VS_YOURDFPY = 100.0


class NumpyFK:
    """FK of one end effector, vectorized over the batch with numpy, from yourdfpy's parse.

    Every joint on the path from ``base`` to ``ee`` is applied in turn to the
    whole batch: origin rotation and translation, then the joint motion
    (Rodrigues rotation for revolute/continuous, a shift for prismatic).
    Mimic joints are not supported (the Panda has none).
    """

    def __init__(self, urdf_text: str, base: str, ee: str):
        urdf = common.load_yourdfpy(urdf_text)
        by_child = {j.child: j for j in urdf.robot.joints}
        path, link = [], ee
        while link != base:
            joint = by_child[link]
            if joint.mimic is not None:
                raise ValueError(f"joint {joint.name!r} is a mimic joint; NumpyFK does not do those")
            path.append(joint)
            link = joint.parent
        self.steps = []
        for joint in reversed(path):
            origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, dtype=np.float64)
            axis = np.array([1.0, 0.0, 0.0]) if joint.axis is None else np.asarray(joint.axis, float)
            self.steps.append((joint.name, joint.type, origin[:3, :3].copy(), origin[:3, 3].copy(),
                               axis / np.linalg.norm(axis)))
        self.joint_names = [name for name, kind, *_ in self.steps if kind != "fixed"]

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """(N, dof) joint values in ``joint_names`` order -> (N, 7) poses x, y, z, qw, qx, qy, qz."""
        from tinode.pose import matrix_to_quat

        q = np.asarray(q, dtype=np.float64)
        n = q.shape[0]
        R = np.broadcast_to(np.eye(3), (n, 3, 3))
        p = np.zeros((n, 3))
        col = 0
        for _, kind, Ro, po, axis in self.steps:
            p = p + R @ po
            R = R @ Ro
            if kind in ("revolute", "continuous"):
                R = R @ _rodrigues(axis, q[:, col])
                col += 1
            elif kind == "prismatic":
                p = p + (R @ axis) * q[:, col, None]
                col += 1
        return np.concatenate([p, matrix_to_quat(R)], axis=-1)


def _rodrigues(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations by (N,) ``angle`` [rad] about one unit ``axis``."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def _poses_from_transforms(T: np.ndarray) -> np.ndarray:
    from tinode.pose import matrix_to_quat

    return np.concatenate([T[:, :3, 3], matrix_to_quat(T[:, :3, :3])], axis=-1)


def _repeats(n: int) -> int:
    return max(3, min(50, 200_000 // max(n, 1)))


def measure_batches(robot, sizes, subset: int, rng: np.random.Generator):
    """Timing rows and agreement checks for each batch size (see the module docstring)."""
    from tinode.pose import pose_errors

    npfk = NumpyFK(robot.urdf_text, robot.base, robot.ee_links[0])
    cols = [robot.joint_names.index(name) for name in npfk.joint_names]
    urdf = common.load_yourdfpy(robot.urdf_text)
    ee = robot.ee_links[0]
    rows, checks = [], []
    for n in sizes:
        q64 = robot.uniform(n, rng)
        q32 = q64.astype(np.float32)
        reps = _repeats(n)
        reused = (np.empty((n, 1, 7)), np.empty((n, 1, 6, robot.dof)))
        timed = {
            ("tinode", "float32", "fk"): lambda: robot.fk(q32),
            ("tinode", "float64", "fk"): lambda: robot.fk(q64),
            ("tinode", "float32", "fk+jacobian"): lambda: robot.fk_jacobian(q32),
            ("tinode", "float64", "fk+jacobian"): lambda: robot.fk_jacobian(q64),
            ("tinode", "float64", "fk+jacobian out="): lambda: robot.fk_jacobian(q64, out=reused),
            ("numpy", "float64", "fk"): lambda: npfk(q64[:, cols]),
        }
        times = {key: common.time_call(fn, repeats=reps if key[0] == "tinode" else max(3, reps // 5))
                 for key, fn in timed.items()}
        m = min(n, subset)
        start = time.perf_counter()
        T = common.yourdfpy_transforms(urdf, robot.joint_names, q64[:m], ee, robot.base)
        ydf_s = (time.perf_counter() - start) * n / m

        tin64 = robot.fk(q64)[:, 0]
        tin32 = robot.fk(q32)[:, 0]
        ref = npfk(q64[:, cols])
        for a, b, what in ((ref, tin64, "numpy vs tinode float64"),
                           (_poses_from_transforms(T), ref[:m], "yourdfpy vs numpy"),
                           (tin64, tin32, "tinode float32 vs float64")):
            pos, rot = pose_errors(a, b)
            checks.append({"n": int(a.shape[0]), "pair": what, "max_pos_mm": float(pos.max()),
                           "max_rot_deg": float(rot.max())})

        for (impl, dtype, what), t in times.items():
            rows.append(_row(impl, dtype, what, n, t.best, t.median, ydf_s, n, t.repeats))
        rows.append(_row("yourdfpy loop", "float64", "fk", n, ydf_s, ydf_s, ydf_s, m, 1))
    return rows, checks


def _row(impl, dtype, what, n, best, median, yourdfpy_s, timed_n, repeats) -> dict:
    return {"impl": impl, "dtype": dtype, "what": what, "n": n, "best_ms": best * 1e3,
            "median_ms": median * 1e3, "configs_per_s": n / best, "vs_yourdfpy": yourdfpy_s / best,
            "timed_n": timed_n, "extrapolated": timed_n != n, "repeats": repeats}


_PROBE_VARIANTS = (("float32", False), ("float64", False), ("float64", True))


def _probe() -> None:
    """In a fresh process: Taichi init time, then first and second call of each kernel variant."""
    out = {}
    start = time.perf_counter()
    from tinode import load_robot
    from tinode.kernels.runtime import ensure_init

    ensure_init()
    out["import_init_ms"] = (time.perf_counter() - start) * 1e3
    robot = load_robot(ROBOT)
    q = robot.uniform(1000, np.random.default_rng(0))
    for dtype, jac in _PROBE_VARIANTS:
        qd = q.astype(dtype)
        call = (lambda: robot.fk_jacobian(qd)) if jac else (lambda: robot.fk(qd))
        t = common.time_call(call, 5)
        out[f"{dtype}{'+jac' if jac else ''}"] = {"first_ms": t.first * 1e3, "steady_ms": t.best * 1e3}
    print(json.dumps(out))


def measure_first_calls() -> list[dict]:
    """Cold (empty offline cache) and cached first-call times, each in a fresh process."""
    runs = common.cold_and_cached(__file__)
    rows = [{"variant": "import tinode + Taichi init", "cold_ms": runs["cold"]["import_init_ms"],
             "cached_ms": runs["cached"]["import_init_ms"]}]
    for dtype, jac in _PROBE_VARIANTS:
        key = f"{dtype}{'+jac' if jac else ''}"
        cold, cached = runs["cold"][key], runs["cached"][key]
        rows.append({"variant": f"{'fk_jacobian' if jac else 'fk'} {dtype}, first call (1000 configs)",
                     "cold_ms": cold["first_ms"], "cached_ms": cached["first_ms"],
                     "steady_ms": cached["steady_ms"],
                     "compile_ms": cold["first_ms"] - cold["steady_ms"]})
    return rows


def main(argv=None) -> int:
    ap = common.parser(__doc__.splitlines()[0])
    ap.add_argument("--probe", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.probe:
        _probe()
        return 0
    from tinode import load_robot

    robot = load_robot(ROBOT)
    sizes = QUICK_SIZES if args.quick else SIZES
    subset = QUICK_YOURDFPY_SUBSET if args.quick else YOURDFPY_SUBSET
    rows, checks = measure_batches(robot, sizes, subset, np.random.default_rng(2026))
    first_calls = measure_first_calls()
    agreed = all(c["max_pos_mm"] <= AGREE_MM and c["max_rot_deg"] <= AGREE_DEG
                 for c in checks if c["pair"] == "numpy vs tinode float64")
    goals = _goals(rows)
    common.report("fk", args, rows, [
        ("impl", "implementation"), "dtype", "what", ("n", "configs"), ("best_ms", "best ms"),
        ("median_ms", "median ms"), ("configs_per_s", "configs/s"), ("vs_yourdfpy", "x yourdfpy"),
        ("timed_n", "timed on"), ("extrapolated", "extrapolated")],
        title=f"Batched FK, {ROBOT}", first_calls=first_calls, agreement=checks,
        numpy_agrees=agreed, goals=goals)
    print("\n## First call (fresh processes)\n")
    print(common.markdown_table(first_calls, [("variant", "kernel"), ("cold_ms", "cold cache ms"),
                                              ("cached_ms", "offline-cached ms"),
                                              ("steady_ms", "steady ms"),
                                              ("compile_ms", "compile ms (cold - steady)")]))
    print("\n## Agreement (max over the batch)\n")
    print(common.markdown_table(checks, [("pair", "pair"), ("n", "configs"),
                                         ("max_pos_mm", "max pos mm"), ("max_rot_deg", "max rot deg")]))
    common.print_goals(goals)
    if not agreed:
        print(f"error: numpy and tinode disagree by more than {AGREE_MM} mm / {AGREE_DEG} deg",
              file=sys.stderr)
        return 1
    return 0


def _goals(rows) -> list[dict]:
    """The issue's goals for the largest batch, where it is 100k."""
    big = [r for r in rows if r["n"] == 100_000 and r["impl"] == "tinode" and r["what"] == "fk"]
    goals = []
    for r in big:
        goals.append({"goal": f"100k poses, {r['dtype']}, <= {GOAL_100K_MS} ms", "measured": r["best_ms"],
                      "met": r["best_ms"] <= GOAL_100K_MS})
        goals.append({"goal": f"100k poses, {r['dtype']}, >= {GOAL_VS_YOURDFPY}x yourdfpy",
                      "measured": r["vs_yourdfpy"], "met": r["vs_yourdfpy"] >= GOAL_VS_YOURDFPY})
    return goals


if __name__ == "__main__":
    sys.exit(main())
