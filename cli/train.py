"""`tinode train`: train a model for a robot (new run or --resume), on one process or under torchrun."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from ..integrators import METHODS
from ..distill import START_FLOW_SHARE
from ..errors import TinodeError
from ..packages import parse_package_dirs, set_package_dirs
from ..settings import TrainSettings
from ..xacrofile import parse_xacro_args
from .options import base_option, device_errors, device_option, ee_option, robot_file_options

_DEFAULTS = {f.name: f.default for f in dataclasses.fields(TrainSettings)}


def _opt(name: str, type_, text: str, metavar: str | None = None):
    """A settings option with no click default (None = not given), its default named in the help."""
    setting = name.lstrip("-").replace("-", "_")
    default = _DEFAULTS.get(setting)
    shown = f" [default: {default}]" if default is not None else ""
    return click.option(name, setting, type=type_, default=None, metavar=metavar, help=text + shown)


@click.command("train")
@click.argument("robot")
@ee_option
@base_option
@robot_file_options
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Model file to write (checkpoints and the final model), e.g. panda.tinode.")
@_opt("--objective", str, "Training objective: fm (flow matching) or ml (maximum likelihood).", "fm|ml")
@_opt("--width", int, "Hidden units per layer.")
@_opt("--depth", int, "Hidden layers.")
@_opt("--activation", str, "Activation between layers: silu or tanh.", "silu|tanh")
@click.option("--batch", type=int, default=None, help="Samples per step (per rank). [default: 4096 for fm, "
                                                      "1024 for ml]")
@_opt("--lr", float, "Peak learning rate (AdamW).")
@_opt("--lr-floor", float, "Final learning rate as a fraction of --lr (cosine decay over the budget).")
@_opt("--warmup", int, "Linear learning-rate warm-up steps.")
@_opt("--weight-decay", float, "AdamW weight decay.")
@_opt("--clip", float, "Gradient-norm clipping threshold (0: off).")
@_opt("--ema", float, "Decay of the weight average used for validation and the saved model (0: off).")
@click.option("--steps", type=int, default=None, help="Budget in optimizer steps.")
@click.option("--time", "time_text", default=None, metavar="DURATION",
              help="Budget in wall time, e.g. 90s, 20m, 1h30m; the schedule follows elapsed/budget.")
@_opt("--seed", int, "Seed of the initialisation and the data stream (each rank adds its own offset).")
@_opt("--time-sampling", str, "fm: distribution of t.", "uniform|logit-normal")
@_opt("--ml-steps", int, "ml: integration steps of the likelihood.")
@_opt("--ml-method", str, "ml: integrator.", "|".join(METHODS))
@_opt("--trace", str, "ml: divergence by the Hutchinson estimator or exactly.", "hutchinson|exact")
@_opt("--probe", str, "ml: Hutchinson probe distribution.", "rademacher|gaussian")
@_opt("--chunk", int, "On-the-fly data: samples drawn per FK launch (and per --cache shard).")
@_opt("--val-every", str, "Validation interval: steps (500) or time (2m); 0: only at the end.", "N|DURATION")
@_opt("--checkpoint-every", str, "Checkpoint interval: steps or time; 0: only at the end.", "N|DURATION")
@_opt("--val-targets", int, "Held-out validation targets.")
@_opt("--val-seed", int, "Seed of the validation targets (independent of --seed).")
@_opt("--val-steps", int, "Euler steps when sampling for validation.")
@_opt("--wrist", str, "Split of the flow along the chain: auto (a 3-joint wrist factor per end effector where "
      "the kinematics allow, docs/training.md), 0 (one flow over all joints) or a wrist joint count.", "auto|0|K")
@click.option("--collision-free/--any-configuration", "collision_free", default=None,
              help="Train on configurations free of self-collision only (the URDF's <collision> geometry), so raw "
                   "samples are mostly free. [default: any configuration]")
@click.option("--arms/--no-arms", "arms", default=None,
              help="With several end effectors: a factor per end effector below the joints they share, "
                   "conditioned on its target seen from there. [default: arms]")
@_opt("--reach", str, "A factor of the joints just above each wrist, conditioned on the target seen from the "
      "link above them: auto (three joints wherever they fit), 0 (none) or a joint count (docs/training.md).",
      "auto|0|K")
@click.option("--fold/--no-fold", "fold", default=None,
              help="Fold joints wider than a full turn to one turn for the flow. [default: fold]")
@_opt("--wrist-condition", str, "What a wrist factor sees of its target from its base link: the rotation, "
      "the whole pose (lets it pick the branch an offset wrist needs), or auto: the pose where the wrist's axes "
      "miss a common point, the rotation for a spherical wrist (docs/training.md).", "auto|rotation|pose")
@click.option("--wrist-point/--no-wrist-point", "wrist_point", default=None,
              help="The factors above the wrists also see where each target puts its end effector's last joint "
                   "(the wrist centre of a spherical wrist). [default: wrist-point]")
@_opt("--frame-noise", float, "Training: std of the noise on the joints that place each factor's frame, "
      "a fraction of the joint's half range (0: exact teacher forcing).")
@_opt("--wrist-shift", float, "Training, for a wrist that sees the pose: std in metres of a random shift of the "
      "frame it sees its target from, so that it uses the position only as far as the joints above it place "
      "that frame at sampling (0: exact teacher forcing). [default: 5 % of the robot's reach]", "METRES")
@_opt("--distill", str, "Train on this model's own samples, each paired with the latent it came from (a built-in "
      "name or a .tinode file of the same robot): a smaller flow learns where the model sends each latent, "
      "e.g. a start flow (docs/training.md, \"Distilled start flows\").", "MODEL")
@_opt("--distill-pairs", int, "With --distill: pairs drawn from the model, once, at the start of the run (and "
      "again on --resume).")
@click.option("--start-flow/--no-start-flow", "start_flow", default=None,
              help="End with a start flow: a small flow distilled from the trained one, stored in the same "
                   "file, that draws a solve's refinement starts (several times cheaper than the full flow). "
                   f"With --time it takes the last {100 * START_FLOW_SHARE:.0f} % of the budget (docs/training.md, "
                   "\"The start flow at the end of training\"). [default: start-flow, except for --distill runs; "
                   "a resumed run keeps its own]")
@click.option("--reuse", type=click.Path(dir_okay=False), default=None,
              help="New run: copy from this model the factors that are the same here (joints, condition, network) "
                   "and keep them fixed; only the others train (e.g. one factor with another recipe).")
@click.option("--data", type=click.Path(), default=None,
              help="Train on the shards in this directory (see `tinode data`) instead of fresh samples.")
@click.option("--cache", type=click.Path(file_okay=False), default=None,
              help="With fresh samples: also write them as shards into this directory.")
@click.option("--resume", type=click.Path(dir_okay=False), default=None,
              help="Continue the run saved in this model file (a larger --steps/--time extends it).")
@device_option
@click.option("--threads", type=int, default=None, help="CPU threads for torch.")
def command(robot, ee, base, xacro_arg, package_dir, output, time_text, data, cache, resume, reuse, device, threads,
            start_flow, **options):
    """Train a conditional CNF for ROBOT and save it as a .tinode model file.

    ROBOT is a built-in name or a URDF, MJCF (.xml) or xacro (.xacro) file
    (docs/robots.md). A budget (--steps and/or --time)
    is needed for a new run. Progress goes to stderr with a validation line
    at intervals: median raw IK error (mm, full-angle degrees) on held-out
    targets at latent std 1.0 and 0.5. Checkpoints are written atomically at
    intervals, at the end, and on Ctrl-C (exit 130). For data-parallel
    training run `torchrun --nproc_per_node K -m tinode.cli train ...`: with
    --device cuda or auto each rank trains on its own GPU (rank i on GPU i of
    its node), and a node with fewer GPUs than ranks is an error.
    """
    from ..train import train_model  # torch: not for --help

    # What the library refuses too, said here in the options' words.
    out = Path(output)
    if not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise TinodeError(f"-o {output}: directory {out.parent} does not exist")
    if data is not None and cache is not None:
        raise TinodeError("--cache saves freshly drawn samples; it cannot be combined with --data")
    if options.get("distill") is not None and (data is not None or cache is not None):
        raise TinodeError(f"--distill trains on the model's samples; it cannot be combined with "
                          f"{'--data' if data is not None else '--cache'}")
    if resume is None and options.get("steps") is None and time_text is None:
        raise TinodeError("no training budget: give --steps N and/or --time DURATION (e.g. 20m)")
    if reuse is not None and resume is not None:
        raise TinodeError("--reuse: a resumed run keeps the factors it reused; give --reuse to a new run only")
    set_package_dirs(parse_package_dirs(package_dir))
    with device_errors(device):
        train_model(robot, output, time_s=time_text, resume=resume, reuse=reuse, data=data, cache=cache,
                    start_flow=start_flow, device=device, threads=threads, ee=list(ee) or None, base=base,
                    xacro_args=parse_xacro_args(xacro_arg), **options)
