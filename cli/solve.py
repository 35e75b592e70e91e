"""`tinode solve`: exact, diverse joint solutions for the target poses of a CSV."""

from __future__ import annotations

import click

from .options import bounds_option, locked_joints, model_option, parse_bounds, sampling_options


@click.command("solve")
@click.argument("poses_csv", type=click.Path(dir_okay=False))
@model_option
@click.option("-n", "--num", "n", type=click.IntRange(min=1), default=1, show_default=True,
              help="Solutions per target.")
@click.option("--no-refine", is_flag=True, help="Return the raw flow output (clamped to limits).")
@click.option("--tol-pos-mm", type=click.FloatRange(min=0, min_open=True), default=0.1, show_default=True,
              help="Success threshold on position error.")
@click.option("--tol-rot-deg", type=click.FloatRange(min=0, min_open=True), default=0.1, show_default=True,
              help="Success threshold on rotation error (full geodesic angle).")
@click.option("--max-iters", type=click.IntRange(min=1), default=30, show_default=True,
              help="Refinement iterations per seed.")
@click.option("--near", "near_csv", type=click.Path(dir_okay=False), default=None,
              help="Joint configurations (named joint columns; one row for all targets or one per target): "
                   "each seeds its target, and solutions come sorted nearest first.")
@click.option("--distinct", type=click.FloatRange(min=0, min_open=True), default=None, metavar="D",
              help="A target's solutions are pairwise at least D apart (joint-space distance, rad/m).")
@click.option("--lock", "locks", multiple=True, metavar="NAME=VALUE",
              help="Hold a joint at this value [rad, m] in every solution (repeatable).")
@bounds_option
@sampling_options
@click.option("-o", "--output", type=click.Path(dir_okay=False),
              help="Write .csv, .npz or .h5 here (by extension); default CSV on stdout.")
def command(poses_csv, model, n, no_refine, tol_pos_mm, tol_rot_deg, max_iters, near_csv, distinct, locks,
            bounds_text, latent_std, steps, method, backend, matmul, seed, output):
    """Solve IK for every target pose in POSES_CSV.

    POSES_CSV has columns x,y,z,qw,qx,qy,qz (any order; for several end effectors
    LINK.x, ..., LINK.qz per link), one target per row; quaternions are
    normalized and their sign does not matter. The output has one row per
    solution: target,solution,<joints>,pos_err_mm,rot_err_deg,success. A summary
    goes to stderr. Unreachable targets come back with success 0 and their errors.
    With --near the solutions of a target come nearest to its reference first;
    with --distinct D they are pairwise at least D apart where the seed budget
    finds such a set. With --bounds the errors are those beyond the bounds.
    """
    import numpy as np

    from ..metrics import format_errors
    from ..modelfile import load_model
    from ..outputs import check_output_path, write_output
    from ..solver import IKSolver
    from ..errors import TinodeError
    from ..tables import read_joints, read_poses

    check_output_path(output)
    ik = load_model(model)
    targets, _ = read_poses(poses_csv, ik.ee_links)
    bounds = parse_bounds(bounds_text, len(ik.ee_links))
    near = None
    if near_csv is not None:
        near, lines = read_joints(near_csv, ik.joint_names)
        if len(near) not in (1, len(targets)):
            raise TinodeError(f"--near {near_csv}:{lines[-1] if lines else 1}: {len(near)} configurations for "
                              f"{len(targets)} targets; give one row for all or one per target")
        near = near[0] if len(near) == 1 else near
    solver = IKSolver(ik, backend=backend, steps=steps, method=method, matmul=matmul)
    locked = locked_joints(locks, solver)
    res = solver.solve(targets, n=n, latent_std=latent_std, refine=not no_refine, seed=seed,
                       tol_pos_mm=tol_pos_mm, tol_rot_deg=tol_rot_deg, max_iters=max_iters, near=near,
                       min_distance=distinct or 0.0, locked=locked, bounds=bounds)
    k = len(targets)
    columns = {"target": np.repeat(np.arange(k), n), "solution": np.tile(np.arange(n), k)}
    flat = res.joints.reshape(k * n, -1)
    columns.update({name: flat[:, j] for j, name in enumerate(ik.joint_names)})
    columns.update(pos_err_mm=res.pos_err_mm.ravel(), rot_err_deg=res.rot_err_deg.ravel(),
                   success=res.success.ravel().astype(np.int8))
    arrays = {"joints": res.joints, "pos_err_mm": res.pos_err_mm, "rot_err_deg": res.rot_err_deg,
              "success": res.success, "targets": targets}
    attrs = {"joint_names": list(ik.joint_names), "ee_links": list(ik.ee_links), "model": str(ik.path),
             "refined": not no_refine, "latent_std": latent_std, "seed": seed}
    write_output(output, columns, arrays, attrs)

    t = res.timings
    beyond = "" if bounds is None else f" beyond --bounds {bounds_text}"
    click.echo(f"{k} targets, {k * n} solutions ({'refined' if not no_refine else 'raw'}), "
               f"exact {100 * res.exact_rate:.2f} % (tolerance {tol_pos_mm} mm / {tol_rot_deg} deg{beyond}), "
               f"targets fully solved {100 * res.targets_solved:.2f} %", err=True)
    click.echo(format_errors("position", "mm", res.pos_err_mm), err=True)
    click.echo(format_errors("rotation", "deg", res.rot_err_deg), err=True)
    click.echo(f"time {t['total']:.3f} s (sample {t['sample']:.3f} s, refine {t['refine']:.3f} s), "
               f"{int(res.seeds.sum())} seeds", err=True)
