"""Options shared by several commands.

Imported by the commands that use them, never by `tinode --help` (cli/main.py); every such command
runs the Taichi kernels, so what those need is imported here at the top. What needs torch is not:
fk, data and collisions run without it.
"""

import contextlib
import os

import click

from ..choices import BACKENDS, MATMULS
from ..cluster import thread_env
from ..config import DEFAULTS
from ..device import select
from ..errors import SettingError, TinodeError
from ..integrators import METHODS
from ..jobs import DEFAULT_CHUNK
from ..optional import install_hint, installed, require
from ..packages import parse_package_dirs, set_package_dirs
from ..robot import load_robot
from ..scene import load_scene
from ..xacrofile import parse_xacro_args

ee_option = click.option("--ee", multiple=True, metavar="LINK",
                         help="End-effector link (repeat for several; MJCF: a body or a site). Default: the "
                              "robot's own, or the description's single leaf link (MJCF: body).")
base_option = click.option("--base", metavar="LINK", default=None,
                           help="Base link poses are expressed in (MJCF: a body). Default: the root link (MJCF: "
                                "the world, or the body below a free joint above the end effectors).")


def robot_file_options(f):
    """--xacro-arg and --package-dir: how a ROBOT description file is read (docs/robots.md)."""
    for option in reversed([
        click.option("--xacro-arg", "xacro_arg", multiple=True, metavar="NAME:=VALUE",
                     help="An argument of a .xacro ROBOT (repeat for several), as `xacro FILE NAME:=VALUE`."),
        click.option("--package-dir", "package_dir", multiple=True, metavar="NAME=PATH",
                     help="Where ROS package NAME lies, for package:// mesh names and xacro's $(find NAME) "
                          "(repeat for several) [default: ROS_PACKAGE_PATH, AMENT_PREFIX_PATH, the folders "
                          "above ROBOT]."),
    ]):
        f = option(f)
    return f


def load_robot_file(robot: str, ee, base, xacro_arg=(), package_dir=()):
    """load_robot of a ROBOT argument with its --ee, --base, --xacro-arg and --package-dir options
    (one-line errors naming the option)."""
    set_package_dirs(parse_package_dirs(package_dir))
    return load_robot(robot, ee=list(ee) or None, base=base, xacro_args=parse_xacro_args(xacro_arg))
backend_option = click.option("--backend", type=click.Choice(BACKENDS),
                              default="auto", show_default=True, help="Flow sampler implementation.")
matmul_option = click.option("--matmul", type=click.Choice(MATMULS), default="auto",
                             show_default=True,
                             help="Dtype of the split sampler's hidden-layer products; auto: bfloat16 on "
                                  "CPUs with AMX bfloat16 tiles, else float32.")


device_option = click.option(
    "--device", default=None, metavar="auto|cpu|cuda[:N]",
    help="Where the flow and the Taichi kernels run: auto (a CUDA GPU when torch sees one and Taichi starts on "
         "it, else the CPU), cpu, cuda or cuda:N [default: the TINODE_ARCH environment variable, else auto]. "
         "GPU numbers count within CUDA_VISIBLE_DEVICES.")


def use_device(spec: str | None):
    """The process's :class:`tinode.device.Device` for a --device value, chosen before anything starts Taichi.

    Raises:
        SettingError: ("device", which the CLI prints as ``error: --device: ...``) an unknown choice, or
            CUDA asked for where there is none.
    """
    with device_errors(spec):
        return select(spec)


@contextlib.contextmanager
def device_errors(spec: str | None):
    """Device errors of a run without --device say that the choice came from TINODE_ARCH."""
    try:
        yield
    except SettingError as exc:
        env = os.environ.get("TINODE_ARCH", "").strip()
        if exc.setting != "device" or spec is not None or not env:
            raise
        raise SettingError("device", f"{exc.message} (the default, from TINODE_ARCH={env})") from None


def model_option(f):
    return click.option("-m", "--model", default="panda", show_default=True, metavar="NAME|FILE",
                        help="Built-in model name or a .tinode file.")(f)


def sampling_options(f):
    """Latent spread, integration and seed: shared by solve, path and eval."""
    for option in reversed([
        click.option("--latent-std", type=click.FloatRange(min=0, min_open=True), default=DEFAULTS.latent_std,
                     show_default=True, help="Spread s of the latents z ~ N(0, s²I): smaller is more "
                                             "accurate raw, larger more diverse."),
        click.option("--steps", type=click.IntRange(min=1), default=None,
                     help="Integration steps of the flow [default: per job, see --method]."),
        click.option("--method", type=click.Choice(tuple(METHODS)), default=None,
                     help="Integration method of the flow [default: per job: for raw output the model's own per factor (`tinode tune`; rk4 with 8 steps if it has none), midpoint with 2 for refinement starts]."),
        backend_option,
        matmul_option,
        click.option("--seed", type=int, default=None, help="Seed for the latents (repeatable runs)."),
    ]):
        f = option(f)
    return f


bounds_option = click.option(
    "--bounds", "bounds_text", default=None, metavar="BX,BY,BZ,BRX,BRY,BRZ",
    help="A partial pose (TRAC-IK's bounds): per axis of the target's frame, the position [m] and rotation-vector "
         "[rad] deviation that counts as none; inf frees the axis (position only: 0,0,0,inf,inf,inf; free about "
         "the tool's z: 0,0,0,0,0,inf). 6 values for every end effector or 6 per end effector. Reported errors "
         "are those beyond the bounds.")


def parse_bounds(text: str | None, n_ee: int):
    """(n_ee, 6) bounds of a --bounds option, or None (one-line errors naming --bounds)."""
    from ..solver import as_bounds  # here: the solver brings torch, which fk, data and collisions never need

    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise TinodeError(f"--bounds: write comma-separated numbers (inf frees an axis), got {text!r}") from None
    try:
        return as_bounds(values, n_ee)
    except TinodeError as exc:
        raise TinodeError(f"--bounds: {str(exc).removeprefix('bounds: ')}; got {len(values)} values") from None


def locked_joints(items, robot) -> dict:
    """{name: value} of --lock NAME=VALUE options, checked against the robot (one-line errors naming --lock)."""
    from ..solver import locked_limits  # here: as parse_bounds says

    locked = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            locked[name.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep or not name.strip():
            raise TinodeError(f"--lock: write NAME=VALUE (radians or metres), got {item!r}")
    try:
        locked_limits(robot, locked)
    except TinodeError as exc:
        raise TinodeError(f"--lock: {str(exc).removeprefix('locked: ')}") from None
    return locked


def chunk_options(f):
    """--chunk, --resume, --ray and --actors: big jobs in chunks (tinode.jobs)."""
    for option in reversed([
        click.option("--chunk", type=click.IntRange(min=1), default=DEFAULT_CHUNK, show_default=True,
                     help="Rows solved at a time: memory stays bounded whatever the input's size."),
        click.option("--resume", is_flag=True,
                     help="Continue a killed run of the same command from its last finished chunk (needs -o)."),
        click.option("--ray", default=None, is_flag=False, flag_value="local", metavar="[ADDRESS]",
                     help="Solve chunks on Ray actors: 'local' (the default value) starts Ray here, an address "
                          "joins a cluster (needs the [ray] extra)."),
        click.option("--actors", type=click.IntRange(min=1), default=None,
                     help="Ray actors [default: the CPUs Ray sees, divided by --threads; on a CUDA --device, "
                          "one per GPU Ray sees]."),
        click.option("--threads", type=click.IntRange(min=1), default=None,
                     help="CPU threads of each process (this one, or each Ray actor) [default: all cores here, "
                          "1 per actor]. torch's products of small batches round differently with different "
                          "thread counts, so results are bit-identical across runs with equal --threads."),
    ]):
        f = option(f)
    return f


def use_threads(threads: int | None) -> None:
    """Hold this process to ``threads`` CPU threads (torch now, Taichi when it starts); None leaves the defaults."""
    if threads is None:
        return
    os.environ.update({k: v for k, v in thread_env(threads).items() if k.startswith("TI_")})
    require("torch").set_num_threads(threads)


view_option = click.option("--view", is_flag=True,
                           help="Then open the result in the browser viewer (`tinode view`; needs -o and the [view] "
                                "extra), serving on 127.0.0.1:8080 until Ctrl-C.")


def check_view(view: bool, output) -> None:
    """--view needs a written result (and viser, checked before any work)."""
    if not view:
        return
    if output is None or str(output) == "-":
        raise TinodeError("--view: needs -o (the viewer opens the written result)")
    if not installed("viser"):
        raise TinodeError(f"--view: viser is not installed: {install_hint('viser')}")


def open_view(view: bool, output, model, collision: dict) -> None:
    """Serve the viewer on the result just written, when --view asked for it, drawing the scene and
    collisions as the command checked them (``collision``: both dicts of :func:`collision_settings`, merged)."""
    if not view:
        return
    from ..viewer import load_result
    from .showing import show

    show(load_result(output, model.joint_names), model, "127.0.0.1", 8080, no_open=False, **collision)


def collision_options(f):
    """--collision, --scene, --margin-mm, --geometry and --srdf: collision-aware solutions."""
    for option in reversed([
        click.option("--collision", type=click.Choice(("self", "scene", "none")), default=None,
                     help="What a solution must be free of: self (self-collision), scene (the --scene and "
                          "self-collision) or none [default: scene with --scene, else self where the robot has "
                          "collision geometry, else none]."),
        click.option("--scene", type=click.Path(dir_okay=False), default=None,
                     help="Obstacles in the base frame: a TOML file of [[box]], [[sphere]], [[capsule]], "
                          "[[cylinder]] and [points] (docs/collisions.md)."),
        click.option("--margin-mm", type=click.FloatRange(min=0), default=0.0, show_default=True,
                     help="Pairs closer than this count as in collision."),
        click.option("--geometry", type=click.Path(dir_okay=False), default=None, metavar="URDF",
                     help="Collision geometry from this URDF's <collision> elements instead of the model's "
                          "(its links must hang from the model's joints)."),
        click.option("--srdf", type=click.Path(dir_okay=False), default=None,
                     help="Also leave out the pairs this SRDF's <disable_collisions> name."),
    ]):
        f = option(f)
    return f


def collision_settings(collision, scene, margin_mm, geometry, srdf) -> tuple[dict, dict]:
    """(IKSolver keyword arguments, solve keyword arguments) of the collision options, with files
    checked now (absolute paths, so Ray actors read the same; a bad scene fails before any work)."""
    for option, path in (("--scene", scene), ("--geometry", geometry), ("--srdf", srdf)):
        if path is not None and not os.path.isfile(path):
            raise TinodeError(f"{option} {path}: no such file")
    if scene is not None:
        load_scene(scene)
    if collision == "scene" and scene is None:
        raise TinodeError("--collision scene: needs --scene FILE")
    solver = {"geometry": None if geometry is None else os.path.realpath(geometry),
              "srdf": None if srdf is None else os.path.realpath(srdf)}
    solve = {"collision": collision, "scene": None if scene is None else os.path.realpath(scene),
             "margin_mm": margin_mm}
    return solver, solve
