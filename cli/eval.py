"""`tinode eval`: measure a model with the NODE IK protocol."""

from __future__ import annotations

import json

import click

from ..atomic import write_text_atomic
from ..errors import TinodeError
from ..evaluate import evaluate, markdown
from ..integrators import METHODS
from ..modelfile import load_model, read_model_file, save_model
from ..plots import plot_error_histograms
from .options import backend_option, collision_settings, device_option, matmul_option, model_option, use_device


def _eval_collision_options(f):
    """--collision (default none here: the NODE IK protocol), --scene, --geometry."""
    for option in reversed([
        click.option("--collision", type=click.Choice(("self", "scene", "none")), default="none", show_default=True,
                     help="Also measure collision-freedom: targets from free configurations, the share of free raw "
                          "samples, and a solve whose solutions must be free."),
        click.option("--scene", type=click.Path(dir_okay=False), default=None,
                     help="Obstacles (a scene TOML, docs/collisions.md) for --collision scene."),
        click.option("--geometry", type=click.Path(dir_okay=False), default=None, metavar="URDF",
                     help="Collision geometry from this URDF instead of the model's."),
    ]):
        f = option(f)
    return f


@click.command("eval")
@model_option
@click.option("--targets", type=click.IntRange(min=1), default=1000, show_default=True,
              help="Targets: FK of seeded uniform configurations.")
@click.option("--samples", type=click.IntRange(min=2), default=250, show_default=True,
              help="Raw solutions per target.")
@click.option("--latent-std", type=click.FloatRange(min=0, min_open=True), default=0.5, show_default=True,
              help="Latent spread of the raw solutions.")
@click.option("--steps", type=click.IntRange(min=1), default=None,
              help="Integration steps of every factor [default: the model's own per factor, `tinode tune`; 8 if it has none].")
@click.option("--method", type=click.Choice(tuple(METHODS)), default=None,
              help="Integration method of every factor [default: the model's own per factor; rk4 if it has none].")
@backend_option
@matmul_option
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds the targets and latents.")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Write every figure as JSON.")
@click.option("--plot", type=click.Path(dir_okay=False), help="Histograms of the raw errors (PNG).")
@click.option("--save", is_flag=True,
              help="Store the summary in the model file's metrics (the solver sizes its first "
                   "round of refinement starts from the measured exact rate of the flow that draws "
                   "them: the start flow's own where the model carries one).")
@_eval_collision_options
@device_option
def command(model, targets, samples, latent_std, steps, method, backend, matmul, seed, json_path, plot, save, collision,
            scene, geometry, device):
    """Raw errors, refinement, diversity and speed of a model, as a markdown table.

    Reports raw (unrefined) position and rotation errors (mean, median, p90,
    p98; rotation as the full geodesic angle, and the half angle NODE IK's own
    scripts print, labelled), the share within 1 mm / 1 deg and 10 mm / 10 deg,
    the exact rate and iterations of refinement from the flow's starts and from
    uniform random starts, the diversity of the solutions, the parameter count
    and the time per 1000 raw and per 1000 exact solutions.
    """
    dev = use_device(device)
    ik = load_model(model)
    solver_checks, solve_checks = collision_settings(collision, scene, 0.0, geometry, None)
    if save and collision != "none":
        raise TinodeError("--save: stores the NODE IK protocol's figures; run it without --collision")
    report = evaluate(ik, targets=targets, samples=samples, latent_std=latent_std, steps=steps, method=method,
                      seed=seed, backend=backend, matmul=matmul, device=dev.arch, collision=collision,
                      scene=solve_checks["scene"], geometry=solver_checks["geometry"],
                      progress=lambda msg: click.echo(f"eval: {msg}", err=True))
    pos, rot = report.pop("_pos_mm"), report.pop("_rot_deg")
    for private in [key for key in report if key.startswith("_")]:
        del report[private]
    click.echo(markdown(report))
    if json_path:
        write_text_atomic(json_path, json.dumps(report, indent=2) + "\n")
    if plot:
        plot_error_histograms(plot, pos, rot, title=f"{ik.robot.name}: {targets} x {samples} raw solutions, "
                                                    f"latent std {latent_std}")
    if save:
        data = read_model_file(ik.path)
        data["metrics"] = {**data.get("metrics", {}), "eval": report,
                           "refined_exact_rate": report["refined"]["flow_starts"]["exact_rate"],
                           "start_exact_rate": report["refined"]["flow_solve_starts"]["exact_rate"]}
        start = report["refined"].get("start_flow_starts")
        if start:
            # Kept with the start flow, so a new one (`tinode export --start-flow`) comes without it.
            data["start_flow"]["metrics"] = {"eval": start, "start_exact_rate": start["exact_rate"]}
        save_model(ik.path, data)
        click.echo(f"eval: saved the summary into {ik.path}", err=True)
