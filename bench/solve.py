"""Batched Panda IK: tinode against TRAC-IK, Klamp't, pytorch-kinematics and pinocchio, one run.

Every solver gets the same targets (FK of seeded uniform configurations,
``bench.alternatives.make_targets``) and is judged by the same independent
check (``bench.alternatives.Checker``: yourdfpy FK, 0.1 mm, 0.1 deg full angle,
joints within the URDF's limits). Sections:

- ``rows``: one exact solution per target for every solver; tinode also with
  100 per target (100k solutions; the yourdfpy check, ~0.4 ms a solution, runs
  on a seeded random subset whose size is reported, beside tinode's own rate
  over all of them). tinode's rows come per setting (``SETTINGS``: its
  defaults, RK4 with 4 steps; Euler with 2; Euler with 2 and one start per
  wanted solution in the first round).
- ``raw``: tinode without refinement (one raw solution per target) per sampler
  backend and integrator, with the raw error percentiles from the check.
- ``diversity``: mean pairwise joint distance among the exact solutions of a
  target (``tinode.metrics.diversity``): tinode n=100 on every target; tinode
  and each alternative with 10 attempts per target (each alternative from 10
  random starts, the only way they give several) on the first 100 targets.
- ``budget``: exact rate against wall time: tinode with fewer starts and
  iterations per target (per integrator), TRAC-IK with shorter timeouts.
- ``sizes``: one exact solution per target for ``SIZES`` targets (1 to 200k;
  its own seeded targets per size), tinode's defaults in-process with the
  per-phase split (sample, refine, the rest), median milliseconds per call
  (more calls for small jobs: ``SIZE_REPEATS``), beside TRAC-IK and Klamp't
  on the sizes up to ``ALTERNATIVE_SIZES`` (one call per target each).
  Answers are checked by yourdfpy on up to ``CHECK_SUBSET`` of them.

tinode's times exclude the first call of each setting (Taichi compiles or
loads its kernels there); that call's time is reported apart as
``first_call_s`` (and ``compile_s``, its excess over the timed calls). tinode
rows report the median of ``--repeats`` calls with the same seed (the same work
each time; one call where the first took over ``common.LONG_CALL_S``); the
alternatives run once.

    python bench/solve.py [--quick] [--model NAME|FILE] [--targets K] [--per-target N]
                          [--threads T] [--joints NPZ] [--json PATH]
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

REPO = Path(__file__).resolve().parent.parent
TARGETS, QUICK_TARGETS = 1000, 12
PER_TARGET, QUICK_PER_TARGET = 100, 5
CHECK_SUBSET, QUICK_CHECK_SUBSET = 5000, 40
DIVERSITY_TARGETS, QUICK_DIVERSITY_TARGETS = 100, 6
DIVERSITY_ATTEMPTS, QUICK_DIVERSITY_ATTEMPTS = 10, 3
# tinode's refined rows, (integrator, steps, starts per solution in the first round, start flow): the
# solver's defaults (None: the start integrator, midpoint-2; first round sized from the model's
# measured exact rate; starts from the model's start flow where it has one), the same with starts
# from the model's own flow (only for a model with a start flow), RK4-4, and Euler-2 (the n = 1
# default until 2026-12-17) with one start per wanted solution in the first round (failures are redrawn later).
SETTINGS = [(None, None, None, None), (None, None, None, False), ("rk4", 4, None, None), ("euler", 2, 1.0, None)]
# (backend, method, steps) of the raw rows: None is the solver's raw default, the model's integrator
# per factor (`tinode tune`; RK4-8 if it has none; the row marked "default"), then other step counts
# and the refined jobs' starts (midpoint-2, Euler-2).
RAW = [(b, m, s) for b in ("taichi-fused", "taichi-split", "torch")
       for m, s in ((None, None), ("euler", 8), ("euler", 16), ("euler", 32), ("rk4", 4), ("midpoint", 2),
                    ("euler", 2))]
QUICK_RAW = [("auto", None, None), ("auto", "euler", 2)]
# tinode n=1 with a smaller budget: (first-round starts per solution, retry budget, max iterations).
# The default budget (auto, 8, 30) is the n=1 row itself.
TINODE_BUDGETS = [(1.0, 1, 5), (1.0, 1, 10), (1.0, 1, 30), (1.0, 2, 30)]
QUICK_TINODE_BUDGETS = [(1.0, 1, 10)]
TRACIK_TIMEOUTS_MS = (0.5, 1.0, 2.0)
QUICK_TRACIK_TIMEOUTS_MS = (1.0,)
SIZES, QUICK_SIZES = (1, 10, 100, 1000, 200_000), (1, 10)
ALTERNATIVE_SIZES = 1000
# Calls timed per size: small jobs are quick and noisy, the largest one is timed once.
SIZE_REPEATS = {1: 50, 10: 50, 100: 20, 1000: 5}
GOAL_N1_SPEEDUP, GOAL_N1_RATE = 10.0, 0.999
GOAL_N100_S, GOAL_N100_RATE = 2.0, 0.99


def resolve_model(name: str) -> tuple[str, str]:
    """What ``--model NAME`` loads: (name or path, how it was chosen)."""
    from tinode import robots

    if robots.builtin(name) is None:
        return name, "file given with --model"
    return name, f"built-in {name} model"


def describe_model(model, how: str) -> dict:
    """JSON-ready facts of the model a benchmark used: file, size, training so far, raw accuracy."""
    path = Path(model.path)
    stat = path.stat()
    raw = {f"std {r['std']}": {"pos_mm_median": r["pos_mm"]["median"], "rot_deg_median": r["rot_deg"]["median"]}
           for r in model.metrics.get("raw", [])}
    tuned = model.metrics.get("raw_integrator")
    start = model.start_flow
    return {"source": how, "path": str(path), "robot": model.robot.name,
            "validation_integrator": model.metrics.get("integrator"),
            "raw_integrator": tuned and tuned["chosen"],
            "start_flow": start and {"width": start.configs[0].width, "depth": start.configs[0].depth,
                                     "parameters": start.n_parameters()},
            "file_mtime": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(stat.st_mtime)),
            "width": model.flow.configs[0].width, "depth": model.flow.configs[0].depth, "factors": len(model.factors), "activation": model.flow.configs[0].activation,
            "parameters": model.n_parameters, "training_step": model.training.get("step"),
            "training_elapsed_s": model.training.get("elapsed_s"), "raw_validation": raw}


def model_line(info: dict) -> str:
    """One line naming the model: source, size, training time, raw validation error."""
    elapsed = info.get("training_elapsed_s")
    trained = f"{elapsed / 60:.0f} min" if elapsed else "?"
    by = f" ({info['validation_integrator']})" if info.get("validation_integrator") else ""
    err = "".join(f", validation raw median {v['pos_mm_median']:.1f} mm / {v['rot_deg_median']:.1f} deg at latent {k}{by}"
                  for k, v in info["raw_validation"].items())
    tuned, start = info.get("raw_integrator"), info.get("start_flow")  # absent from files before 2026-12-17
    if tuned:
        err += (f"; raw integrator {tuned['integrator']}: {tuned['position_mm']:.1f} mm / {tuned['rotation_deg']:.2f} deg "
                f"at latent std 0.5")
    if start:
        err += f"; start flow {start['width']} x {start['depth']}, {start['parameters']:,} parameters"
    return (f"model: {info['source']} ({info['path']}, written {info['file_mtime']}): width {info['width']} x "
            f"{info['depth']}, {info['parameters']:,} parameters, step {info['training_step']}, "
            f"trained {trained}{err}")


def load(model_arg: str):
    """(IKModel, its description) for ``--model``."""
    from tinode import load_model

    source, how = resolve_model(model_arg)
    model = load_model(source)
    return model, describe_model(model, how)


def set_threads(threads: int | None) -> dict:
    """Put torch on ``threads`` threads; returns the thread counts torch and Taichi use."""
    import torch

    from tinode.kernels import concatsquash as kode
    from tinode.kernels.runtime import ensure_init

    if threads:
        torch.set_num_threads(threads)
    ensure_init()
    return {"torch": torch.get_num_threads(), "taichi_cpu": kode._cpu_threads(),
            "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS")}


class Saved:
    """The joints each row's check looked at, for ``--joints`` (an .npz the tests recheck)."""

    def __init__(self, targets: np.ndarray):
        self.arrays = {"targets": np.asarray(targets)}

    def add(self, row_id: str, target_index: np.ndarray, joints: np.ndarray, exact: np.ndarray) -> None:
        self.arrays[f"{row_id}/target_index"] = np.asarray(target_index, dtype=np.int64)
        self.arrays[f"{row_id}/joints"] = np.asarray(joints, dtype=np.float64)
        self.arrays[f"{row_id}/exact"] = np.asarray(exact, dtype=bool)

    def write(self, path: Path) -> None:
        write_npz(path, self.arrays)


def write_npz(path: Path, arrays: dict) -> None:
    """Write named arrays to a compressed .npz through a temporary file and a rename."""
    from tinode.atomic import atomic_path

    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)


def check_subset(checker, targets, joints, size: int, rng, saved: Saved | None, row_id: str):
    """Check (k, n, dof) answers, all of them or a random ``size`` of them.

    Returns:
        (Verdict over the checked (m, 1) answers, how many were checked, (m,) flat indices).
    """
    k, n, dof = joints.shape
    flat = joints.reshape(k * n, dof)
    idx = np.arange(k * n) if size >= k * n else np.sort(rng.choice(k * n, size, replace=False))
    t_idx = idx // n
    verdict = checker.check(targets[t_idx], flat[idx][:, None, :])
    if saved is not None:
        saved.add(row_id, t_idx, flat[idx], verdict.exact[:, 0])
    return verdict, len(idx), idx


def tinode_row(solver, row_id: str, setting: str, targets, n: int, checker, check_size: int, rng,
               repeats: int, saved: Saved | None, **solve_kw) -> tuple[dict, object]:
    """Time ``solver.solve`` and check its answers; returns (row, Solutions)."""
    from tinode.integration import name as integrator_name

    t = common.time_call(lambda: solver.solve(targets, n=n, **solve_kw), repeats)
    res, first, wall, times = t.result, t.first, t.median, t.times
    verdict, checked, _ = check_subset(checker, targets, res.joints, check_size, rng, saved, row_id)
    k = len(targets)
    rate = verdict.exact_rate
    row = {"id": row_id, "solver": "tinode", "setting": setting, "integrator": integrator_name(solver.integrator(solve_kw.get("refine", True))),
           "targets": k, "per_target": n,
           "solutions": k * n, "wall_s": wall, "times_s": times, "first_call_s": first,
           "compile_s": max(first - wall, 0.0), "solutions_per_s": k * n / wall,
           "exact_rate": rate, "checked": checked, "own_rate": res.exact_rate,
           "exact_per_s": rate * k * n / wall, "targets_solved": res.targets_solved,
           "starts_per_target": float(res.starts.mean()),
           "phase_s": {key: float(v) for key, v in res.timings.items()}}
    return row, res


def alternative_row(adapter, row_id: str, setting: str, targets, n: int, seed: int, checker,
                    saved: Saved | None) -> tuple[dict, object]:
    """Run one alternative via ``bench.alternatives.evaluate``; returns (row, Verdict)."""
    base, sols, verdict = alt.evaluate(adapter, targets, n, seed, checker)
    k = len(targets)
    if saved is not None:
        saved.add(row_id, np.repeat(np.arange(k), n), sols.joints.reshape(k * n, -1), verdict.exact.ravel())
    row = {"id": row_id, "solver": adapter.name, "version": adapter.version, "setting": setting,
           "targets": k, "per_target": n, "solutions": k * n, "wall_s": sols.wall_s,
           "solutions_per_s": k * n / sols.wall_s, "exact_rate": verdict.exact_rate, "checked": k * n,
           "own_rate": base["claimed_rate"], "exact_per_s": base["exact_per_s"],
           "targets_solved": base["targets_solved"], "options": base["options"]}
    return row, (sols, verdict)


def _setting(options: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in options.items())


def measure(model, targets, args, saved: Saved | None) -> dict:
    """Every section of the benchmark (see the module docstring)."""
    from tinode.integration import name as integrator_name
    from tinode.metrics import diversity, error_summary
    from tinode.solver import IKSolver

    robot = model.robot
    checker = alt.Checker(robot)
    rng = np.random.default_rng(args.seed + 100)
    k, n_many = len(targets), args.per_target
    quick = args.quick
    reps = args.repeats
    kw = {"latent_std": args.latent_std, "seed": args.seed}
    rows, raw_rows, div_rows, budget_rows, skipped = [], [], [], [], []

    def setting_name(method, steps, start_flow):
        return ("default" if method is None else f"{method}-{steps}") + (", model-flow starts" if start_flow is False
                                                                          else "")

    settings = [c for c in SETTINGS if c[3] is None or model.start_flow is not None]
    solvers = {setting_name(m, n, f): IKSolver(model, steps=n, method=m, start_flow=f) for m, n, _, f in settings}
    for method, steps, spp, start_flow in settings:
        name = setting_name(method, steps, start_flow)
        label = name + (f", starts/solution {spp}" if spp else "")
        tag = f"{name.replace('-', '').replace(', ', '-').replace(' ', '')}-spp{spp or 'auto'}"
        row1, _ = tinode_row(solvers[name], f"tinode-n1-{tag}", f"n=1, refined, {label}", targets, 1, checker,
                             k, rng, reps, saved, starts_per_solution=spp, **kw)
        row_many, res_many = tinode_row(solvers[name], f"tinode-n{n_many}-{tag}", f"n={n_many}, refined, {label}",
                                        targets, n_many, checker, args.check_subset, rng, reps, saved,
                                        starts_per_solution=spp, **kw)
        row_many["diversity"] = diversity(res_many.joints, res_many.success)
        rows += [row1, row_many]
        budget_rows.append(row1)
        div_rows.append({"solver": "tinode", "setting": label, "targets": k, "attempts": n_many,
                         "mask": "exact (tinode's own check)", "diversity": row_many["diversity"],
                         "exact_rate": row_many["own_rate"]})

    adapters = []
    for cls in alt.ADAPTERS:
        reason = alt.unavailable_reason(cls)
        if reason or args.no_alternatives:
            skipped.append({"solver": cls.name, "reason": reason or "--no-alternatives"})
            continue
        adapter = cls(robot)
        adapters.append(adapter)
        row, _ = alternative_row(adapter, f"{adapter.name}-n1", _setting(adapter.options()), targets, 1,
                                 args.seed + 1, checker, saved)
        rows.append(row)

    for backend, method, steps in (QUICK_RAW if quick else RAW):
        raw_solver = IKSolver(model, backend=backend, steps=steps, method=method)
        default = method is None
        method, steps = raw_solver.integrator(refine=False)
        t = common.time_call(lambda: raw_solver.solve(targets, n=1, refine=False, **kw), reps)
        res, first, wall = t.result, t.first, t.median
        row_id = f"raw-{backend}-{integrator_name((method, steps)).replace('-', '')}"
        verdict, checked, _ = check_subset(checker, targets, res.joints, k, rng, saved, row_id)
        pos, rot = error_summary(verdict.pos_mm), error_summary(verdict.rot_deg)
        raw_rows.append({"id": row_id, "backend": backend, "used": raw_solver.sampler.choose(k),
                         "method": method, "steps": steps, "default": default, "latent_std": args.latent_std,
                         "solutions": k,
                         "wall_ms": wall * 1e3, "first_call_ms": first * 1e3, "solutions_per_s": k / wall,
                         "sample_ms": res.timings["sample"] * 1e3,
                         "pos_mm_median": pos["median"], "rot_deg_median": rot["median"],
                         "pos_mm_p90": pos["p90"], "rot_deg_p90": rot["p90"],
                         "exact_rate": verdict.exact_rate, "checked": checked, "pos_mm": pos, "rot_deg": rot})

    kd = min(k, DIVERSITY_TARGETS if not quick else QUICK_DIVERSITY_TARGETS)
    nd = DIVERSITY_ATTEMPTS if not quick else QUICK_DIVERSITY_ATTEMPTS
    sub = targets[:kd]
    for name, solver in solvers.items():
        res = solver.solve(sub, n=nd, **kw)
        row_id = f"diversity-tinode-{name}-n{nd}"
        verdict, _, _ = check_subset(checker, sub, res.joints, kd * nd, rng, saved, row_id)
        exact = verdict.exact[:, 0].reshape(kd, nd)
        div_rows.append({"id": row_id, "solver": "tinode", "setting": name, "targets": kd, "attempts": nd,
                         "mask": "exact (checked)", "diversity": diversity(res.joints, exact),
                         "exact_rate": verdict.exact_rate})
    for adapter in adapters:
        row, (sols, verdict) = alternative_row(adapter, f"diversity-{adapter.name}-n{nd}", "random restarts",
                                               sub, nd, args.seed + 2, checker, saved)
        div_rows.append({"id": row["id"], "solver": adapter.name, "setting": "random restarts", "targets": kd,
                         "attempts": nd, "mask": "exact (checked)",
                         "diversity": diversity(sols.joints, verdict.exact), "exact_rate": verdict.exact_rate,
                         "wall_s": sols.wall_s})

    for name, solver in solvers.items():
        for spp, budget, iters in (QUICK_TINODE_BUDGETS if quick else TINODE_BUDGETS):
            setting = f"{name}, starts/solution {spp}, max starts {budget}, max iters {iters}"
            row, _ = tinode_row(solver, f"budget-tinode-{name}-{spp}-{budget}-{iters}", setting, targets, 1,
                                checker, k, rng, reps, saved, starts_per_solution=spp, max_starts=budget,
                                max_iters=iters, **kw)
            budget_rows.append(row)
    if any(a.name == "trac-ik" for a in adapters):
        for ms in (QUICK_TRACIK_TIMEOUTS_MS if quick else TRACIK_TIMEOUTS_MS):
            adapter = alt.TracIK(robot, timeout_s=ms / 1e3)
            row, _ = alternative_row(adapter, f"budget-trac-ik-{ms}ms", _setting(adapter.options()), targets,
                                     1, args.seed + 1, checker, saved)
            budget_rows.append(row)
        budget_rows += [r for r in rows if r["solver"] == "trac-ik"]
    size_rows = sizes(model, checker, adapters, args, rng)
    return {"rows": rows, "raw": raw_rows, "diversity": div_rows, "budget": budget_rows, "sizes": size_rows,
            "skipped": skipped}


def sizes(model, checker, adapters, args, rng) -> list[dict]:
    """The ``sizes`` section: tinode's defaults at each job size, the alternatives beside it where affordable."""
    from tinode.solver import IKSolver

    # The defaults, and beside them, for a model with a start flow, starts from the model's own flow.
    solvers = {"tinode": IKSolver(model)}
    if model.start_flow is not None:
        solvers["tinode, model-flow starts"] = IKSolver(model, start_flow=False)
    rows = []
    for size in (QUICK_SIZES if args.quick else SIZES):
        targets, _ = alt.make_targets(model.robot, size, args.seed + 1000 + size)
        repeats = 1 if args.quick else SIZE_REPEATS.get(size, 1)
        for label, solver in solvers.items():
            t = common.time_call(lambda: solver.solve(targets, n=1, seed=args.seed), repeats)
            verdict, checked, _ = check_subset(checker, targets, t.result.joints, min(size, args.check_subset), rng,
                                               None, f"size-{size}")
            phases = t.result.timings
            rows.append({"solver": label, "targets": size, "calls": t.repeats, "median_ms": 1e3 * t.median,
                         "best_ms": 1e3 * t.best, "us_per_target": 1e6 * t.median / size,
                         "sample_ms": 1e3 * phases["sample"], "refine_ms": 1e3 * phases["refine"],
                         "other_ms": 1e3 * (phases["total"] - phases["sample"] - phases["refine"]),
                         "exact_rate": verdict.exact_rate, "checked": checked})
        for adapter in adapters:
            if adapter.name not in ("trac-ik", "klampt") or size > ALTERNATIVE_SIZES:
                continue
            row, _ = alternative_row(adapter, f"size-{adapter.name}-{size}", "", targets, 1, args.seed + 1,
                                     checker, None)
            rows.append({"solver": adapter.name, "targets": size, "calls": 1, "median_ms": 1e3 * row["wall_s"],
                         "best_ms": None, "us_per_target": 1e6 * row["wall_s"] / size, "exact_rate": row["exact_rate"],
                         "checked": size})
    return rows


def goals(rows: list[dict], n_many: int) -> list[dict]:
    """The goals of issues 4 and 7, for every tinode integrator row of this run."""
    alts = [r for r in rows if r["solver"] != "tinode"]
    trac = next((r for r in alts if r["solver"] == "trac-ik"), None)
    fastest = max(alts, key=lambda r: r["exact_per_s"] or 0) if alts else None
    out = []
    for r in rows:
        if r["solver"] != "tinode":
            continue
        tag = r["setting"]
        if r["per_target"] == 1:
            if trac and trac["exact_per_s"]:
                ratio = r["exact_per_s"] / trac["exact_per_s"]
                out.append({"goal": f"{tag}: >= {GOAL_N1_SPEEDUP:g}x TRAC-IK's exact solutions/s",
                            "measured": ratio, "met": ratio >= GOAL_N1_SPEEDUP})
            if fastest and fastest["exact_per_s"]:
                ratio = r["exact_per_s"] / fastest["exact_per_s"]
                out.append({"goal": f"{tag}: >= {GOAL_N1_SPEEDUP:g}x the fastest alternative's exact solutions/s "
                                    f"({fastest['solver']}) at an equal or higher exact rate",
                            "measured": ratio,
                            "met": ratio >= GOAL_N1_SPEEDUP and r["exact_rate"] >= fastest["exact_rate"]})
            out.append({"goal": f"{tag}: >= {100 * GOAL_N1_RATE:g} % exact", "measured": r["exact_rate"],
                        "met": r["exact_rate"] >= GOAL_N1_RATE})
        elif r["per_target"] == n_many:
            out.append({"goal": f"{tag}: under {GOAL_N100_S:g} s", "measured": r["wall_s"],
                        "met": r["wall_s"] < GOAL_N100_S})
            out.append({"goal": f"{tag}: >= {100 * GOAL_N100_RATE:g} % exact (checked subset)",
                        "measured": r["exact_rate"], "met": r["exact_rate"] >= GOAL_N100_RATE})
    return out


MAIN_COLUMNS = ["solver", "setting", "targets", ("per_target", "per target"), ("wall_s", "wall s"),
                ("first_call_s", "first call s"), ("solutions_per_s", "solutions/s"),
                ("exact_rate", "exact (checked)"), ("checked", "checked on"), ("own_rate", "exact (own claim)"),
                ("exact_per_s", "exact/s"), ("targets_solved", "targets all exact"), ("diversity", "diversity rad")]
RAW_COLUMNS = ["backend", "used", "method", "steps", ("latent_std", "latent std"), ("wall_ms", "ms"),
               ("first_call_ms", "first call ms"), ("solutions_per_s", "solutions/s"),
               ("pos_mm_median", "median mm"), ("rot_deg_median", "median deg"), ("pos_mm_p90", "p90 mm"),
               ("rot_deg_p90", "p90 deg"), ("exact_rate", "exact")]
DIVERSITY_COLUMNS = ["solver", "setting", "targets", "attempts", "mask", ("exact_rate", "exact rate"),
                     ("diversity", "mean pairwise distance rad")]
SIZE_COLUMNS = ["solver", "targets", "calls", ("median_ms", "median ms"), ("best_ms", "best ms"),
                ("us_per_target", "us / target"), ("sample_ms", "sample ms"), ("refine_ms", "refine ms"),
                ("other_ms", "other ms"), ("exact_rate", "exact (checked)"), ("checked", "checked on")]
BUDGET_COLUMNS = ["solver", "setting", ("wall_s", "wall s"), ("exact_rate", "exact (checked)"),
                  ("starts_per_target", "starts/target"), ("exact_per_s", "exact/s")]


def main(argv=None) -> int:
    ap = common.parser(__doc__.splitlines()[0])
    ap.add_argument("--model", default="panda",
                    help="built-in model name or .tinode file (default: the built-in panda model)")
    ap.add_argument("--targets", type=int, default=None, help=f"targets (default {TARGETS}, {QUICK_TARGETS} "
                                                                "with --quick)")
    ap.add_argument("--per-target", type=int, default=None,
                    help=f"solutions per target of the many-solutions row (default {PER_TARGET})")
    ap.add_argument("--check-subset", type=int, default=None,
                    help=f"answers of the many-solutions row checked by yourdfpy (default {CHECK_SUBSET})")
    ap.add_argument("--latent-std", type=float, default=1.0, help="tinode's latent std (default 1.0)")
    ap.add_argument("--repeats", type=int, default=None, help="timed calls per tinode row (default 3, 1 quick)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (default 0: torch's own, one per core)")
    ap.add_argument("--seed", type=int, default=7, help="target seed; latents and starts derive from it")
    ap.add_argument("--joints", type=Path, default=None,
                    help="write the checked joints to this .npz (default beside the JSON with --quick)")
    ap.add_argument("--no-alternatives", action="store_true", help="tinode rows only")
    args = ap.parse_args(argv)
    q = args.quick
    args.targets = args.targets or (QUICK_TARGETS if q else TARGETS)
    args.per_target = args.per_target or (QUICK_PER_TARGET if q else PER_TARGET)
    args.check_subset = args.check_subset or (QUICK_CHECK_SUBSET if q else CHECK_SUBSET)
    args.repeats = args.repeats if args.repeats is not None else (1 if q else 3)
    threads = set_threads(args.threads)

    model, info = load(args.model)
    if model.robot.n_ee != 1:
        print(f"error: bench/solve.py compares single-arm solvers; {model.robot.name} has "
              f"{model.robot.n_ee} end effectors", file=sys.stderr)
        return 1
    targets, _ = alt.make_targets(model.robot, args.targets, args.seed)
    json_path = args.json or common.default_json_path("solve", q)
    joints_path = args.joints or (json_path.with_suffix(".npz") if q else None)
    saved = Saved(targets) if joints_path else None
    load_start = os.getloadavg()[0]
    result = measure(model, targets, args, saved)
    if saved is not None:
        saved.write(joints_path)
    met = goals(result["rows"], args.per_target)
    common.report("solve", args, result["rows"], MAIN_COLUMNS,
                  title=f"IK on {args.targets} {model.robot.name} targets, every answer judged by yourdfpy",
                  model=info, robot=model.robot.name, seed=args.seed, latent_std=args.latent_std,
                  thresholds={"pos_mm": alt.POS_MM, "rot_deg": alt.ROT_DEG, "limit_tol": alt.LIMIT_TOL},
                  raw=result["raw"], diversity=result["diversity"], budget=result["budget"], sizes=result["sizes"],
                  skipped=result["skipped"], goals=met, threads=threads, load_avg_start=load_start,
                  load_avg_end=os.getloadavg()[0], joints_file=str(joints_path) if joints_path else None)
    print(model_line(info))
    print(f"\n## tinode raw (no refinement), {args.targets} solutions\n")
    print(common.markdown_table(result["raw"], RAW_COLUMNS))
    print("\n## Diversity of the exact solutions per target\n")
    print(common.markdown_table(result["diversity"], DIVERSITY_COLUMNS))
    print("\n## Exact rate against time budget (one solution per target)\n")
    print(common.markdown_table(result["budget"], BUDGET_COLUMNS))
    print("\n## Job sizes, one exact solution per target (tinode's defaults; phases of the last call)\n")
    print(common.markdown_table(result["sizes"], SIZE_COLUMNS))
    print(f"\nthreads {threads}; load average {load_start:.2f} at the start, {os.getloadavg()[0]:.2f} at the end")
    for s in result["skipped"]:
        print(f"skipped {s['solver']}: {s['reason']}")
    common.print_goals(met)
    return 0


if __name__ == "__main__":
    sys.exit(main())
