"""`tinode fk`: end-effector poses of joint configurations from a CSV."""

from __future__ import annotations

import click
import numpy as np

from .options import base_option, ee_option


@click.command("fk")
@click.argument("robot")
@click.argument("joints_csv", type=click.Path(dir_okay=False))
@ee_option
@base_option
@click.option("-o", "--output", type=click.Path(dir_okay=False),
              help="Write the poses CSV here (default: stdout).")
def command(robot, joints_csv, ee, base, output):
    """Forward kinematics: poses of the configurations in JOINTS_CSV.

    JOINTS_CSV has a header of joint names (any order, see `tinode robots
    --joints`), one configuration per row, radians (metres for prismatic).
    The output has columns x,y,z,qw,qx,qy,qz, or LINK.x,...,LINK.qz per end
    effector when there are several. Joint values outside their limits are
    computed anyway, with a warning on stderr.
    """
    from ..robot import load_robot
    from ..tables import pose_columns, read_joints, write_csv

    bot = load_robot(robot, ee=ee or None, base=base)
    q, lines = read_joints(joints_csv, bot.joint_names)
    warn_outside_limits(bot, q, lines, joints_csv)
    poses = bot.fk(q)
    header = pose_columns(bot.ee_links, prefixed=bot.n_ee > 1)
    write_csv(output, header, list(poses.reshape(len(q), -1).T))


def warn_outside_limits(robot, q: np.ndarray, lines, path) -> None:
    """One stderr line when rows of ``q`` leave the joint limits, naming the first offender."""
    low, high = q < robot.lower - 1e-12, q > robot.upper + 1e-12
    bad = np.argwhere(low | high)
    if bad.size == 0:
        return
    r, j = bad[0]
    side = f"< lower {robot.lower[j]}" if low[r, j] else f"> upper {robot.upper[j]}"
    rows = len(np.unique(bad[:, 0]))
    click.echo(f"warning: {path}:{lines[r]}: {robot.joint_names[j]} = {q[r, j]} {side} "
               f"({rows} row(s) outside the limits; computed anyway)", err=True)
