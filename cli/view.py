"""`tinode view`: a solve or path result in a 3D viewer in the browser (the [view] extra)."""

from __future__ import annotations

import click

from .options import model_option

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
def command(result, model, host, port, no_open, meshes, package_dir):
    """Show RESULT, a `tinode solve` or `tinode path` output (.csv, .npz, .h5), in the browser.

    Solve results: a target selector, the target's solutions (one solid, the
    others translucent), their errors. Paths: the Cartesian curve, the robot
    moving along it (play, waypoint slider, speed), the joint curves and the
    largest joint step marked. The robot is drawn as capsules between its
    joint frames, or with its URDF's meshes given --meshes. Serves until
    Ctrl-C; the URL goes to stderr.
    """
    from ..modelfile import load_model
    from ..packages import parse_package_dirs, set_package_dirs
    from ..viewer import load_result

    set_package_dirs(parse_package_dirs(package_dir))
    ik = load_model(model)
    show(load_result(result, ik.joint_names), ik, host, port, no_open, meshes)


def show(result, model, host: str, port: int, no_open: bool, meshes=None) -> None:
    """Serve ``result`` until Ctrl-C, saying where on stderr (also what `solve --view` and `path --view` call)."""
    from ..viewer import Viewer

    viewer = Viewer(result, model, host=host, port=port, meshes=meshes)
    click.echo(f"viewer: {viewer.url} (Ctrl-C to stop)", err=True)
    if not no_open:
        import webbrowser
        webbrowser.open(viewer.url)
    viewer.serve()
