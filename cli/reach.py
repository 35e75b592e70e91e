"""`tinode reach`: a reachability map of a model's workspace (HDF5), in resumable chunks."""

from __future__ import annotations

import click
import numpy as np

from ..cluster import make_pool
from ..errors import TinodeError
from ..jobs import job_device, job_seed, run_job
from ..modelfile import load_model
from ..optional import require
from ..plots import plot_reach
from ..reach import Grid, ReachWorker, VoxelSource, check_map_path, orientations, workspace_box, write_map
from .options import chunk_options, collision_options, collision_settings, device_option, use_device, use_threads
from .solveconfig import tolerance_options


def _extent(text):

    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 6:
        raise TinodeError(f"--extent: write XMIN,XMAX,YMIN,YMAX,ZMIN,ZMAX in metres, got {text!r}")
    return values[0::2], values[1::2]


@click.command("reach")
@click.argument("model", metavar="ROBOT|MODEL")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="The map (.h5).")
@click.option("--voxel", type=click.FloatRange(min=0, min_open=True), default=0.05, show_default=True,
              help="Voxel edge [m].")
@click.option("--orientations", "n_orient", type=click.IntRange(min=1), default=64, show_default=True,
              help="Orientations tried per voxel, spread evenly over SO(3).")
@click.option("--extent", default=None, metavar="XMIN,XMAX,YMIN,YMAX,ZMIN,ZMAX",
              help="Box of voxel centres [m] (every end effector) [default: each end effector's positions over "
                   "uniform configurations].")
@click.option("--ee", "ee_link", default=None, metavar="LINK", help="Map only this end effector.")
@click.option("-n", "--num", "n", type=click.IntRange(min=1), default=1, show_default=True,
              help="Exact solutions asked per pose (the solution count is stored).")
@click.option("--max-starts", type=click.IntRange(min=1), default=8, show_default=True,
              help="Latents per pose before it counts as unreachable (bench/reach.py checks the verdicts "
                   "against 10x this).")
@tolerance_options("pose", iterations=False)
@click.option("--seed", type=int, default=None, help="Seed for the latents (repeatable runs).")
@click.option("--plot", type=click.Path(dir_okay=False), help="Horizontal slices of the reachability index (PNG).")
@collision_options
@chunk_options
@device_option
def command(model, output, voxel, n_orient, extent, ee_link, n, max_starts, tol_pos_mm, tol_rot_deg, seed, plot,
            collision, scene, margin_mm, geometry, srdf, chunk, resume, ray, actors, threads, device):
    """Which poses of the workspace have exact IK solutions: a voxel grid x orientations.

    Each voxel centre is tried at --orientations orientations; a voxel whose
    position no configuration reaches is skipped after one position-only
    solve. The map stores per pose: reachable, solution count; per voxel: the
    reachability index (the reachable share of its orientations) and the mean
    manipulability of its exact solutions. With several end effectors each
    gets its own grid, the others left free. --chunk counts poses (whole
    voxels at a time); a killed run continues with --resume.
    """
    check_map_path(output)
    use_threads(threads)
    dev = use_device(device)
    ik = load_model(model)
    robot = ik.robot
    links = list(robot.ee_links)
    chosen = links if ee_link is None else [ee_link]
    if ee_link is not None and ee_link not in links:
        raise TinodeError(f"--ee: {ee_link!r} is not an end effector of this model ({', '.join(links)})")
    box = _extent(extent)
    low, high = workspace_box(robot) if box is None else (np.tile(box[0], (len(links), 1)), np.tile(box[1], (len(links), 1)))
    if box is None:  # one voxel of margin, so the boundary's voxels are in the map
        low, high = low - voxel, high + voxel
    grids = [Grid.covering(low[links.index(link)], high[links.index(link)], voxel) for link in chosen]
    quats = orientations(n_orient)
    neutral = robot.fk((robot.lower + robot.upper) / 2)
    seed = job_seed(seed, output, resume)
    collision_solver, collision_solve = collision_settings(collision, scene, margin_mm, geometry, srdf)
    options = {"tol_pos_mm": tol_pos_mm, "tol_rot_deg": tol_rot_deg, "max_starts": max_starts, **collision_solve}
    ee_index = [links.index(link) for link in chosen]
    # Each Ray actor selects the arch in its own process ('cuda': the GPU Ray gave it).
    worker = ReachWorker(ik.path, {"device": dev.arch, **collision_solver}, quats, neutral, n, options, seed)
    description = {"model": str(ik.path), "grids": [{"origin": g.origin.tolist(), "shape": list(g.shape),
                                                      "voxel": g.voxel} for g in grids], "ee": chosen}
    source = VoxelSource(grids, description)
    attrs = {"model": str(ik.path), "ee_links": chosen, "joint_names": list(robot.joint_names), "voxel": voxel,
             "orientations": n_orient, "num": n, "max_starts": max_starts, "seed": seed,
             "tol_pos_mm": tol_pos_mm, "tol_rot_deg": tol_rot_deg}
    per_chunk = max(1, chunk // n_orient)

    def inputs(c):
        voxels = c.values.copy()
        voxels[:, 0] = np.asarray(ee_index)[voxels[:, 0].astype(int)]
        return {"voxels": voxels}

    job = run_job(source, inputs, worker, output, lambda out, chunks: write_map(out, chunks, grids, chosen, quats, attrs),
                  {"command": "reach", "num": n, "options": options, "seed": seed, "orientations": n_orient,
                   "device": job_device(dev)},
                  chunk=per_chunk, resume=resume, label="voxels", keep=("index",),
                  pool=make_pool(worker, ray, actors, threads, gpus=dev.arch == "cuda"))
    st = job.stats
    click.echo(f"{source.count()} voxels x {n_orient} orientations = {int(st['poses'])} poses: "
               f"{int(st['reachable'])} reachable ({100 * st['reachable'] / max(st['poses'], 1):.2f} %); "
               f"{int(st['positions_reachable'])} voxels reachable in position; {int(st['starts'])} starts, "
               f"{st['total_s']:.1f} s solving on {dev}"
               + (f"; {job.resumed} of {job.chunks} chunks from the interrupted run" if job.resumed else ""), err=True)
    if plot:
        with require("h5py").File(output) as f:
            for link, grid in zip(chosen, grids):
                name = plot if len(chosen) == 1 else plot.replace(".png", f"-{link}.png")
                plot_reach(name, f[link]["index"][()], grid, link,
                           title=f"{robot.name}: {n_orient} orientations per {voxel:g} m voxel")
