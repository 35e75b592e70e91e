"""Raw paths, NODE IK's "average path errors": the paper's circles straight from the flow, no refinement.

For each model: K candidate latents, each shared by every waypoint of the
paper's circle (1000 waypoints), through the flow in one batch
(``plan_path(refine=False)``, folded joints unwrapped); a candidate is
continuous when no joint moves more than 0.1 rad between waypoints, closing
segment included. Of the continuous candidates the one with the least mean
error is chosen (``choose="error"``), as the paper reports its best
candidate. Errors are measured per end effector by FK of the chosen
trajectory: mean over waypoints of the position error [mm] and of the full
geodesic rotation angle [deg], with NODE IK's half angle beside it; for
TOCABI the mean over both arms (the paper's figure) and the worse arm.

    python bench/rawpath.py [--model panda] [--tocabi-model tocabi] [--candidates 64] [--stds 0.5 0.1]
    python bench/rawpath.py --quick
"""

from __future__ import annotations

import sys
from pathlib import Path


if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import parser, report  # noqa: E402
from bench.path import paper_spec  # noqa: E402

# NODE IK's figures (DESIGN.md): mean position [mm], half-angle rotation [deg].
PAPER = {"panda": (4.39, 0.32), "tocabi": (48.09, 8.71)}


def raw_path(model, spec, candidates: int, std: float, seed: int) -> dict:
    from tinode.trajectory import plan_path
    from tinode.pose import pose_errors
    from tinode.solver import IKSolver

    solver = IKSolver(model)
    res = plan_path(solver, spec, candidates=candidates, refine=False, latent_std=std, seed=seed,
                    tol_pos_mm=1e9, tol_rot_deg=360.0, rounds=1, choose="error")
    row = {"candidates": candidates, "std": std, "continuous": len(res.accepted)}
    if res.joints is None:
        return row
    pos, rot = pose_errors(spec.targets, model.robot.fk(res.joints))  # (N, n_ee) each
    per_ee_pos, per_ee_rot = pos.mean(axis=0), rot.mean(axis=0)
    row.update(pos_mm=float(per_ee_pos.mean()), rot_deg=float(per_ee_rot.mean()),
               rot_half_deg=float(per_ee_rot.mean() / 2), worse_pos_mm=float(per_ee_pos.max()),
               worse_rot_deg=float(per_ee_rot.max()), largest_step=res.largest_step)
    return row


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--model", default="panda")
    ap.add_argument("--tocabi-model", default="tocabi")
    ap.add_argument("--candidates", type=int, default=64)
    ap.add_argument("--stds", type=float, nargs="+", default=[0.5, 0.1])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    from tinode import load_model

    waypoints = 100 if args.quick else 1000
    candidates = 8 if args.quick else args.candidates
    rows = []
    for name, source in (("panda", args.model), ("tocabi", args.tocabi_model)):
        model = load_model(source)
        spec = paper_spec(name, model.ee_links, waypoints)
        for std in args.stds:
            row = raw_path(model, spec, candidates, std, args.seed)
            paper_pos, paper_half = PAPER[name]
            rows.append({"robot": name, "model": str(model.path), **row, "paper_pos_mm": paper_pos,
                         "paper_rot_half_deg": paper_half})
            print(f"{name} std {std}: {row.get('pos_mm', float('nan')):.1f} mm "
                  f"{row.get('rot_deg', float('nan')):.2f} deg ({row['continuous']} continuous)", file=sys.stderr)
    columns = ["robot", "std", "candidates", "continuous", ("pos_mm", "mean mm"), ("rot_deg", "mean deg"),
               ("rot_half_deg", "half-angle deg"), ("worse_pos_mm", "worse arm mm"), ("worse_rot_deg", "worse arm deg"),
               ("paper_pos_mm", "paper mm"), ("paper_rot_half_deg", "paper half-angle deg")]
    report("rawpath", args, rows, columns, title=f"Raw paths on the paper's circles, {waypoints} waypoints")
    return 0


if __name__ == "__main__":
    sys.exit(main())
