"""Where a factorized model's raw position error comes from: the joints above the wrists, or the wrists' branch choice.

For each of ``--targets`` validation targets (FK of uniform configurations,
the training validation's seed) one raw sample (the model's raw integrator,
RK4-8 for a model never tuned; latent std ``--latent-std``) is taken. Then every joint outside the wrist factors is held
at its sampled value and only the wrists are refined to the exact target
rotation (bounds: position free, rotation exact; ``tinode.kernels.refine``),
from the sampled wrist and from ``--branches`` random wrists. Rows, median
position error [mm] over the targets, and the share of targets beyond ``--far`` mm:

- ``raw``: the sample as it is;
- ``own wrist, rotation exact``: the sampled wrist, moved to the nearest exact rotation;
- ``best wrist branch``: the wrist configuration, among all found, whose hand lands nearest the target.

If the best branch is far better than the own one, the wrist factor picks the
wrong branch (it sees the rotation only); if both stay near the raw error, the
position error is made upstream. One refinement call per target (its held
joints differ), so the script takes about a second per hundred targets.

    python bench/wrist_branches.py [--quick] [--model NAME|FILE] [--targets K] [--branches B]
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import common  # noqa: E402


def main(argv=None) -> int:
    ap = common.parser(__doc__.splitlines()[0])
    ap.add_argument("--model", default="panda", help="built-in model name or .tinode file")
    ap.add_argument("--targets", type=int, default=None, help="targets (default 300, 20 with --quick)")
    ap.add_argument("--branches", type=int, default=8, help="random wrist starts per target besides its own")
    ap.add_argument("--latent-std", type=float, default=0.5)
    ap.add_argument("--far", type=float, default=100.0, help="what counts as far [mm]")
    args = ap.parse_args(argv)
    k = args.targets or (20 if args.quick else 300)

    from tinode import IKSolver, load_model
    from tinode.factors import wrists
    from tinode.kernels.refine import refine
    from tinode.pose import pose_errors
    from tinode.settings import TrainSettings

    model = load_model(args.model)
    robot = model.robot
    wrist = sorted(j for k in wrists(robot.chain, model.factors) for j in model.factors[k].joints)
    if not wrist:
        print(f"error: {args.model} has no wrist factor", file=sys.stderr)
        return 1
    held = [j for j in range(robot.dof) if j not in wrist]
    rng = np.random.default_rng(TrainSettings.val_seed)
    targets = robot.fk(robot.uniform(k, rng))
    raw = IKSolver(model).solve(targets.reshape(k, -1), n=1, refine=False, latent_std=args.latent_std,
                                seed=0).joints[:, 0]
    rotation_only = np.tile([np.inf, np.inf, np.inf, 0.0, 0.0, 0.0], (robot.n_ee, 1))
    m = 1 + args.branches
    errors = {"raw": pose_errors(targets, robot.fk(raw))[0].max(-1), "own": np.full(k, np.nan),
              "best": np.full(k, np.nan)}
    for i in range(k):
        lower, upper = robot.lower.copy(), robot.upper.copy()
        lower[held] = upper[held] = raw[i, held]
        starts = np.tile(raw[i], (m, 1))
        starts[1:, wrist] = robot.uniform(m - 1, rng)[:, wrist]
        res = refine(robot.chain, starts, np.repeat(targets[i:i + 1], m, 0), lower, upper, bounds=rotation_only,
                     tol_pos=math.inf, tol_rot=math.radians(0.1), max_iters=50)
        pos = pose_errors(np.repeat(targets[i:i + 1], m, 0), robot.fk(res.q))[0].max(-1)
        if res.converged[0]:
            errors["own"][i] = pos[0]
        if res.converged.any():
            errors["best"][i] = pos[res.converged].min()
    both = np.isfinite(errors["own"]) & np.isfinite(errors["best"])
    names = {"raw": "raw", "own": "own wrist, rotation exact", "best": "best wrist branch"}
    rows = [{"row": names[key], "targets": int(np.isfinite(v).sum()), "median_mm": float(np.nanmedian(v)),
             "mean_mm": float(np.nanmean(v)), "far": float(np.mean(v[np.isfinite(v)] > args.far))}
            for key, v in errors.items()]
    common.report("wrist_branches", args, rows, ["row", "targets", ("median_mm", "median mm"), ("mean_mm", "mean mm"),
                                                 ("far", f"share > {args.far:g} mm")],
                  title=f"{robot.name}: raw position error against the wrists' branch choice "
                        f"({k} targets, latent std {args.latent_std})",
                  model=str(model.path), wrist_joints=[robot.joint_names[j] for j in wrist],
                  best_within_own=bool(np.all(errors["best"][both] <= errors["own"][both])) if both.any() else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
