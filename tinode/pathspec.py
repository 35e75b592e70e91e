"""Cartesian path specs (TOML or JSON) and the waypoints they describe.

    waypoints = 1000

    [[circle]]                       # one table per end effector, in the model's order
    center = [0.5545, 0.0, 0.4745]   # m
    radius = 0.15                    # m
    normal = [1.0, 0.0, 0.0]         # plane normal
    start = [0.0, 0.0, 1.0]          # direction centre -> waypoint 0 (projected onto the plane)
    orientation = [0.0, 1.0, 0.0, 0.0]   # w, x, y, z, held along the path

    [[line]]
    start = [0.4, -0.2, 0.5]
    end = [0.4, 0.2, 0.5]
    orientation = [0.0, 1.0, 0.0, 0.0]

Waypoint i of a circle is center + radius (cos a u + sin a v), a = 2 pi i / N,
with u the normalized projected start and v = normal x u; a circle is closed (its
last waypoint connects back to the first). A line has N waypoints including both
ends and is open. A path is closed when every end effector follows a circle.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from .errors import TinodeError

SHAPES = ("circle", "line")
_KEYS = {"circle": ("center", "radius", "normal", "start", "orientation"),
         "line": ("start", "end", "orientation")}


@dataclass(frozen=True)
class PathSpec:
    """Waypoint targets of a path and whether it closes on itself.

    targets: (N, n_ee, 7) poses x, y, z, qw, qx, qy, qz; closed: the segment from
    the last waypoint back to the first counts.
    """

    targets: np.ndarray
    closed: bool

    @property
    def waypoints(self) -> int:
        return int(self.targets.shape[0])


def _load_document(path: Path) -> dict:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise TinodeError(f"{path}: no such file") from None
    except OSError as exc:
        raise TinodeError(f"{path}: cannot read: {exc}") from None
    if path.suffix.lower() == ".json":
        try:
            return json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise TinodeError(f"{path}: not valid JSON: {exc}") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise TinodeError(f"{path}: not valid TOML: {exc}") from None


def _vector(table: dict, key: str, size: int, where: str) -> np.ndarray:
    value = table.get(key)
    if value is None:
        raise TinodeError(f"{where}: missing key {key!r}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TinodeError(f"{where}: {key!r} must be a list of {size} numbers, got {value!r}") from None
    if arr.shape != (size,):
        raise TinodeError(f"{where}: {key!r} must be a list of {size} numbers, got {value!r}")
    if not np.isfinite(arr).all():
        raise TinodeError(f"{where}: {key!r} has a non-finite value")
    return arr


def _orientation(table: dict, where: str) -> np.ndarray:
    q = _vector(table, "orientation", 4, where)
    norm = np.linalg.norm(q)
    if norm < 1e-9:
        raise TinodeError(f"{where}: 'orientation' is a zero quaternion (w, x, y, z)")
    return q / norm


def circle_points(center, radius, normal, start, n: int, where: str = "circle") -> np.ndarray:
    """(n, 3) positions of a circle: center + radius (cos a u + sin a v), a = 2 pi i / n."""
    normal = np.asarray(normal, dtype=np.float64)
    if np.linalg.norm(normal) < 1e-9:
        raise TinodeError(f"{where}: 'normal' is a zero vector")
    normal = normal / np.linalg.norm(normal)
    u = np.asarray(start, dtype=np.float64)
    u = u - normal * (u @ normal)
    if np.linalg.norm(u) < 1e-9:
        raise TinodeError(f"{where}: 'start' is parallel to 'normal' (no direction in the plane)")
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    a = 2 * math.pi * np.arange(n) / n
    return np.asarray(center) + radius * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)


def _shape_positions(kind: str, table: dict, n: int, where: str) -> np.ndarray:
    if not isinstance(table, dict):
        raise TinodeError(f"{where}: expected a table of keys ({', '.join(_KEYS[kind])})")
    unknown = sorted(set(table) - set(_KEYS[kind]) - {"ee"})
    if unknown:
        raise TinodeError(f"{where}: unknown key {unknown[0]!r} (a {kind} has {', '.join(_KEYS[kind])})")
    if kind == "circle":
        center = _vector(table, "center", 3, where)
        radius = table.get("radius")
        if radius is None:
            raise TinodeError(f"{where}: missing key 'radius'")
        if isinstance(radius, bool) or not isinstance(radius, (int, float)) or not math.isfinite(radius):
            raise TinodeError(f"{where}: 'radius' must be a number, got {radius!r}")
        if radius <= 0:
            raise TinodeError(f"{where}: 'radius' must be > 0, got {radius}")
        return circle_points(center, float(radius), _vector(table, "normal", 3, where),
                             _vector(table, "start", 3, where), n, where)
    start, end = _vector(table, "start", 3, where), _vector(table, "end", 3, where)
    return start + np.linspace(0.0, 1.0, n)[:, None] * (end - start)


def load_spec(path, ee_links, waypoints: int | None = None) -> PathSpec:
    """Read a circle/line path spec for a model whose end effectors are ``ee_links``.

    Shapes follow the model's end-effector order, or name their link with an
    ``ee = "LINK"`` key (needed when circles and lines are mixed, since TOML
    keeps each kind in its own array). ``waypoints`` replaces the file's count
    (the same shapes, sampled more coarsely or finely).

    Raises:
        TinodeError: naming the file and key of the first problem: a missing or
            unknown key, radius <= 0, a zero or non-finite orientation, fewer than
            2 waypoints, an unknown shape, or a shape count that differs from the
            model's end effectors.
    """
    path = Path(path)
    doc = _load_document(path)
    if not isinstance(doc, dict):
        raise TinodeError(f"{path}: expected a table at the top level")
    n = doc.get("waypoints") if waypoints is None else waypoints
    if n is None:
        raise TinodeError(f"{path}: missing key 'waypoints'")
    if isinstance(n, bool) or not isinstance(n, int):
        raise TinodeError(f"{path}: 'waypoints' must be an integer, got {n!r}")
    if n < 2:
        raise TinodeError(f"{path}: 'waypoints' must be at least 2, got {n}")
    unknown = sorted(set(doc) - {"waypoints", *SHAPES})
    if unknown:
        raise TinodeError(f"{path}: unknown shape or key {unknown[0]!r} (shapes: {', '.join(SHAPES)})")
    shapes = []
    for kind in SHAPES:
        tables = doc.get(kind, [])
        if isinstance(tables, dict):
            tables = [tables]
        if not isinstance(tables, list):
            raise TinodeError(f"{path}: {kind!r} must be a table or an array of tables")
        shapes += [(kind, t, f"{path}: {kind}[{i}]") for i, t in enumerate(tables)]
    ee_links = list(ee_links)
    n_ee = len(ee_links)
    if len(shapes) != n_ee:
        raise TinodeError(f"{path}: {len(shapes)} shape(s), but the model has {n_ee} end effector(s); "
                          "give one [[circle]] or [[line]] per end effector, in the model's order")
    named = [t.get("ee") if isinstance(t, dict) else None for _, t, _ in shapes]
    if any(named):
        for (kind, _, where), link in zip(shapes, named):
            if link not in ee_links:
                raise TinodeError(f"{where}: 'ee' must name one of {', '.join(ee_links)}, got {link!r}")
        if len(set(named)) != n_ee:
            raise TinodeError(f"{path}: two shapes name the same end effector")
        shapes = [shapes[named.index(link)] for link in ee_links]
    elif len({kind for kind, _, _ in shapes}) > 1:
        raise TinodeError(f"{path}: circles and lines mixed; give each table an 'ee' key naming its link")
    targets = np.empty((n, n_ee, 7))
    for e, (kind, table, where) in enumerate(shapes):
        targets[:, e, :3] = _shape_positions(kind, table, n, where)
        targets[:, e, 3:] = _orientation(table, where)
    return PathSpec(targets=targets, closed=all(kind == "circle" for kind, _, _ in shapes))


def shape_kinds(path) -> set[str]:
    """The shape kinds ('circle', 'line') a spec file uses."""
    doc = _load_document(Path(path))
    return {kind for kind in SHAPES if isinstance(doc, dict) and doc.get(kind)}
