"""The ``tinode`` command group.

Each command lives in its own module and is registered here. Errors a user
can fix (``TinodeError``, bad options) print one line and exit non-zero, a
``SettingError`` under the name of the option that set it;
Ctrl-C exits 130 after the command has saved what it must.
"""

from __future__ import annotations

import sys

import click

from ..errors import SettingError, TinodeError
from .options import option_for


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except SettingError as exc:  # the library names its setting; the user gave an option
            click.echo(f"error: {option_for(exc.setting)}: {exc.message}", err=True)
            ctx.exit(1)
        except TinodeError as exc:
            click.echo(f"error: {exc}", err=True)
            ctx.exit(1)
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            ctx.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="tinode")
def cli():
    """tinode: batch inverse kinematics with a conditional normalizing flow (NODE IK).

    ROBOT arguments take a built-in name (see `tinode robots`) or a robot description: a URDF, an MJCF
    file (MuJoCo's XML) or a .xacro file (docs/robots.md).
    Poses are x, y, z [m] and a unit quaternion qw, qx, qy, qz in the base frame.
    """


def _register():
    from . import collisions, data, eval, export, fk, info, path, reach, robots, solve, track, train, tune, view
    for module in (robots, fk, solve, track, path, reach, view, collisions, data, train, tune, eval, info, export):
        cli.add_command(module.command)


_register()


def main(argv=None):
    """Console entry point: runs the command, then ends the process (:func:`_quick_exit`)."""
    try:
        cli.main(args=argv, prog_name="tinode")
        code = 0
    except SystemExit as exc:
        code = exc.code
    if code is None:
        code = 0
    elif not isinstance(code, int):
        click.echo(code, err=True)
        code = 1
    _quick_exit(code)


def _quick_exit(code: int) -> None:
    """End the process without the interpreter's teardown, which took about 0.4 s of every command
    (unloading torch and Taichi; `tinode solve` of one pose, warm cache, five alternating pairs of
    fresh processes, 2026-12-18 08:13Z, the 2-core AMD VM, nothing else running: median 3.73 s
    against 4.15 s; docs/latency.md). What the teardown would have done that matters is done first: Taichi's
    reset writes the kernels this process compiled into its offline cache, logging and the
    standard streams are flushed. Every output file was already closed and renamed into place
    by the command. A process that started others (Ray, torch.distributed, multiprocessing)
    takes the normal exit, whose handlers stop them."""
    import logging
    import os

    started_others = "ray" in sys.modules or (
        "multiprocessing" in sys.modules and bool(sys.modules["multiprocessing"].active_children()))
    if "torch" in sys.modules:
        dist = sys.modules["torch"].distributed
        started_others = started_others or (dist.is_available() and dist.is_initialized())
    if started_others:
        sys.exit(code)
    if "taichi" in sys.modules:
        sys.modules["taichi"].reset()
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (`tinode ... | head`): nothing more to say
            pass
    os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
