"""xacro files (ROS's macro language for URDF) expanded by the ``xacro`` package into the URDF tinode reads.

The expansion is the ``xacro`` command's own (``xacro FILE name:=value ...``: the same text, banner
included), with ``$(find NAME)`` answered by :func:`tinode.packages.find_package` (``--package-dir``,
``ROS_PACKAGE_PATH``, ``AMENT_PREFIX_PATH``) instead of a ROS installation. The expanded URDF is what the
Robot is compiled from and what model files store. Needs the ``xacro`` package (``pip install
'tinode[xacro]'``).
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterable, Mapping
from pathlib import Path

from .errors import TinodeError
from .notes import note
from .optional import require
from .packages import find_package


def parse_xacro_args(items: Iterable[str], option: str = "--xacro-arg") -> dict[str, str]:
    """{name: value} of ``name:=value`` items (one-line errors naming ``option``)."""
    args: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition(":=")
        name = name.strip()
        if not sep or not name or any(c in name for c in " =:$()"):
            raise TinodeError(f"{option}: write NAME:=VALUE, got {item!r}")
        args[name] = value
    return args


@contextlib.contextmanager
def _find_by_tinode(where: str, near: Path):
    """$(find NAME) in this expansion: tinode's package search, one-line errors."""
    subst = require("xacro.substitution_args")

    def find(name):
        folder = find_package(name, near=near)
        if folder is None:
            raise TinodeError(f"{where}: $(find {name}): package {name!r} not found (give --package-dir "
                              f"{name}=PATH, or put it on ROS_PACKAGE_PATH)")
        return str(folder)

    table = getattr(subst, "_eval_dict", {})        # $(find) and ${find(...)}: both go through here
    saved = getattr(subst, "_eval_find", None), table.get("find")
    subst._eval_find = find
    table["find"] = find
    try:
        yield
    finally:
        subst._eval_find, table["find"] = saved


def _one_line(text: str) -> str:
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


def expand_xacro(path: str | Path, args: Mapping[str, str] | None = None, where: str | None = None) -> str:
    """The URDF text the ``xacro`` command writes for ``path`` with ``args`` ({name: value}).

    Raises:
        TinodeError: xacro is not installed, or the file does not expand (a missing argument, an undefined
            property or macro, malformed XML): xacro's message in one line, naming the file.
    """
    where = where or str(path)
    xacro = require("xacro", f"{where}: reading xacro files")
    said = io.StringIO()     # xacro's warnings, each with its location lines: one note per warning
    try:
        with _find_by_tinode(where, Path(path).parent), contextlib.redirect_stderr(said):
            doc = xacro.process_file(str(path), mappings=dict(args or {}))
    except TinodeError:
        raise
    except Exception as exc:  # XacroException, expat's ExpatError, NameError of an expression, ...
        message = _one_line(exc) or type(exc).__name__
        hint = ""
        if "Undefined substitution argument" in message:
            missing = message.rsplit(" ", 1)[-1]
            hint = f" (give it: --xacro-arg {missing}:=VALUE)"
        raise TinodeError(f"{where}: xacro: {message}{hint}") from None
    for line in said.getvalue().splitlines():
        if line.startswith("warning: "):
            note(f"{where}: xacro {line}")
    return doc.toprettyxml(indent="  ")
