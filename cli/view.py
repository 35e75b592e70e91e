"""`tinode view`: a solve or path result in a 3D viewer in the browser (the [view] extra)."""

from __future__ import annotations

import click

from .options import collision_options, collision_settings, model_option
from .showing import show

host_option = click.option("--host", default="127.0.0.1", show_default=True,
                           help="Address the viewer listens on (0.0.0.0: every interface).")
port_option = click.option("--port", type=click.IntRange(1, 65535), default=8080, show_default=True,
                           help="Port of the viewer.")
open_option = click.option("--no-open", is_flag=True, help="Do not open a browser tab.")


@click.command("view")
@click.argument("result", type=click.Path(dir_okay=False))
@model_option
@host_option
@port_option
@open_option
@click.option("--meshes", type=click.Path(file_okay=False, exists=True), default=None, metavar="DIR",
              help="Draw the URDF's visual meshes, found in DIR (their paths are relative to it; package:// too), "
                   "instead of capsules between the joints.")
@click.option("--package-dir", "package_dir", multiple=True, metavar="NAME=PATH",
              help="With --meshes: where ROS package NAME lies, for package:// mesh names (repeat for several) "
                   "[default: ROS_PACKAGE_PATH, AMENT_PREFIX_PATH, then DIR].")
@collision_options
def command(result, model, host, port, no_open, meshes, package_dir, collision, scene, margin_mm, geometry, srdf):
    """Show RESULT, a `tinode solve` or `tinode path` output (.csv, .npz, .h5), in the browser.

    Solve results: a target selector, the target's solutions (one solid, the
    others translucent), their errors. Paths: the Cartesian curve, the robot
    moving along it (play, waypoint slider, speed), the joint curves and the
    largest joint step marked. The robot is drawn as capsules between its
    joint frames, or with its URDF's meshes given --meshes. Serves until
    Ctrl-C; the URL goes to stderr.

    The --scene is drawn in the base frame. Where the robot has collision
    geometry (the model's, or --geometry's) a box draws it, ticked at first
    for a collision-checked solve; the links in collision in the shown
    configuration are drawn red, by the check --collision, --scene,
    --margin-mm and --srdf choose as for `tinode solve`, and their pairs
    listed with their distances.
    """
    from ..modelfile import load_model
    from ..packages import parse_package_dirs, set_package_dirs
    from ..viewer import load_result

    solver, solve = collision_settings(collision, scene, margin_mm, geometry, srdf)   # a bad file fails first
    set_package_dirs(parse_package_dirs(package_dir))
    ik = load_model(model)
    show(load_result(result, ik.joint_names), ik, host, port, no_open, meshes, **solver, **solve)
