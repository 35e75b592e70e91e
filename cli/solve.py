"""`tinode solve`: exact, diverse joint solutions for the target poses of a CSV."""

from __future__ import annotations

import os

import click
import numpy as np

from ..cluster import make_pool
from ..config import SolveConfig
from ..csvfiles import read_joints
from ..errors import TinodeError
from ..jobs import job_device, job_seed, run_job
from ..metrics import format_errors
from ..modelfile import load_model
from ..resultfiles import check_output_path, write_chunks
from ..sources import Source
from ..workers import SolveWorker, solve_columns
from .options import (bounds_option, check_view, chunk_options, collision_options, collision_settings, device_option,
                      locked_joints, model_option, open_view, parse_bounds, sampling_options, use_device, use_threads,
                      view_option)
from .solveconfig import tolerance_options


@click.command("solve")
@click.argument("poses", type=click.Path(dir_okay=False))
@model_option
@click.option("-n", "--num", "n", type=click.IntRange(min=1), default=1, show_default=True,
              help="Solutions per target.")
@click.option("--no-refine", is_flag=True, help="Return the raw flow output (clamped to limits).")
@tolerance_options("start")
@click.option("--near", "near_csv", type=click.Path(dir_okay=False), default=None,
              help="Joint configurations (named joint columns; one row for all targets or one per target): "
                   "each joins its target's starts, and solutions come sorted nearest first.")
@click.option("--distinct", type=click.FloatRange(min=0, min_open=True), default=None, metavar="D",
              help="A target's solutions are pairwise at least D apart (joint-space distance, rad/m).")
@click.option("--lock", "locks", multiple=True, metavar="NAME=VALUE",
              help="Hold a joint at this value [rad, m] in every solution (repeatable).")
@bounds_option
@collision_options
@sampling_options
@click.option("--start-flow/--no-start-flow", default=None,
              help="Draw refinement starts from the model's start flow, a cheaper network "
                   "(`tinode export --start-flow`) [default: when the model carries one].")
@click.option("-o", "--output", type=click.Path(dir_okay=False),
              help="Write .csv, .npz or .h5 here (by extension); default CSV on stdout.")
@chunk_options
@device_option
@view_option
def command(poses, model, n, no_refine, tol_pos_mm, tol_rot_deg, max_iters, near_csv, distinct, locks,
            bounds_text, collision, scene, margin_mm, geometry, srdf, latent_std, steps, method, backend, matmul, seed,
            start_flow, output, chunk, resume, ray, actors, threads, device, view):
    """Solve IK for every target pose in POSES (.csv, .npz or .h5).

    A POSES CSV has columns x,y,z,qw,qx,qy,qz (any order; for several end effectors
    LINK.x, ..., LINK.qz per link), one target per row; quaternions are
    normalized and their sign does not matter. An .npz or .h5 holds an array
    `poses` (or `targets`) of shape (N, n_ee, 7). The output has one row per
    solution: target,solution,<joints>,pos_err_mm,rot_err_deg,success, and with a
    collision check clearance_mm,free (success then needs free). A summary goes
    to stderr. Unreachable targets come back with success 0 and their errors.
    With --near the solutions of a target come nearest to its reference first;
    with --distinct D they are pairwise at least D apart where the start budget
    finds such a set. With --bounds the errors are those beyond the bounds.

    Targets are solved --chunk at a time, so memory stays bounded; with -o each
    finished chunk is kept until the output is complete, and a killed run
    continues with the same command and --resume. The result depends on --seed,
    --chunk and whether --device is the CPU or a GPU (not on interruptions or --ray).
    """
    check_output_path(output)
    check_view(view, output)
    use_threads(threads)
    dev = use_device(device)
    ik = load_model(model)
    source = Source(poses, "poses", ik.ee_links)
    bounds = parse_bounds(bounds_text, len(ik.ee_links))
    rows = source.count()
    near = None
    if near_csv is not None:
        near, lines = read_joints(near_csv, ik.joint_names)
        if len(near) not in (1, rows):
            raise TinodeError(f"--near {near_csv}:{lines[-1] if lines else 1}: {len(near)} configurations for "
                              f"{rows} targets; give one row for all or one per target")
    collision_solver, collision_solve = collision_settings(collision, scene, margin_mm, geometry, srdf)
    solver_options = {"backend": backend, "steps": steps, "method": method, "matmul": matmul, "start_flow": start_flow,
                      **collision_solver}
    # Each Ray actor selects the arch in its own process ('cuda': the GPU Ray gave it).
    worker_solver = {**solver_options, "device": dev.arch}
    locked = locked_joints(locks, ik.robot)
    config = SolveConfig(tol_pos_mm=tol_pos_mm, tol_rot_deg=tol_rot_deg, max_iters=max_iters, latent_std=latent_std,
                         min_distance=distinct or 0.0, locked=locked, bounds=bounds,
                         collision=collision_solve["collision"], margin_mm=margin_mm)
    # Plain values, the settings of the config by name: they go to the manifest and to Ray actors.
    options = {"n": n, "refine": not no_refine, "scene": collision_solve["scene"], **config.settings()}

    def inputs(chunk):
        if near is None:
            return {"targets": chunk.values}
        rows_near = near[chunk.start:chunk.start + len(chunk.values)] if len(near) > 1 else \
            np.repeat(near, len(chunk.values), axis=0)
        return {"targets": chunk.values, "near": rows_near}

    seed = job_seed(seed, output, resume)
    worker = SolveWorker(ik.path, worker_solver, options, seed, loaded=ik)
    manifest = {"command": "solve", "model": str(ik.path), "options": options, "solver": solver_options,
                "seed": seed, "near": None if near_csv is None else os.path.realpath(near_csv),
                "device": job_device(dev)}
    attrs = {"joint_names": list(ik.joint_names), "ee_links": list(ik.ee_links), "model": str(ik.path),
             "refined": not no_refine, "latent_std": latent_std, "seed": seed, "chunk": chunk}
    checked = worker.solver().collision_check(collision_solve["collision"], collision_solve["scene"])[0] != "none"
    for note in worker.solver().notes:
        click.echo(f"note: {note}", err=True)
    columns = solve_columns(ik.joint_names, checked)
    job = run_job(source, inputs, worker, output, lambda out, chunks: write_chunks(out, chunks, attrs, columns),
                  manifest, chunk=chunk,
                  resume=resume, label="targets", keep=("pos_err_mm", "rot_err_deg"),
                  pool=make_pool(worker, ray, actors, threads, gpus=dev.arch == "cuda"))
    st, k = job.stats, rows
    beyond = "" if bounds is None else f" beyond --bounds {bounds_text}"
    click.echo(f"{k} targets, {int(st['solutions'])} solutions ({'refined' if not no_refine else 'raw'}), "
               f"exact {100 * st['exact'] / max(st['solutions'], 1):.2f} % (tolerance {tol_pos_mm} mm / "
               f"{tol_rot_deg} deg{beyond}), targets fully solved {100 * st['solved'] / max(k, 1):.2f} %", err=True)
    if checked:
        click.echo(f"collision-free {100 * st['free'] / max(st['solutions'], 1):.2f} % of solutions "
                   f"(margin {margin_mm} mm)", err=True)
    click.echo(format_errors("position", "mm", job.values["pos_err_mm"]), err=True)
    click.echo(format_errors("rotation", "deg", job.values["rot_err_deg"]), err=True)
    click.echo(f"time {st['total_s']:.3f} s (sample {st['sample_s']:.3f} s, refine {st['refine_s']:.3f} s), "
               f"{int(st['starts'])} starts, on {dev}"
               + (f"; {job.resumed} of {job.chunks} chunks from the interrupted run" if job.resumed else ""), err=True)
    open_view(view, output, ik, {**collision_solver, **collision_solve})
