"""`tinode fk`: end-effector poses of joint configurations from a CSV."""

from __future__ import annotations

import click
import numpy as np

from ..jobs import job_device, run_job
from ..resultfiles import check_output_path, write_chunks
from ..sources import Source
from ..workers import FKWorker, pose_columns_of

from .options import base_option, device_option, ee_option, load_robot_file, robot_file_options, use_device


@click.command("fk")
@click.argument("robot")
@click.argument("joints", type=click.Path(dir_okay=False))
@ee_option
@base_option
@robot_file_options
@click.option("-o", "--output", type=click.Path(dir_okay=False),
              help="Write .csv, .npz or .h5 here (by extension); default CSV on stdout.")
@click.option("--chunk", type=click.IntRange(min=1), default=100_000, show_default=True,
              help="Configurations computed at a time: memory stays bounded whatever the input's size.")
@click.option("--resume", is_flag=True,
              help="Continue a killed run of the same command from its last finished chunk (needs -o).")
@device_option
def command(robot, joints, ee, base, xacro_arg, package_dir, output, chunk, resume, device):
    """Forward kinematics: poses of the configurations in JOINTS (.csv, .npz or .h5).

    A JOINTS CSV has a header of joint names (any order, see `tinode robots
    --joints`), one configuration per row, radians (metres for prismatic). An
    .npz or .h5 holds an array `joints` of shape (..., dof), in the robot's
    joint order or in that of its `joint_names` (as `tinode solve` writes it).
    The output has columns x,y,z,qw,qx,qy,qz, or LINK.x,...,LINK.qz per end
    effector when there are several (arrays: `poses`, (N, n_ee, 7)). Joint
    values outside their limits are computed anyway, with a warning on stderr.
    """
    check_output_path(output)
    dev = use_device(device)
    bot = load_robot_file(robot, ee, base, xacro_arg, package_dir)
    source = Source(joints, "joints", bot.joint_names)
    outside = OutsideLimits(bot)

    def inputs(c):
        outside.check(c)
        return {"joints": c.values}

    worker = FKWorker(bot, dev)
    attrs = {"joint_names": list(bot.joint_names), "ee_links": list(bot.ee_links)}
    manifest = {"command": "fk", "robot": robot, "ee": list(ee), "base": base, "device": job_device(dev),
                **({"xacro_args": list(xacro_arg)} if xacro_arg else {})}
    columns = pose_columns_of(bot.ee_links)
    run_job(source, inputs, worker, output, lambda out, chunks: write_chunks(out, chunks, attrs, columns),
            manifest, chunk=chunk,
            resume=resume, label="configurations")
    outside.report()


class OutsideLimits:
    """Counts rows with a joint outside its limits, chunk by chunk; one stderr line names the first."""

    def __init__(self, robot):
        self.robot, self.rows, self.first = robot, 0, None

    def check(self, chunk) -> None:
        q, robot = chunk.values, self.robot
        low, high = q < robot.lower - 1e-12, q > robot.upper + 1e-12
        bad = np.argwhere(low | high)
        if bad.size == 0:
            return
        self.rows += len(np.unique(bad[:, 0]))
        if self.first is None:
            r, j = bad[0]
            side = f"< lower {robot.lower[j]}" if low[r, j] else f"> upper {robot.upper[j]}"
            self.first = f"{chunk.where(r)}: {robot.joint_names[j]} = {q[r, j]} {side}"

    def report(self) -> None:
        if self.first is not None:
            click.echo(f"warning: {self.first} ({self.rows} row(s) outside the limits; computed anyway)", err=True)
