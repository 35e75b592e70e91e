"""`tinode data`: draw (q, pose) training pairs into HDF5 shards."""

from __future__ import annotations

import click

from ..datasets.shards import shard_meta, write_dataset
from ..progress import Progress

from .options import base_option, ee_option, load_robot_file, robot_file_options


@click.command("data")
@click.argument("robot")
@ee_option
@base_option
@robot_file_options
@click.option("--samples", type=int, required=True, help="Number of (q, pose) pairs to draw.")
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False),
              help="Directory for the shards (created if missing).")
@click.option("--shard-size", type=int, default=262144, show_default=True, help="Pairs per shard.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Shard i draws from numpy default_rng([seed, i]).")
@click.option("--dtype", default="float32", show_default=True, metavar="float32|float64",
              help="Storage precision.")
def command(robot, ee, base, xacro_arg, package_dir, samples, output, shard_size, seed, dtype):
    """Draw training pairs of ROBOT into HDF5 shards (for `tinode train --data`).

    Writes --samples joint configurations, uniform within the limits, and their
    end-effector poses into OUTPUT as shard-00000.h5, shard-00001.h5, ... Shard
    i is drawn from seed (SEED, i), so shards can be regenerated one by one.
    """
    bot = load_robot_file(robot, ee, base, xacro_arg, package_dir)
    progress = Progress()

    def report(done: int, total: int) -> None:
        progress.status(f"{Progress.bar(done / total)} {done:,}/{total:,} samples", force=done == total)

    paths = write_dataset(output, bot.uniform, bot.chain, shard_meta(bot), samples, shard_size, seed, dtype,
                          progress=report)
    progress.close()
    progress.line(f"wrote {samples:,} samples of {bot.name} in {len(paths)} shard(s) to {output}")
