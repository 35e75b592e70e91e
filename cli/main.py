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

    ROBOT arguments take a built-in name (see `tinode robots`) or a URDF path.
    Poses are x, y, z [m] and a unit quaternion qw, qx, qy, qz in the base frame.
    """


def _register():
    from . import data, eval, export, fk, info, path, reach, robots, solve, train, tune, view
    for module in (robots, fk, solve, path, reach, view, data, train, tune, eval, info, export):
        cli.add_command(module.command)


_register()


def main(argv=None):
    """Console entry point."""
    return cli.main(args=argv, prog_name="tinode")


if __name__ == "__main__":
    sys.exit(main())
