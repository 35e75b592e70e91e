"""The options that set a :class:`tinode.config.SolveConfig`, their defaults read from it."""

from __future__ import annotations

import click

from ..config import DEFAULTS


def tolerance_options(per: str, iterations: bool = True):
    """--tol-pos-mm, --tol-rot-deg (and --max-iters): what every ``per`` (a start, a waypoint)
    must meet, and its refinement iterations."""
    options = [
        click.option("--tol-pos-mm", type=click.FloatRange(min=0, min_open=True), default=DEFAULTS.tol_pos_mm,
                     show_default=True, help=f"Success threshold on position error, every {per}."),
        click.option("--tol-rot-deg", type=click.FloatRange(min=0, min_open=True), default=DEFAULTS.tol_rot_deg,
                     show_default=True, help=f"Success threshold on rotation error (full geodesic angle), every {per}."),
    ]
    if iterations:
        options.append(click.option("--max-iters", type=click.IntRange(min=1), default=DEFAULTS.max_iters,
                                    show_default=True, help=f"Refinement iterations per {per}."))

    def decorate(f):
        for option in reversed(options):
            f = option(f)
        return f
    return decorate
