"""Benchmark of the refinement kernel (kernels/refine.py) against a plain batched torch LM.

    python bench/refine.py            # full run (about 6 minutes on the shared 2-core CPU)
    python bench/refine.py --quick    # seconds: N = 1000 and 200, one round

Prints markdown tables and writes JSON (machine, CPU, versions, date, command):

- speed: microseconds per start per iteration, Taichi kernel vs the torch
  float64 reference (bench/refine_reference.py) as the straightforward
  alternative, Panda and TOCABI, N = 1k, 10k, 100k, on one thread each (CPU
  time) and on all cores each (wall time). Every start runs exactly K
  iterations (negative tolerances), and the per-iteration figure is
  (t(K) - t(0)) / (N K): it leaves out the start-up FK and the launch. Plus
  the time per start to the default tolerances from the same near starts;
- convergence: the share of starts within tolerance after k iterations, from
  starts near a solution (normal joint noise of 3 and 15 degrees) and from
  uniform random starts;
- choices: the same per variant of the rotation weight and damping schedule,
  and the kernel's speed for several worker counts;
- first call: the kernel's first call (100 starts) in a fresh process, with an
  empty Taichi offline cache and with the cache filled, per robot.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(REPO))

from bench import common  # noqa: E402
from bench import refine_reference as ref  # noqa: E402
from tinode.kernels import refine as kr  # noqa: E402
from tinode.robot import load_robot  # noqa: E402

NEAR_DEG = 3.0
START_KINDS = (NEAR_DEG, 15.0, None)  # degrees of joint noise around a solution; None: uniform
TOL_POS, TOL_ROT = 1e-4, math.radians(0.1)
CHECKPOINTS = (1, 2, 3, 5, 10, 20, 30, 50)
# Deltas from the defaults of kernels.refine.refine (rot_weight 0.3, lam0 1e-4,
# lam_down 3, lam_up 4, lam_cost 0.1).
VARIANTS = {
    "default": {},
    "prototype: w_rot 1, lam0 1e-2, lam_cost 0": {"rot_weight": 1.0, "lam0": 1e-2, "lam_cost": 0.0},
    "prototype, fixed lam 1e-2": {"rot_weight": 1.0, "lam0": 1e-2, "lam_cost": 0.0,
                                  "lam_down": 1.0, "lam_up": 1.0},
    "lam_cost 0": {"lam_cost": 0.0},
    "lam_cost 0, lam0 1e-2": {"lam_cost": 0.0, "lam0": 1e-2},
    "lam_cost 0.03": {"lam_cost": 0.03},
    "lam_cost 0.3": {"lam_cost": 0.3},
    "lam_cost 1": {"lam_cost": 1.0},
    "lam0 1e-2": {"lam0": 1e-2},
    "w_rot 1": {"rot_weight": 1.0},
    "w_rot 0.1": {"rot_weight": 0.1},
    "w_rot = tol ratio 0.057": {"rot_weight": TOL_POS / TOL_ROT},
    "/10 x4": {"lam_down": 10.0},
    "/3 x10": {"lam_up": 10.0},
    "/2 x2": {"lam_down": 2.0, "lam_up": 2.0},
    "no adaptation (/1 x1)": {"lam_down": 1.0, "lam_up": 1.0},
}
QUICK_VARIANTS = ["default", "prototype: w_rot 1, lam0 1e-2, lam_cost 0", "lam_cost 0"]


def interleaved_best(fns: dict, rounds: int, clock=time.perf_counter) -> dict:
    """Best time of each function over ``rounds`` rounds, the functions taking turns.

    Taking turns and keeping the best spreads the load of a shared machine
    over all candidates instead of charging it to whichever ran at the time.
    """
    best = {k: math.inf for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            t0 = clock()
            fn()
            best[k] = min(best[k], clock() - t0)
    return best


def speed(robots, sizes, iters: int, rounds: int, rng) -> list[dict]:
    """Per-iteration and end-to-end cost, on one thread each and on all cores each.

    One thread is timed in process CPU time, which a shared machine's other
    load does not inflate; all cores in wall time.
    """
    import torch
    rows = []
    all_threads = torch.get_num_threads()
    for robot in robots:
        for n in sizes:
            _, targets, q0 = ref.problems(robot, n, rng, NEAR_DEG)
            for threads in sorted({1, all_threads}):
                torch.set_num_threads(threads)
                # One worker runs every sample on one thread.
                impls = {"taichi": partial(kr.refine, workers=1 if threads == 1 else None),
                         "torch": ref.refine}
                row = {"robot": robot.name, "N": n, "threads": threads, "K": iters,
                       "clock": "cpu" if threads == 1 else "wall"}
                fns = {}
                for impl, fn in impls.items():
                    def run(k, fn=fn, **kw):
                        return fn(robot.chain, q0, targets, robot.lower, robot.upper,
                                  max_iters=k, **kw)
                    run(1, tol_pos=-1.0, tol_rot=-1.0)  # compile, warm up
                    res = run(100)
                    row[f"{impl}_mean_iters"] = float(res.iters.mean())
                    row[f"{impl}_conv_rate"] = float(res.converged.mean())
                    fns[(impl, 0)] = partial(run, 0, tol_pos=-1.0, tol_rot=-1.0)
                    fns[(impl, iters)] = partial(run, iters, tol_pos=-1.0, tol_rot=-1.0)
                    fns[(impl, "conv")] = partial(run, 100)
                best = interleaved_best(fns, rounds if n < 100_000 else max(1, rounds // 2),
                                        time.process_time if threads == 1 else time.perf_counter)
                for impl in impls:
                    per_iter = (best[(impl, iters)] - best[(impl, 0)]) / (n * iters)
                    row[f"{impl}_us_per_iter"] = 1e6 * per_iter
                    row[f"{impl}_conv_us_per_start"] = 1e6 * best[(impl, "conv")] / n
                row["speedup_per_iter"] = row["torch_us_per_iter"] / row["taichi_us_per_iter"]
                rows.append(row)
                print(f"  speed {row}", file=sys.stderr)
    torch.set_num_threads(all_threads)
    return rows


def convergence(robot, n: int, noise_deg, rng, max_iters: int = max(CHECKPOINTS), **kw) -> dict:
    """Share converged after each checkpoint, median iterations of the converged ones."""
    _, targets, q0 = ref.problems(robot, n, rng, noise_deg)
    res = kr.refine(robot.chain, q0, targets, robot.lower, robot.upper, max_iters=max_iters, **kw)
    assert np.all(robot.within_limits(res.q))
    out = {f"<={k}": float(np.mean(res.converged & (res.iters <= k))) for k in CHECKPOINTS}
    out["median_iters"] = float(np.median(res.iters[res.converged])) if res.converged.any() else None
    return out


def start_label(noise_deg) -> str:
    return "uniform" if noise_deg is None else f"near {noise_deg:g} deg"


def convergence_table(robots, n, rng) -> list[dict]:
    rows = []
    for robot in robots:
        for noise in START_KINDS:
            rows.append({"robot": robot.name, "starts": start_label(noise), "N": n,
                         **convergence(robot, n, noise, rng)})
    return rows


def choices_table(robots, n, variants, rng) -> list[dict]:
    rows = []
    base = int(rng.integers(2**31))
    for r, robot in enumerate(robots):
        for s, noise in enumerate(START_KINDS):
            for name in variants:
                kw = VARIANTS[name]
                # The same problems for every variant of a robot and start kind.
                sub = np.random.default_rng([base, r, s])
                rows.append({"robot": robot.name, "starts": start_label(noise), "variant": name,
                             **convergence(robot, n, noise, sub, **kw)})
    return rows


def workers_table(robot, n, repeats, rng) -> list[dict]:
    _, targets, q0 = ref.problems(robot, n, rng, NEAR_DEG)
    fns = {}
    for workers in (64, 512, kr.CPU_WORKERS, 16384, n):
        fns[workers] = partial(kr.refine, robot.chain, q0, targets, robot.lower, robot.upper,
                               tol_pos=-1.0, tol_rot=-1.0, max_iters=10, workers=workers)
        fns[workers]()
    best = interleaved_best(fns, repeats)
    return [{"robot": robot.name, "N": n, "workers": w, "us_per_start_10_iters": 1e6 * t / n}
            for w, t in best.items()]


FIRST_CALL_ROBOTS = ("panda", "tocabi")


def _probe() -> None:
    """In a fresh process: each robot's first refine call on 100 near starts, then its steady time."""
    rng = np.random.default_rng(0)
    out = {}
    for name in FIRST_CALL_ROBOTS:
        robot = load_robot(name)
        _, targets, q0 = ref.problems(robot, 100, rng, NEAR_DEG)
        t = common.time_call(lambda: kr.refine(robot.chain, q0, targets, robot.lower, robot.upper), 3)
        out[name] = {"first_ms": t.first * 1e3, "steady_ms": t.best * 1e3}
    print(json.dumps(out))


def first_calls() -> list[dict]:
    """Cold and offline-cached first-call times per robot (fresh processes)."""
    runs = common.cold_and_cached(__file__)
    return [{"robot": name, "cold_ms": runs["cold"][name]["first_ms"],
             "cached_ms": runs["cached"][name]["first_ms"], "steady_ms": runs["cached"][name]["steady_ms"]}
            for name in FIRST_CALL_ROBOTS]


def main(argv=None) -> dict:
    ap = common.parser(__doc__.splitlines()[0])
    ap.add_argument("--skip", nargs="*", default=[], choices=["speed", "convergence", "choices", "first"],
                    help="sections to leave out")
    ap.add_argument("--probe", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.probe:
        _probe()
        return {}
    record = {"benchmark": "refine", "quick": bool(args.quick), **common.run_info(),
              "settings": {"near_start_deg": NEAR_DEG, "tol_pos_m": TOL_POS, "tol_rot_rad": TOL_ROT}}
    robots = [load_robot("panda"), load_robot("tocabi")]
    rng = np.random.default_rng(2026)
    sizes = [1000] if args.quick else [1000, 10_000, 100_000]
    # Best of 3 even when quick: one round lets a single stall make t(K) - t(0) negative.
    rounds = 3 if args.quick else 5
    n_conv = 200 if args.quick else 1000
    variants = QUICK_VARIANTS if args.quick else list(VARIANTS)
    sections = record["section_wall_s"] = {}
    out = []
    if "speed" not in args.skip:
        t0 = time.perf_counter()
        record["speed"] = speed(robots, sizes, 10, rounds, rng)
        out += ["## Speed: us per start per iteration (near starts, K = 10 iterations each) "
                "and us per start to 0.1 mm / 0.1 deg\n",
                common.markdown_table(record["speed"], [
                    "robot", "N", "threads", "clock", ("taichi_us_per_iter", "taichi us/iter"),
                    ("torch_us_per_iter", "torch us/iter"), ("speedup_per_iter", "speed-up"),
                    ("taichi_conv_us_per_start", "taichi us/start to tol"),
                    ("torch_conv_us_per_start", "torch us/start to tol"),
                    ("taichi_mean_iters", "mean iters"), ("taichi_conv_rate", "converged")])]
        sections["speed"] = time.perf_counter() - t0
    if "convergence" not in args.skip:
        t0 = time.perf_counter()
        record["convergence"] = convergence_table(robots, n_conv, rng)
        out += ["\n## Converged share after k iterations (0.1 mm / 0.1 deg)\n",
                common.markdown_table(record["convergence"], ["robot", "starts", "N"]
                                      + [f"<={k}" for k in CHECKPOINTS] + ["median_iters"])]
        sections["convergence"] = time.perf_counter() - t0
    if "choices" not in args.skip:
        t0 = time.perf_counter()
        record["choices"] = choices_table(robots, n_conv, variants, rng)
        record["workers"] = workers_table(robots[0], sizes[-1], rounds, rng)
        out += ["\n## Choices: converged share after k iterations per variant\n",
                common.markdown_table(record["choices"], ["robot", "starts", "variant", "<=2", "<=3",
                                                          "<=5", "<=10", "<=30", "<=50",
                                                          "median_iters"]),
                "\n## Choices: CPU workers (Panda, near starts, 10 iterations, wall time)\n",
                common.markdown_table(record["workers"], ["robot", "N", "workers",
                                                          "us_per_start_10_iters"])]
        sections["choices"] = time.perf_counter() - t0
    if "first" not in args.skip:
        t0 = time.perf_counter()
        record["first_calls"] = first_calls()
        out += ["\n## First call (fresh processes, 100 starts; the robot's first call compiles the kernel)\n",
                common.markdown_table(record["first_calls"], [
                    "robot", ("cold_ms", "cold cache ms"), ("cached_ms", "offline-cached ms"),
                    ("steady_ms", "steady ms")])]
        sections["first"] = time.perf_counter() - t0
    record["load_avg_end"] = round(os.getloadavg()[0], 2)
    path = args.json or common.default_json_path("refine", args.quick)
    path.parent.mkdir(parents=True, exist_ok=True)
    common.write_json(path, record)
    m = record["machine"]
    print("\n".join(out))
    print(f"\n{m['cpu']}, {m['cores']} cores, {m['os']}, Taichi {m['taichi']} on {m['taichi_arch']}, "
          f"torch {m['torch']}, load {m['load_avg']} at start and {record['load_avg_end']} at the end; "
          f"{record['date']}\n`{record['command']}`\nJSON: {path}")
    return record


if __name__ == "__main__":
    main()
