"""`tinode export`: an inference-only copy of a model file."""

from __future__ import annotations

import click

from ..modelfile import export_model


@click.command("export")
@click.argument("model", type=click.Path(dir_okay=False))
@click.argument("output", type=click.Path(dir_okay=False))
@click.option("--start-flow", type=click.Path(dir_okay=False), default=None, metavar="FILE",
              help="Carry the flow of this model file (same robot, any split, e.g. a smaller --width) "
                   "to draw refinement starts: `tinode solve` then samples its starts from it.")
def command(model, output, start_flow):
    """Copy MODEL to OUTPUT without its resume state (optimizer, raw weights).

    The copy loads like the original for solving and `tinode info`, at about
    a quarter of the size, but cannot continue training. With --start-flow
    it also carries a second, cheaper flow for refinement starts; raw output
    and paths keep MODEL's own.
    """
    path = export_model(model, output, start_flow=start_flow)
    click.echo(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)", err=True)
