"""`tinode collisions`: a robot's collision geometry and which link pairs are checked, and why."""

from __future__ import annotations

from pathlib import Path

import click

from ..atomic import write_text_atomic
from ..collision import SHAPE_NAMES, build_collision_model, to_srdf
from ..errors import TinodeError

from .options import base_option, ee_option, load_robot_file, robot_file_options

# One letter per matrix cell: the reason a pair is left out, or that it is checked.
_CELL = {"checked": "x", "body": "=", "adjacent": "A", "default": "D", "always": "W", "srdf": "S",
         "mjcf-parent": "M", "mjcf-exclude": "M", "mjcf-contype": "M"}


@click.command("collisions")
@click.argument("robot")
@ee_option
@base_option
@click.option("--srdf", type=click.Path(dir_okay=False), default=None,
              help="Also leave out the pairs this SRDF's <disable_collisions> name.")
@click.option("--srdf-only", is_flag=True, help="Leave out only adjacent links and the --srdf pairs (no sampling).")
@click.option("--write-srdf", type=click.Path(dir_okay=False), default=None, metavar="FILE",
              help="Write the left-out pairs as an SRDF (MoveIt's reasons: Adjacent, Default, Always, User).")
@click.option("--list", "as_list", is_flag=True, help="List every link pair with its status instead of a matrix.")
@robot_file_options
def command(robot, ee, base, srdf, srdf_only, write_srdf, as_list, xacro_arg, package_dir):
    """Show ROBOT's collision model (a built-in name or a URDF with <collision> elements).

    Pairs of links on one rigid body (fixed joints merged) are never checked;
    links joined by one joint (A), pairs in contact at the zero configuration
    (D) and pairs in contact in at least 95 % of random configurations (W) are
    left out, as MoveIt's setup assistant does, and so are pairs an --srdf
    names (S) or an MJCF excludes (M: its parent filter, <exclude> and
    contype/conaffinity). Every other pair (x) is checked by solves.
    """
    if srdf_only and srdf is None:
        raise TinodeError("--srdf-only: needs --srdf FILE")
    r = load_robot_file(robot, ee, base, xacro_arg, package_dir)
    base_dir = Path(robot).parent if Path(robot).is_file() else None
    model = build_collision_model(r, where=robot, base_dir=base_dir, srdf=srdf, srdf_only=srdf_only)
    if model is None:
        raise TinodeError(f"{robot}: no <collision> elements: nothing to check (give a URDF with collision geometry)")
    click.echo(f"{r.name}: {model.summary()}")
    for link, why in model.unchecked:
        click.echo(f"  unchecked  {link}: {why}")
    for g, (link, shape) in enumerate(zip(model.geom_link, model.geom_type)):
        size = ", ".join(f"{v:g}" for v in model.geom_size[g][: 1 if shape == 0 else 2 if shape != 2 else 3])
        click.echo(f"  {model.links[link]:28s} {SHAPE_NAMES[int(shape)]:8s} {size}")
    status = {}
    for a, b, why in model.disabled:
        status[(a, b)] = status[(b, a)] = why
    for a, b in model.pairs:
        la, lb = model.links[a], model.links[b]
        status[(la, lb)] = status[(lb, la)] = "checked"
    links = model.links

    def cell(a, b):
        if a == b or model.link_joint[links.index(a)] == model.link_joint[links.index(b)]:
            return "body"
        return status.get((a, b), "checked")

    if as_list:
        for i, a in enumerate(links):
            for b in links[i + 1:]:
                click.echo(f"{a:28s} {b:28s} {cell(a, b)}")
    else:
        click.echo("x checked, = never move against each other (fixed together, or no joint the robot moves between them), A adjacent, D in contact at zero, W in contact in >= 95 % "
                   "of random configurations, S the SRDF's, M the MJCF's")
        width = max(len(link) for link in links)
        for i, a in enumerate(links):
            row = "".join(_CELL[cell(a, b)] for b in links)
            click.echo(f"{i:3d} {a:{width}s} {row}")
    if write_srdf is not None:
        write_text_atomic(write_srdf, to_srdf(model, r.name))
        click.echo(f"wrote {write_srdf} ({len(model.disabled)} pairs left out)", err=True)
