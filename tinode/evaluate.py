"""The NODE IK evaluation protocol: raw accuracy, refinement, diversity and speed of a model.

Targets are FK of seeded uniform configurations; each gets ``samples`` raw
solutions (the paper's protocol is 1000 targets x 250 samples). Rotation errors
are the full geodesic angle; the half angle NODE IK's own scripts print is
reported beside it, labelled.
"""

from __future__ import annotations

import platform
import time
from datetime import datetime, timezone

import numpy as np

from .config import DEFAULTS
from .errors import TinodeError
from .integration import name
from .kernels.runtime import arch
from .metrics import diversity, error_summary, rate_by_bins
from .pose import pose_errors
from .solver import IKSolver

# Bins of a start's raw position error [mm] for the exact rate by start quality.
START_ERROR_BINS_MM = (0.0, 10.0, 50.0, 100.0, 200.0)
# Starts per target drawn from a start flow to measure its own per-start exact rate.
START_FLOW_SAMPLES = 25

# Reports written before the refinement's start configurations were called starts (the shipped models' metrics,
# bench/results/eval-*.json) name them seeds: these keys of report["refined"], and "seeds" for the count in each.
_OLD_REFINED_KEYS = {"cnf_seeds": "flow_starts", "uniform_seeds": "uniform_starts"}


def normalized(report: dict) -> dict:
    """An evaluation report in today's keys, whenever it was written (a copy; ``report`` is left as it is).

    Every reader of a stored report (``tinode info``, :func:`markdown`, bench/report.py's bench/results/eval-*.json)
    goes through this, so model files and JSON written by an older `tinode eval` read the same as new ones.
    """
    refined = {_OLD_REFINED_KEYS.get(key, key): ({("starts" if k == "seeds" else k): v for k, v in value.items()}
                                                 if isinstance(value, dict) else value)
               for key, value in report.get("refined", {}).items()}
    return {**report, "refined": refined} if "refined" in report else dict(report)


def _plain(value):
    """An integrator's method or steps as JSON: one value, or a list of one per factor."""
    return value if isinstance(value, (str, int)) else list(value)


def _refined(solver, starts, targets, tol_pos_mm, tol_rot_deg, max_iters) -> dict:
    """Refine every start toward its target; exact rates overall and within 10 iterations, and how
    many of the starts left inexact end with a joint held on its limit."""
    t0 = time.perf_counter()
    res = solver.refine(starts, targets, DEFAULTS.replace(tol_pos_mm=tol_pos_mm, tol_rot_deg=tol_rot_deg,
                                                          max_iters=max_iters))
    elapsed = time.perf_counter() - t0
    ok, robot = res.ok, solver.robot
    on_limit = ((res.q <= robot.lower + 1e-9) | (res.q >= robot.upper - 1e-9)).any(axis=1)
    return {"exact_rate": float(ok.mean()), "exact_within_10_iters": float((ok & (res.iters <= 10)).mean()),
            "mean_iterations": float(res.iters.mean()),
            "median_iterations_exact": float(np.median(res.iters[ok])) if ok.any() else float("nan"),
            "inexact_on_a_limit": float(on_limit[~ok].mean()) if not ok.all() else None,
            "seconds": elapsed, "starts": int(len(ok)), "_q": res.q, "_ok": ok}


def evaluate(model, targets: int = 1000, samples: int = 250, latent_std: float = 0.5, steps: int | None = None,
             method: str | None = None, seed: int = 0, backend: str = "auto", matmul: str = "auto",
             tol_pos_mm: float = DEFAULTS.tol_pos_mm, tol_rot_deg: float = DEFAULTS.tol_rot_deg,
             max_iters: int = DEFAULTS.max_iters, progress=None,
             device: str | None = None, collision: str | None = "none", scene=None, geometry=None) -> dict:
    """Measure a model on ``targets`` x ``samples`` raw solutions.

    Args:
        model: an IKModel.
        targets, samples: the protocol's size.
        latent_std, steps, method, backend, matmul: how raw solutions are sampled.
        seed: seeds the targets and the latents.
        tol_pos_mm, tol_rot_deg, max_iters: the refinement's success rule and budget.
        progress: optional callable(str) told about each phase.
        device: where it runs ('auto', 'cpu', 'cuda', 'cuda:N'; default the process's choice,
            :func:`tinode.device.select`), named in the report's ``machine``.
        collision, scene, geometry: a collision check as :class:`tinode.solver.IKSolver` and its
            solve take them ('none' by default: the NODE IK protocol). With a check, the targets
            are FK of collision-free configurations, the report's ``collision`` section gives the
            share of raw samples that are free, and the solve's solutions must be free.
    Returns:
        a JSON-ready dict of every figure (errors in mm and degrees, times in ms);
        ``refined.flow_solve_starts`` is the flow's per-start exact rate with its starts drawn as
        a solve's first round draws them (:data:`START_FLOW_SAMPLES` per target), and with a start flow
        ``refined.start_flow_starts`` the same of the start flow;
        the raw errors themselves under the private keys '_pos_mm' and '_rot_deg' (targets, samples),
        the raw joints under '_raw' (targets, samples, dof), the targets under '_targets' (targets, n_ee, 7),
        the refined flow starts under '_refined' (targets, samples, dof) and whether each is exact
        under '_exact' (targets, samples).
    """

    say = progress or (lambda _msg: None)
    robot = model.robot
    solver = IKSolver(model, backend=backend, steps=steps, method=method, matmul=matmul, device=device,
                      geometry=geometry)
    rng = np.random.default_rng(seed)
    mode = solver.collision_check(collision, scene)[0]
    poses = robot.fk(_free_configurations(solver, targets, rng, mode, scene) if mode != "none"
                     else robot.uniform(targets, rng))
    counts = np.full(targets, samples)

    integrator = solver.integrator(refine=False)
    solver.sample_raw(poses[:2], np.full(2, 2), latent_std, rng, integrator)  # compile outside the timings
    say(f"raw sampling {targets} x {samples} on {solver.device}")
    t0 = time.perf_counter()
    raw = solver.sample_raw(poses, counts, latent_std, rng, integrator)
    raw_s = time.perf_counter() - t0
    pos, rot, _ = solver.errors(raw.reshape(targets, samples, -1), poses[:, None], tol_pos_mm, tol_rot_deg)
    # Per end effector too (NODE IK reports the mean over both arms; the summary above is the worse arm).
    pos_ee, rot_ee = pose_errors(np.repeat(poses, samples, axis=0), robot.fk(raw))

    start_targets = np.repeat(poses, samples, axis=0)
    say("refining from the flow's starts")
    cnf = _refined(solver, raw, start_targets, tol_pos_mm, tol_rot_deg, max_iters)
    say("refining from uniform random starts (reference)")
    uniform = _refined(solver, robot.uniform(len(raw), rng), start_targets, tol_pos_mm, tol_rot_deg, max_iters)

    say("diversity")
    refined_q = cnf.pop("_q").reshape(targets, samples, -1)
    refined_ok = cnf.pop("_ok").reshape(targets, samples)
    # Which starts fail: near ones (the refinement) or far ones (the flow's tail).
    cnf["exact_by_start_error_mm"] = rate_by_bins(pos, refined_ok, START_ERROR_BINS_MM)
    uniform.pop("_q"), uniform.pop("_ok")
    # Each flow that may draw a solve's starts, as a solve's first round draws them (its integrator,
    # the default latent std): the rates that size that round. Their own generator keeps the figures
    # above as they were.
    per = min(samples, START_FLOW_SAMPLES)
    z = np.random.default_rng([seed, 1]).standard_normal((targets * per, robot.dof)).astype(np.float32)
    z *= np.float32(DEFAULTS.latent_std)

    def solve_starts(drawing) -> dict:
        method, steps = drawing.integrator(refine=True, first_round=True)
        q = drawing.starter.sample(poses, z, steps=steps, method=method, repeats=per)
        rates = _refined(solver, q, np.repeat(poses, per, axis=0), tol_pos_mm, tol_rot_deg, max_iters)
        rates.pop("_q"), rates.pop("_ok")
        return {**rates, "samples": per, "latent_std": DEFAULTS.latent_std, "integrator": name((method, steps))}

    say("refining the flow's starts as a solve draws them")
    own = solver if solver.starter is solver.sampler else IKSolver(
        model, backend=backend, steps=steps, method=method, matmul=matmul, device=device, start_flow=False)
    solve_flow = solve_starts(own)
    start_flow = None
    if solver.starter is not solver.sampler:
        say("refining the start flow's starts (as a solve draws them)")
        start_flow = solve_starts(solver)
    div = {"raw": diversity(raw.reshape(targets, samples, -1)),
           "refined_exact": diversity(refined_q, refined_ok),
           "uniform": diversity(robot.uniform(targets * samples, rng).reshape(targets, samples, -1))}

    say("solve with refinement (1 exact solution per target)")
    # Untimed call first: the solve's integrator and batch sizes may load other compiled kernels.
    checks = {"collision": mode, "scene": scene}
    solver.solve(poses[:2], n=1, latent_std=latent_std, seed=seed + 1, tol_pos_mm=tol_pos_mm,
                 tol_rot_deg=tol_rot_deg, max_iters=max_iters, **checks)
    solved = solver.solve(poses, n=1, latent_std=latent_std, seed=seed + 1, tol_pos_mm=tol_pos_mm,
                          tol_rot_deg=tol_rot_deg, max_iters=max_iters, **checks)
    exact = int(solved.success.sum())
    collision_report = {}
    if mode != "none":
        raw_clear = solver.clearance(raw, mode, scene)
        collision_report = {"collision": {"mode": mode, "raw_free": float((raw_clear > 0).mean()),
                                          "solve_exact_and_free": float(solved.success.mean()),
                                          "notes": list(solver.notes)}}

    return {
        "model": str(model.path), "robot": robot.name, "joints": robot.dof, "ee_links": list(robot.ee_links),
        "parameters": model.n_parameters, "width": model.flow.configs[0].width, "depth": model.flow.configs[0].depth, "factors": len(model.factors),
        "protocol": {"targets": targets, "samples": samples, "latent_std": latent_std,
                     "steps": _plain(integrator[1]), "method": _plain(integrator[0]), "integrator": name(integrator),
                     "solve_integrator": list(solver.integrator(True)),
                     "solve_first_round_integrator": list(solver.integrator(True, first_round=True)), "seed": seed,
                     "solve_start_flow": solver.starter is not solver.sampler,
                     "backend": solver.sampler.choose(len(raw)), "matmul": solver.sampler.matmul,
                     "tol_pos_mm": tol_pos_mm, "tol_rot_deg": tol_rot_deg, "max_iters": max_iters},
        "raw": {"position_mm": error_summary(pos), "rotation_deg": error_summary(rot),
                "rotation_half_angle_deg": error_summary(rot / 2),
                "per_ee": {link: {"position_mm": error_summary(pos_ee[:, e]), "rotation_deg": error_summary(rot_ee[:, e])}
                           for e, link in enumerate(robot.ee_links)},
                "within_1mm_1deg": float(((pos <= 1) & (rot <= 1)).mean()),
                "within_10mm_10deg": float(((pos <= 10) & (rot <= 10)).mean())},
        "refined": {"flow_starts": cnf, "uniform_starts": uniform, "flow_solve_starts": solve_flow,
                    **({"start_flow_starts": start_flow} if start_flow else {})},
        "diversity_rad": div,
        "timing_ms": {"per_1000_raw": 1000 * raw_s / len(raw) * 1000,
                      "per_1000_exact": 1000 * solved.timings["total"] / max(exact, 1) * 1000,
                      "solve_targets_fully_solved": solved.targets_solved},
        "machine": {"arch": arch(), "device": str(solver.device), "processor": platform.processor() or platform.machine(),
                    "date": datetime.now(timezone.utc).strftime("%Y-%m-%d")},
        **collision_report,
        "_pos_mm": pos, "_rot_deg": rot, "_raw": raw.reshape(targets, samples, -1), "_targets": poses,
        "_refined": refined_q, "_exact": refined_ok,
    }


def _free_configurations(solver, n: int, rng, mode: str, scene) -> np.ndarray:
    """(n, dof) uniform configurations that are free of what ``mode`` checks, by rejection.

    Raises:
        TinodeError: fewer than one in a thousand draws is free.
    """
    robot, kept, drawn = solver.robot, [], 0
    while sum(len(k) for k in kept) < n:
        q = robot.uniform(max(4 * n, 1000), rng)
        drawn += len(q)
        kept.append(q[solver.clearance(q, mode, scene) > 0])
        if drawn > 1000 * n and sum(len(k) for k in kept) < n:
            raise TinodeError(f"{robot.name}: fewer than one in 1000 random configurations is collision-free")
    return np.concatenate(kept)[:n]


def _bin_label(b: dict) -> str:
    """'10-50 mm', or '200 mm and more' for the open last bin."""
    return f"{b['from']:g} mm and more" if b["to"] is None else f"{b['from']:g}-{b['to']:g} mm"


def markdown(report: dict) -> str:
    """The evaluation as a markdown table (the figures a reader compares); reports of any age."""
    report = normalized(report)
    r, p = report["raw"], report["protocol"]
    cnf, uni = report["refined"]["flow_starts"], report["refined"]["uniform_starts"]
    d, t = report["diversity_rad"], report["timing_ms"]
    on = (report.get("machine") or {}).get("device")
    on = f" on {on}" if on else ""  # reports from before the device was a choice ran on the CPU

    def stats(s):
        return f"{s['mean']:.2f} / {s['median']:.2f} / {s['p90']:.2f} / {s['p98']:.2f}"

    rows = [
        ("model", f"{report['robot']}, {report['joints']} joints, {report['parameters']:,} parameters "
                  f"(width {report['width']} x {report['depth']})"),
        ("protocol", f"{p['targets']} targets x {p['samples']} samples, latent std {p['latent_std']}, "
                     f"{p.get('integrator') or name((p['method'], p['steps']))}, seed {p['seed']}"),
        ("raw position mm (mean / median / p90 / p98)", stats(r["position_mm"])),
        ("raw rotation deg, full angle (mean / median / p90 / p98)", stats(r["rotation_deg"])),
        ("raw rotation deg, half angle as NODE IK prints (mean / median / p90 / p98)",
         stats(r["rotation_half_angle_deg"])),
        *([(f"raw {link} alone: position mm / rotation deg (median)",
            f"{e['position_mm']['median']:.2f} / {e['rotation_deg']['median']:.2f}")
           for link, e in r["per_ee"].items()] if len(r["per_ee"]) > 1 else []),
        ("raw within 1 mm and 1 deg", f"{100 * r['within_1mm_1deg']:.2f} %"),
        ("raw within 10 mm and 10 deg", f"{100 * r['within_10mm_10deg']:.2f} %"),
        (f"refined CNF starts exact ({p['tol_pos_mm']} mm / {p['tol_rot_deg']} deg, {p['max_iters']} it)",
         f"{100 * cnf['exact_rate']:.2f} % ({100 * cnf['exact_within_10_iters']:.2f} % within 10 it), "
         f"mean {cnf['mean_iterations']:.2f} it"),
        *([("refined CNF starts exact, by the start's raw position error",
            " · ".join(f"{_bin_label(b)}: {100 * b['rate']:.1f} % of {b['count']:,}"
                       for b in cnf["exact_by_start_error_mm"] if b["count"]))] if "exact_by_start_error_mm" in cnf
          else []),
        *([("refined CNF starts left inexact with a joint on its limit",
            f"{100 * cnf['inexact_on_a_limit']:.1f} %")] if cnf.get("inexact_on_a_limit") is not None else []),
        *([(f"refined {which} starts exact ({sf['samples']} per target, {sf['integrator']}, latent std "
            f"{sf['latent_std']:g}, as a solve's first round draws them)",
            f"{100 * sf['exact_rate']:.2f} % ({100 * sf['exact_within_10_iters']:.2f} % within 10 it), "
            f"mean {sf['mean_iterations']:.2f} it")
           for which, key in (("CNF", "flow_solve_starts"), ("start-flow", "start_flow_starts"))
           for sf in [report["refined"].get(key)] if sf]),
        ("refined uniform starts exact (reference)",
         f"{100 * uni['exact_rate']:.2f} % ({100 * uni['exact_within_10_iters']:.2f} % within 10 it), "
         f"mean {uni['mean_iterations']:.2f} it"),
        ("diversity, mean pairwise joint distance rad (raw / refined exact / uniform)",
         f"{d['raw']:.3f} / {d['refined_exact']:.3f} / {d['uniform']:.3f}"),
        *([(f"collision ({report['collision']['mode']}): raw samples free / solve exact and free",
            f"{100 * report['collision']['raw_free']:.2f} % / {100 * report['collision']['solve_exact_and_free']:.2f} %")]
          if report.get("collision") else []),
        ("time per 1000 raw solutions", f"{t['per_1000_raw']:.1f} ms{on}"),
        ("time per 1000 exact solutions (solve, n = 1" + (", starts from the start flow" if p.get("solve_start_flow")
                                                          else "") + ")", f"{t['per_1000_exact']:.1f} ms{on}"),
    ]
    return "| metric | value |\n| --- | --- |\n" + "".join(f"| {a} | {b} |\n" for a, b in rows)
