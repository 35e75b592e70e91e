"""`tinode export`: an inference-only copy of a model file."""

from __future__ import annotations

import click


@click.command("export")
@click.argument("model", type=click.Path(dir_okay=False))
@click.argument("output", type=click.Path(dir_okay=False))
def command(model, output):
    """Copy MODEL to OUTPUT without its resume state (optimizer, raw weights).

    The copy loads like the original for solving and `tinode info`, at about
    a quarter of the size, but cannot continue training.
    """
    from ..modelfile import export_model

    path = export_model(model, output)
    click.echo(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)", err=True)
