"""The ``tinode`` command group.

Each command lives in its own module, named in :data:`VERBS` and imported only when that command
runs (or its own ``--help`` is asked for): ``tinode --help`` lists the commands from the table
without loading any, so it needs click alone. Errors a user can fix (``TinodeError``, bad options)
print one line and exit non-zero, a ``SettingError`` under the name of the option that set it;
Ctrl-C exits 130 after the command has saved what it must.
"""

from __future__ import annotations

import importlib
import os
import sys

import click

from ..errors import SettingError, TinodeError

# Each command: (its module in tinode.cli, which defines ``command``; its one line in `tinode --help`,
# the start of the command's own help, which tests/test_imports.py checks).
VERBS = {
    "robots": ("robots", "List the built-in robots"),
    "fk": ("fk", "Forward kinematics: poses of the configurations in JOINTS"),
    "solve": ("solve", "Solve IK for every target pose in POSES"),
    "track": ("track", "Answer poses read line by line from stdin"),
    "path": ("path", "Joint trajectories for Cartesian end-effector paths"),
    "reach": ("reach", "Which poses of the workspace have exact IK solutions"),
    "view": ("view", "Show RESULT, a `tinode solve` or `tinode path` output"),
    "collisions": ("collisions", "Show ROBOT's collision model"),
    "data": ("data", "Draw training pairs of ROBOT into HDF5 shards"),
    "train": ("train", "Train a conditional CNF for ROBOT"),
    "tune": ("tune", "Choose the integrator of MODEL's raw samples, factor by factor"),
    "eval": ("eval", "Raw errors, refinement, diversity and speed of a model"),
    "info": ("info", "Describe MODEL (a .tinode file or a built-in robot's model)"),
    "export": ("export", "Copy MODEL to OUTPUT without its resume state"),
}


# Library settings whose option is not simply "--" + the name with dashes.
_OPTIONS = {"time_s": "--time"}


def option_for(setting: str) -> str:
    """The option that sets a library setting ('width' -> '--width', 'time_s' -> '--time')."""
    return _OPTIONS.get(setting, "--" + setting.replace("_", "-"))


class _Group(click.Group):
    """The group: commands loaded from :data:`VERBS` on first use; one-line errors."""

    def list_commands(self, ctx):
        return sorted(VERBS)

    def get_command(self, ctx, name):
        if name not in VERBS:
            return None
        if name not in self.commands:
            self.add_command(importlib.import_module(f".{VERBS[name][0]}", __package__).command, name)
        return self.commands[name]

    def format_commands(self, ctx, formatter):
        # The table's lines, so that listing the commands imports none of them.
        with formatter.section("Commands"):
            formatter.write_dl([(name, VERBS[name][1] + ".") for name in self.list_commands(ctx)])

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
    (unloading torch and Taichi; docs/history.md, "Start-up of one process"). What the teardown would have done that matters is done first: Taichi's
    reset writes the kernels this process compiled into its offline cache, logging and the
    standard streams are flushed. Every output file was already closed and renamed into place
    by the command. A process that started others (Ray, torch.distributed, multiprocessing)
    takes the normal exit, whose handlers stop them."""
    started_others = "ray" in sys.modules or (
        "multiprocessing" in sys.modules and bool(sys.modules["multiprocessing"].active_children()))
    if "torch" in sys.modules:
        dist = sys.modules["torch"].distributed
        started_others = started_others or (dist.is_available() and dist.is_initialized())
    if started_others:
        sys.exit(code)
    if "taichi" in sys.modules:
        sys.modules["taichi"].reset()
    if "logging" in sys.modules:      # nothing to flush where nothing logged
        sys.modules["logging"].shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (`tinode ... | head`): nothing more to say
            pass
    os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
