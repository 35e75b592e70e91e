"""`tinode path circle|line|waypoints`: Cartesian paths to continuous, exact joint trajectories."""

from __future__ import annotations

import click
import numpy as np

from ..config import SolveConfig
from ..csvfiles import read_joints, read_poses
from ..errors import TinodeError
from ..metrics import format_errors
from ..modelfile import load_model
from ..pathspec import PathSpec, load_spec, shape_kinds
from ..plots import plot_path
from ..resultfiles import check_output_path, write_output
from ..solver import IKSolver
from ..trajectory import plan_path
from .options import (bounds_option, check_view, collision_options, collision_settings, device_option, locked_joints,
                      model_option, open_view, parse_bounds, sampling_options, use_device, view_option)
from .solveconfig import tolerance_options


def _path_options(f):
    for option in reversed([
        model_option,
        click.option("-o", "--output", type=click.Path(dir_okay=False),
                     help="Trajectory as .csv, .npz or .h5 (by extension); default CSV on stdout."),
        click.option("--candidates", type=click.IntRange(min=1), default=8, show_default=True,
                     help="Candidate latents per round, one candidate trajectory each."),
        click.option("--rounds", type=click.IntRange(min=1), default=4, show_default=True,
                     help="While no candidate passes, draw this many rounds of fresh candidates at most "
                          "(the later ones integrated with rk4, 8 then 16 steps, unless --method or --steps "
                          "is given)."),
        click.option("--max-step", type=click.FloatRange(min=0, min_open=True), default=0.1,
                     show_default=True, help="Largest joint change between waypoints [rad, m]."),
        click.option("--no-refine", is_flag=True, help="Keep the raw flow output (then raise the "
                                                       "tolerances: raw output rarely meets 0.1 mm)."),
        tolerance_options("waypoint"),
        click.option("--choose", type=click.Choice(["motion", "error"]), default="motion", show_default=True,
                     help="Which accepted trajectory is written (first): least total joint motion, or least "
                          "mean error (mm + deg per waypoint; NODE IK's measure for raw paths)."),
        click.option("--start", "start_csv", type=click.Path(dir_okay=False), default=None,
                     help="Where the robot is: a one-row joints CSV (named columns); the path's first waypoint "
                          "must be within --max-step of it."),
        click.option("--lock", "locks", multiple=True, metavar="NAME=VALUE",
                     help="Hold a joint at this value [rad, m] at every waypoint (repeatable)."),
        bounds_option,
        collision_options,
        click.option("--all", "write_all", is_flag=True,
                     help="Write every accepted trajectory (a 'path' column in CSV), best first."),
        click.option("--plot", type=click.Path(dir_okay=False), help="Draw the path to this PNG."),
        view_option,
        sampling_options,
        device_option,
    ]):
        f = option(f)
    return f


@click.group("path")
def command():
    """Joint trajectories for Cartesian end-effector paths.

    K candidate latents are each shared by every waypoint and integrated in one
    batch; each waypoint is refined; a candidate is rejected when a waypoint
    misses the tolerances or a joint moves more than --max-step between
    consecutive waypoints (closing segment included for circles). While none
    passes, fresh rounds of K are drawn (--rounds), integrated more finely. Of the accepted, the one with
    the least total joint motion (sum of joint-space steps) is written, or with
    --choose error the one with the least mean error.
    """

@command.command("circle")
@click.argument("spec", type=click.Path(dir_okay=False))
@_path_options
def circle(spec, **options):
    """Follow the [[circle]] shapes of the TOML/JSON SPEC (closed paths)."""
    _run_spec(spec, "circle", options)


@command.command("line")
@click.argument("spec", type=click.Path(dir_okay=False))
@_path_options
def line(spec, **options):
    """Follow the [[line]] shapes of the TOML/JSON SPEC (open paths)."""
    _run_spec(spec, "line", options)


@command.command("waypoints")
@click.argument("poses_csv", type=click.Path(dir_okay=False))
@_path_options
def waypoints(poses_csv, **options):
    """Follow the target poses of POSES_CSV, one row per waypoint (the solve format; open)."""
    model = load_model(options["model"])
    targets, _ = read_poses(poses_csv, model.ee_links)
    if len(targets) < 2:
        raise TinodeError(f"{poses_csv}: a path needs at least 2 waypoints, got {len(targets)}")
    _run(model, PathSpec(targets=targets, closed=False), options)


def _run_spec(spec_path, kind, options):

    model = load_model(options["model"])
    if kind not in shape_kinds(spec_path):
        raise TinodeError(f"{spec_path}: no [[{kind}]] table; is this a spec for `tinode path "
                          f"{'line' if kind == 'circle' else 'circle'}`?")
    _run(model, load_spec(spec_path, model.ee_links), options)


def _run(model, spec, o):

    check_output_path(o["output"])
    check_view(o["view"], o["output"])
    dev = use_device(o["device"])
    collision_solver, collision_solve = collision_settings(o["collision"], o["scene"], o["margin_mm"], o["geometry"],
                                                           o["srdf"])
    solver = IKSolver(model, backend=o["backend"], steps=o["steps"], method=o["method"], matmul=o["matmul"],
                      device=dev.arch, **collision_solver)
    locked = locked_joints(o["locks"], solver.robot)
    bounds = parse_bounds(o["bounds_text"], model.robot.n_ee)
    start = None
    if o["start_csv"] is not None:

        rows, lines = read_joints(o["start_csv"], model.joint_names)
        if len(rows) != 1:
            raise TinodeError(f"--start {o['start_csv']}: needs exactly one configuration, got {len(rows)}")
        start = rows[0]
        if not model.robot.within_limits(start):
            raise TinodeError(f"--start {o['start_csv']}:{lines[0]}: the configuration lies outside the joint limits")
    config = SolveConfig(tol_pos_mm=o["tol_pos_mm"], tol_rot_deg=o["tol_rot_deg"], max_iters=o["max_iters"],
                         latent_std=o["latent_std"], locked=locked, bounds=bounds, collision=collision_solve["collision"],
                         margin_mm=collision_solve["margin_mm"])
    res = plan_path(solver, spec, config, candidates=o["candidates"], max_step=o["max_step"],
                    refine=not o["no_refine"], seed=o["seed"], rounds=o["rounds"], choose=o["choose"], start=start,
                    scene=collision_solve["scene"])
    for note in solver.notes:
        click.echo(f"note: {note}", err=True)
    checked = solver.collision_check(collision_solve["collision"], collision_solve["scene"])[0] != "none"
    follows = sum(t["candidates"] for t in res.tries if t["source"] == "continuation")
    tried = f"{res.candidates - follows} candidates" + (
        f" and {follows} continuation{'s' if follows > 1 else ''}" if follows else "")
    counts = (f"{tried}: {len(res.accepted)} accepted, {res.rejected_step} rejected "
              f"for a step over {o['max_step']}, {res.rejected_error} for missing {o['tol_pos_mm']} mm / "
              f"{o['tol_rot_deg']} deg{'' if bounds is None else ' beyond --bounds'}"
              f"{' or a collision' if checked else ''} ({res.rejected_both} for both); "
              f"{res.raw_continuous} continuous raw")
    if res.joints is None:
        raise TinodeError(f"no candidate passed ({counts}"
                          + ("; with --start, a step over the limit includes the one from the start" if start is not None
                             else "")
                          + "); try more --candidates or --rounds, or a larger --max-step"
                          + (", and larger tolerances with --no-refine" if o["no_refine"] else ""))

    n_way, names = spec.waypoints, list(model.joint_names)
    if o["write_all"]:
        paths, (pos, rot) = res.accepted, res.accepted_errors
    else:
        paths, pos, rot = res.joints[None], res.pos_err_mm[None], res.rot_err_deg[None]
    columns = {"path": np.repeat(np.arange(len(paths)), n_way)} if o["write_all"] else {}
    columns["waypoint"] = np.tile(np.arange(n_way), len(paths))
    flat = paths.reshape(-1, len(names))
    columns.update({name: flat[:, j] for j, name in enumerate(names)})
    columns.update(pos_err_mm=pos.ravel(), rot_err_deg=rot.ravel())
    # Arrays keep a leading path axis only when --all asked for several paths.
    squeeze = (lambda a: a) if o["write_all"] else (lambda a: a[0])
    arrays = {"joints": squeeze(paths), "pos_err_mm": squeeze(pos), "rot_err_deg": squeeze(rot),
              "targets": spec.targets}
    attrs = {"joint_names": names, "ee_links": list(model.ee_links), "model": str(model.path),
             "closed": spec.closed, "max_step": o["max_step"], "seed": o["seed"]}
    write_output(o["output"], columns, arrays, attrs)

    t = res.timings
    click.echo(counts, err=True)
    click.echo(f"chosen: largest step {res.largest_step:.4f}, {n_way} waypoints"
               f"{' (closed)' if spec.closed else ''}", err=True)
    click.echo(format_errors("position", "mm", res.pos_err_mm), err=True)
    click.echo(format_errors("rotation", "deg", res.rot_err_deg), err=True)
    click.echo(f"time {t['total']:.3f} s (sample {t['sample']:.3f} s, refine {t['refine']:.3f} s), on {dev}", err=True)
    if o["plot"]:
        reached = model.robot.fk(res.joints)
        plot_path(o["plot"], spec.targets, reached, res.joints, names, model.ee_links,
                  title=f"{model.robot.name}: {n_way} waypoints, largest step {res.largest_step:.3f}")
    open_view(o["view"], o["output"], model, {**collision_solver, **collision_solve})
