"""Where a factorized model's far raw tail comes from: the latents, the targets, or which factor.

The raw samples that land far from their target (``--far`` mm, default 100)
are most of the refinement's misses (``tinode eval``'s exact rate by start
error). Three measurements, each a section of one table, with the model's
own raw integrator, on FK targets of uniform configurations from the
training validation's seed:

- ``latent std``: for each latent std, the median raw errors, the share of
  samples beyond ``--far`` and the per-start exact rate after refinement
  (0.1 mm / 0.1 deg, 30 iterations). Mass between the flow's modes shrinks
  with the std; a share that stays is made per target.
- ``target joint``: the targets whose median sample (at std 0.5, as in the
  last section) lies beyond ``--far``, as a share of the targets in each of
  ``--bins`` bins of each joint's value in the configuration that made the
  target. A joint whose bins differ much marks the region of the workspace
  the flow has not learned.
- ``held factors``: for far samples, the joints of the first factors (in
  sampling order) held at their sampled values and the rest drawn again,
  ``--redraws`` times: the median over samples of the best redraw. Where
  holding one more factor keeps the error far, that factor made it.

    python bench/tail.py [--quick] [--model NAME|FILE] [--targets K] [--samples S]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import common  # noqa: E402

STDS = (1.0, 0.5, 0.25, 0.1)
# The std of the other two sections: tinode eval's.
STD = 0.5


def main(argv=None) -> int:
    ap = common.parser(__doc__.splitlines()[0])
    ap.add_argument("--model", default="panda", help="built-in model name or .tinode file")
    ap.add_argument("--targets", type=int, default=None, help="targets (default 1000, 40 with --quick)")
    ap.add_argument("--samples", type=int, default=8, help="raw samples per target at each latent std")
    ap.add_argument("--far", type=float, default=100.0, help="what counts as far [mm]")
    ap.add_argument("--bins", type=int, default=6, help="bins of each joint's range")
    ap.add_argument("--held", type=int, default=None, help="far samples redrawn per held stage (default 60, 8 quick)")
    ap.add_argument("--redraws", type=int, default=16, help="redraws of the joints not held")
    args = ap.parse_args(argv)
    k = args.targets or (40 if args.quick else 1000)
    n_held = args.held or (8 if args.quick else 60)

    from tinode import IKSolver, load_model
    from tinode.factors import stages
    from tinode.integration import name
    from tinode.settings import TrainSettings

    model = load_model(args.model)
    robot = model.robot
    solver = IKSolver(model, start_flow=False)
    integrator = solver.integrator(refine=False)
    rng = np.random.default_rng(TrainSettings.val_seed)
    q_made = robot.uniform(k, rng)
    targets = robot.fk(q_made)
    per_sample = np.repeat(targets, args.samples, axis=0)

    rows = []
    for std in STDS:
        z = (rng.standard_normal((len(per_sample), robot.dof)) * std).astype(np.float32)
        raw = solver.flow(per_sample, z, integrator)
        pos, rot, _ = solver.errors(raw, per_sample, 0.1, 0.1)
        exact = solver.refine(raw, per_sample).ok
        if std == STD:
            kept = raw, pos
        rows.append({"section": "latent std", "what": f"std {std}", "median_mm": float(np.median(pos)),
                     "median_deg": float(np.median(rot)), "far_share": float((pos > args.far).mean()),
                     "exact_rate": float(exact.mean())})
        print(f"std {std}: {np.median(pos):.1f} mm, far {100 * (pos > args.far).mean():.1f} %, "
              f"exact {100 * exact.mean():.1f} %", file=sys.stderr)

    raw, pos = kept
    far_target = np.median(pos.reshape(k, args.samples), axis=1) > args.far
    for j, joint in enumerate(robot.joint_names):
        edges = np.linspace(robot.lower[j], robot.upper[j], args.bins + 1)
        which = np.clip(np.digitize(q_made[:, j], edges) - 1, 0, args.bins - 1)
        shares = [float(far_target[which == b].mean()) if (which == b).any() else None for b in range(args.bins)]
        rows.append({"section": "target joint", "what": joint, "far_share": float(far_target.mean()),
                     "by_bin": shares, "bin_counts": np.bincount(which, minlength=args.bins).tolist(),
                     "bin_edges": [float(e) for e in edges],
                     "bins": " ".join("-" if v is None else f"{100 * v:.0f}%" for v in shares)})

    far = np.flatnonzero(pos > args.far)[:n_held]
    held_cols: list[int] = []
    for stage in stages(robot.chain, model.factors)[:-1]:
        held_cols += [j for i in stage for j in model.factors[i].joints]
        best = []
        for s in far:  # one call each: a held joint takes one value for the whole batch
            hold = {j: float(raw[s, j]) for j in held_cols}
            at = np.repeat(per_sample[s:s + 1], args.redraws, axis=0)
            zz = (rng.standard_normal((args.redraws, robot.dof)) * STD).astype(np.float32)
            redrawn = solver.sampler.sample(at, zz, integrator[1], integrator[0], held=hold)
            best.append(solver.errors(redrawn, at, 0.1, 0.1)[0].min())
        best = np.array(best)
        held_names = ", ".join(robot.joint_names[j] for j in sorted(held_cols))
        rows.append({"section": "held factors", "what": f"held {held_names}", "samples": len(far),
                     "median_mm": float(np.median(best)) if len(best) else None,
                     "far_share": float((best > args.far).mean()) if len(best) else None})

    columns = ["section", "what", ("median_mm", "median mm"), ("median_deg", "median deg"),
               ("far_share", f"share beyond {args.far:g} mm"), ("exact_rate", "exact after refinement"),
               ("bins", "far targets by bin of the joint"), "samples"]
    common.report("tail", args, rows, columns,
                  title=f"{robot.name}: where the raw samples beyond {args.far:g} mm come from "
                        f"({k} targets x {args.samples}, integrator {name(integrator)})",
                  model=str(model.path), far_mm=args.far, stds=list(STDS), redraws=args.redraws)
    return 0


if __name__ == "__main__":
    sys.exit(main())
