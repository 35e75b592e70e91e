"""`tinode tune`: measure a model's raw integrator per factor and store it in the model file."""

from __future__ import annotations

import click

from ..chainflow import ChainSampler
from ..integration import LATENT_STD, cost, draw, name, tune
from ..modelfile import load_model, read_model_file, save_model

from .options import backend_option, device_option, use_device


@click.command("tune")
@click.argument("model", type=click.Path(exists=True, dir_okay=False))
@click.option("--targets", type=click.IntRange(min=10), default=1000, show_default=True,
              help="Targets to measure on: FK of uniform configurations drawn from --seed.")
@click.option("--seed", type=int, default=None,
              help="Seeds the targets and latents [default: the model's training validation seed].")
@backend_option
@device_option
def command(model, targets, seed, backend, device):
    """Choose the integrator of MODEL's raw samples, factor by factor, and save it into MODEL.

    For each factor in turn it measures the median raw error (position and
    rotation, the mean over end effectors, latent std 0.5) with each candidate method
    and step count (Euler 8-128, midpoint 8-32, RK4 8-32), the other factors
    at their choice so far, and keeps the cheapest within 2 % of the best.
    Raw output (`tinode solve --no-refine`, `tinode path --no-refine`,
    `tinode eval`) then uses it unless --method/--steps say otherwise.
    Training measures it at its end; this is for models trained before, or
    to measure again on other targets.
    """
    dev = use_device(device)
    ik = load_model(model)
    if seed is None:
        seed = int(ik.training.get("settings", {}).get("val_seed", 20261212))
    sampler = ChainSampler(ik.robot, ik.space, ik.flow.to(dev.torch), backend=backend, device=dev.torch)
    poses, z = draw(ik.robot, targets, seed, LATENT_STD)
    integrator, record = tune(sampler, poses, z, progress=lambda msg: click.echo(f"tune: {msg}", err=True))
    record = {**record, "seed": seed, "latent_std": LATENT_STD}
    start, chosen = record["untuned"], record["chosen"]
    n = len(ik.factors)
    click.echo(f"{name(integrator)}: raw median {chosen['position_mm']:.2f} mm {chosen['rotation_deg']:.2f} deg, "
               f"{cost(integrator, n)} network evaluations per sample (before: {start['integrator']}, "
               f"{start['position_mm']:.2f} mm {start['rotation_deg']:.2f} deg)")
    data = read_model_file(ik.path)
    data["metrics"] = {**data.get("metrics", {}), "raw_integrator": record}
    save_model(ik.path, data)
    click.echo(f"tune: saved into {ik.path}", err=True)
