"""`tinode robots`: the built-in robots, their joints and end effectors."""

from __future__ import annotations

import click

from ..robot import load_robot
from ..robots import builtin, names


@click.command("robots")
@click.option("--joints", is_flag=True, help="Also list every joint with its limits.")
def command(joints):
    """List the built-in robots (and whether a trained model ships with each)."""
    for name in names():
        spec = builtin(name)
        robot = load_robot(name)
        model = "model: yes" if spec.model_path else "model: none"
        click.echo(f"{name:8s} {robot.dof:2d} joints  base {robot.base}  ee {', '.join(robot.ee_links)}  "
                   f"{model}  {spec.description}")
        if joints:
            for n, t, lo, hi in zip(robot.joint_names, robot.joint_types, robot.lower, robot.upper):
                click.echo(f"    {n:22s} {t:9s} [{lo:+.4f}, {hi:+.4f}]")
