"""Mesh file names as robot descriptions write them: ``package://NAME/...``, ``file://...`` and relative paths.

A package is found, in this order, among the ``--package-dir NAME=PATH`` folders this process was given
(:func:`set_package_dirs`), on ``ROS_PACKAGE_PATH`` (each of its folders and the folders below them: one whose
``package.xml`` has ``<name>NAME</name>``, else one named NAME; as rospack, the search does not descend into a
package), under ``AMENT_PREFIX_PATH`` (``PREFIX/share/NAME``, ROS 2's install layout), and last among the
folders above the description itself (``pkg/urdf/robot.urdf`` naming ``package://pkg/meshes/...``). Relative
names start at the description's folder. :func:`resolve_mesh` answers a path or the reason there is none;
callers name a missing mesh once (:func:`tinode.notes.note`) and go on unless they need it.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path

from .errors import TinodeError

_given: dict[str, Path] = {}
_walked: dict[str, dict[str, Path]] = {}
_MAX_DEPTH = 8


def parse_package_dirs(items: Iterable[str], option: str = "--package-dir") -> dict[str, Path]:
    """{name: folder} of ``NAME=PATH`` items (one-line errors naming ``option``)."""
    dirs: dict[str, Path] = {}
    for item in items:
        name, sep, path = item.partition("=")
        name, path = name.strip(), path.strip()
        if not sep or not name or not path or "/" in name:
            raise TinodeError(f"{option}: write NAME=PATH (a ROS package name and its folder), got {item!r}")
        if not Path(path).is_dir():
            raise TinodeError(f"{option} {name}={path}: no such directory")
        dirs[name] = Path(path).resolve()
    return dirs


def set_package_dirs(dirs: Mapping[str, str | Path]) -> None:
    """Make ``dirs`` ({package name: folder}) the packages every later lookup of this process finds first."""
    _given.clear()
    _given.update({k: Path(v) for k, v in dirs.items()})


def package_dirs() -> dict[str, Path]:
    """The folders :func:`set_package_dirs` gave, by package name."""
    return dict(_given)


def _package_name(folder: Path) -> str | None:
    """The <name> of a folder's package.xml, or None."""
    try:
        text = (folder / "package.xml").read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    match = re.search(r"<name>\s*([^<\s]+)\s*</name>", text)
    return match.group(1) if match else None


def _crawl(root: str) -> dict[str, Path]:
    """{package name: folder} of the packages at or below ``root`` (package.xml names first, then folder
    names), cached per root."""
    if root in _walked:
        return _walked[root]
    named: dict[str, Path] = {}
    folders: dict[str, Path] = {}
    top = Path(root)
    for here, subdirs, files in os.walk(top):
        path = Path(here)
        depth = len(path.relative_to(top).parts)
        folders.setdefault(path.name, path)
        if "package.xml" in files:
            name = _package_name(path)
            if name:
                named.setdefault(name, path)
            subdirs[:] = []          # rospack's rule: no packages inside a package
            continue
        if "CATKIN_IGNORE" in files or "COLCON_IGNORE" in files or depth >= _MAX_DEPTH:
            subdirs[:] = []
            continue
        subdirs[:] = sorted(d for d in subdirs if not d.startswith("."))
    found = {**folders, **named}
    _walked[root] = found
    return found


def find_package(name: str, near: Path | None = None, env: Mapping[str, str] | None = None) -> Path | None:
    """The folder of ROS package ``name``, or None (see the module's order of search).

    Args:
        near: the folder of the description naming the package: its ancestors are searched last.
        env: the environment to read ROS_PACKAGE_PATH and AMENT_PREFIX_PATH from (default os.environ).
    """
    env = os.environ if env is None else env
    if name in _given:
        return _given[name]
    for root in filter(None, env.get("ROS_PACKAGE_PATH", "").split(os.pathsep)):
        if Path(root).is_dir():
            hit = _crawl(str(Path(root).resolve())).get(name)
            if hit is not None:
                return hit
    for prefix in filter(None, env.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        share = Path(prefix) / "share" / name
        if share.is_dir():
            return share
    if near is not None:
        for folder in [Path(near).resolve(), *Path(near).resolve().parents]:
            if _package_name(folder) == name or (folder.name == name and folder.is_dir()):
                return folder
    return None


def resolve_mesh(filename: str, base_dir: str | Path | None = None) -> tuple[Path | None, str]:
    """(the file a mesh name means, "") where it exists, else (None, why not).

    Args:
        filename: as the description writes it: ``package://NAME/rel``, ``file:///abs``, ``file://rel``,
            an absolute path or one relative to ``base_dir``.
        base_dir: the description's folder (relative names start there; None: the working directory).
    """
    base = None if base_dir is None else Path(base_dir)
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        package, _, inner = rest.partition("/")
        folder = find_package(package, near=base)
        if folder is None:
            return None, (f"package {package!r} not found (give --package-dir {package}=PATH, or put it on "
                          "ROS_PACKAGE_PATH)")
        path = folder / inner
    else:
        name = filename[len("file://"):] if filename.startswith("file://") else filename
        path = Path(name)
        if not path.is_absolute() and base is not None:
            path = base / path
    if not path.is_file():
        return None, f"file not found ({path})"
    return path, ""
