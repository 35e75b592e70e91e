"""Serving a result in the browser viewer: what `tinode view`, `solve --view` and `path --view` share.

Its own module so that cli/options.py (``open_view``) and cli/view.py (which takes options from
options.py) both import it, and neither imports the other.
"""

from __future__ import annotations

import webbrowser

import click


def show(result, model, host: str, port: int, no_open: bool, meshes=None, **collision) -> None:
    """Serve ``result`` until Ctrl-C, saying where (and what the collision check noted) on stderr.

    Args:
        result: a :class:`tinode.viewer.Result`; model: the IKModel it is for.
        host, port: where the viewer listens; no_open: do not open a browser tab.
        meshes: draw the URDF's visual meshes found in this directory.
        collision: the viewer's scene and collision settings (scene, collision, margin_mm, geometry, srdf:
            :class:`tinode.viewer.Viewer`).
    """
    from ..viewer import Viewer

    viewer = Viewer(result, model, host=host, port=port, meshes=meshes, **collision)
    for note in viewer.notes:
        click.echo(f"note: {note}", err=True)
    click.echo(f"viewer: {viewer.url} (Ctrl-C to stop)", err=True)
    if not no_open:
        webbrowser.open(viewer.url)
    viewer.serve()
