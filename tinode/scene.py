"""Scenes: the obstacles a robot must not touch, as flat arrays of convex primitives.

A scene file (TOML, or JSON of the same structure) lists obstacles in the robot's
base frame, in metres, quaternions w first::

    [[box]]
    center = [0.5, 0.0, -0.01]
    size = [1.0, 1.0, 0.02]          # full edge lengths
    orientation = [1, 0, 0, 0]       # optional: w, x, y, z

    [[sphere]]
    center = [0.4, 0.3, 0.5]
    radius = 0.1

    [[capsule]]                      # a segment a-b swept by a sphere
    a = [0.3, -0.3, 0.2]
    b = [0.3, -0.3, 0.8]
    radius = 0.05

    [[cylinder]]                     # like a capsule: a, b, radius; or:
    center = [0.6, 0.2, 0.3]
    radius = 0.04
    length = 0.3                     # full length, along the local z axis
    orientation = [1, 0, 0, 0]       # optional

    [[points]]                       # a point cloud, each point a sphere; [points] also works
    file = "cloud.npy"               # relative to the scene file's folder
    radius = 0.01

Every entry may carry ``name = "..."`` (default "box 2": the kind and its
1-based number among the entries of that kind); the points of a cloud are named
``<name>[i]``, or ``<file>[i]`` as written, with i the 0-based row in the file.
Capsules also accept the cylinder's center / length / orientation form.

Rules: every radius is > 0, every box edge is > 0, a cylinder's length is > 0; a
capsule's may be 0 (a == b: a sphere-like capsule). An orientation must be a
unit quaternion to 1e-6 (it is normalised after the check). Unknown shapes and
unknown keys are errors (a typo like ``raduis`` is never ignored). Point files:
``.npy`` (an (N, 3) array), ``.npz`` (its one array, or the one named
``points``), ``.ply`` (ascii or binary_little_endian; the x, y, z of the vertex
element). N may be 0; every value must be finite.

Primitives keep the document's order of kinds (the order each kind first
appears), each kind's entries in order, a cloud's points in row order.

Errors are :class:`~tinode.errors.TinodeError` with one line naming the file (or
"scene" for a dict), the entry and the key, e.g.
``scene.toml: [[box]] #2 ("table"): 'size' must be a list of 3 numbers, got [1, 2]``.
"""

from __future__ import annotations

import json
import math
import numbers
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from .errors import SettingError, TinodeError
from .kernels.distance import BOX, CAPSULE, CYLINDER, SPHERE

__all__ = ["Scene", "load_scene", "as_scene", "scene_from_description", "SHAPES", "TYPE_NAMES"]

SHAPES = ("box", "sphere", "capsule", "cylinder", "points")
TYPE_NAMES = {SPHERE: "sphere", CAPSULE: "capsule", BOX: "box", CYLINDER: "cylinder"}
_TYPE_CODES = {name: code for code, name in TYPE_NAMES.items()}
_KEYS = {
    "box": ("center", "size", "orientation", "name"),
    "sphere": ("center", "radius", "name"),
    "capsule": ("a", "b", "radius", "center", "length", "orientation", "name"),
    "cylinder": ("a", "b", "radius", "center", "length", "orientation", "name"),
    "points": ("file", "radius", "name"),
}
_KEYS_TEXT = {
    "box": "center, size, orientation, name",
    "sphere": "center, radius, name",
    "capsule": "a, b, radius (or center, length, orientation), name",
    "cylinder": "a, b, radius (or center, length, orientation), name",
    "points": "file, radius, name",
}
UNIT_TOLERANCE = 1e-6
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
_DESCRIPTION_KEYS = ("types", "sizes", "poses", "names")


def _fail(message: str):
    raise TinodeError(" ".join(str(message).splitlines()))


def _show(value, limit: int = 80) -> str:
    """A one-line, bounded repr of a user's value for an error message."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    text = " ".join(repr(value).splitlines())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _is_number(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, (bool, np.bool_))


# --- the scene ----------------------------------------------------------------


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, copy=True)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class Scene:
    """Obstacles as flat arrays, one row per convex primitive.

    types: (M,) int32 shape codes of :mod:`tinode.kernels.distance`.
    sizes: (M, 3) float64 in the kernels' layout: box half extents; sphere
        (radius, 0, 0); capsule and cylinder (radius, half length, 0).
    poses: (M, 7) float64 x, y, z, qw, qx, qy, qz in the robot's base frame; a
        capsule or cylinder runs along its local z, centred at its pose.
    names: one string per primitive. Left empty, they default to "<type> <i>".

    ``Scene()`` is the empty scene; ``a + b`` and :meth:`concat` join scenes. The
    arrays are read-only copies.
    """

    types: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    sizes: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    names: tuple = ()

    def __post_init__(self):
        types = np.asarray(self.types)
        if types.size and types.dtype.kind not in "iu":
            _fail(f"Scene: types must be integer shape codes, got dtype {types.dtype}")
        types = types.astype(np.int32)
        if types.ndim != 1:
            _fail(f"Scene: types must have shape (M,), got {types.shape}")
        m = types.shape[0]
        try:
            sizes = np.asarray(self.sizes, dtype=np.float64)
            poses = np.asarray(self.poses, dtype=np.float64)
        except (TypeError, ValueError):
            _fail("Scene: sizes and poses must be arrays of numbers")
        if sizes.size == 0 and m == 0:
            sizes = sizes.reshape(0, 3)
        if poses.size == 0 and m == 0:
            poses = poses.reshape(0, 7)
        if sizes.shape != (m, 3):
            _fail(f"Scene: sizes must have shape ({m}, 3), got {sizes.shape}")
        if poses.shape != (m, 7):
            _fail(f"Scene: poses must have shape ({m}, 7), got {poses.shape}")
        unknown = sorted(set(np.unique(types).tolist()) - set(TYPE_NAMES))
        if unknown:
            _fail(f"Scene: unknown shape code {unknown[0]} (codes: "
                  + ", ".join(f"{c} {n}" for c, n in sorted(TYPE_NAMES.items())) + ")")
        names = self.names
        if isinstance(names, str) or not all(isinstance(n, str) for n in names):
            _fail("Scene: names must be a sequence of strings")
        names = tuple(names)
        if not names and m:
            names = tuple(f"{TYPE_NAMES[int(t)]} {i + 1}" for i, t in enumerate(types))
        if len(names) != m:
            _fail(f"Scene: {len(names)} name(s) for {m} primitive(s)")
        object.__setattr__(self, "types", _readonly(types))
        object.__setattr__(self, "sizes", _readonly(sizes))
        object.__setattr__(self, "poses", _readonly(poses))
        object.__setattr__(self, "names", names)

    def __len__(self) -> int:
        return int(self.types.shape[0])

    @property
    def empty(self) -> bool:
        """True when the scene holds no primitive."""
        return len(self) == 0

    def __repr__(self) -> str:
        if self.empty:
            return "Scene(empty)"
        counts = np.bincount(self.types, minlength=max(TYPE_NAMES) + 1)
        parts = [f"{int(counts[c])} {TYPE_NAMES[c]}{'s' if counts[c] != 1 else ''}"
                 for c in sorted(TYPE_NAMES) if counts[c]]
        return f"Scene({len(self)} primitives: {', '.join(parts)})"

    def __add__(self, other):
        if not isinstance(other, Scene):
            return NotImplemented
        return Scene.concat(self, other)

    @classmethod
    def concat(cls, *scenes: "Scene | None") -> "Scene":
        """One scene holding the primitives of ``scenes`` in order (None entries are skipped)."""
        scenes = [s for s in scenes if s is not None]
        for s in scenes:
            if not isinstance(s, Scene):
                raise TypeError(f"Scene.concat takes Scenes, got {type(s).__name__}")
        if not scenes:
            return cls()
        return cls(types=np.concatenate([s.types for s in scenes]),
                   sizes=np.concatenate([s.sizes for s in scenes]),
                   poses=np.concatenate([s.poses for s in scenes]),
                   names=tuple(n for s in scenes for n in s.names))

    @classmethod
    def from_points(cls, points, radius: float, name: str = "points") -> "Scene":
        """A sphere of ``radius`` at each row of ``points`` (N, 3), named ``<name>[i]``.

        Raises:
            SettingError: points not a finite (N, 3) array of numbers, radius not > 0.
        """
        if not _is_number(radius) or not math.isfinite(radius):
            raise SettingError("radius", f"must be a finite number, got {_show(radius)}")
        if radius <= 0:
            raise SettingError("radius", f"must be > 0, got {radius}")
        try:
            arr = np.asarray(points)
        except (TypeError, ValueError):
            raise SettingError("points", "must be an (N, 3) array of numbers") from None
        problem = _cloud_problem(arr)
        if problem:
            raise SettingError("points", problem)
        return _spheres(arr.astype(np.float64), float(radius), name)

    def describe(self) -> dict:
        """The scene as plain lists, ready for JSON; :func:`scene_from_description` rebuilds it.

        ``{"types": ["box", ...], "sizes": [[...], ...], "poses": [[...], ...], "names": [...]}``
        """
        return {"types": [TYPE_NAMES[int(t)] for t in self.types],
                "sizes": self.sizes.tolist(),
                "poses": self.poses.tolist(),
                "names": list(self.names)}


def _spheres(points: np.ndarray, radius: float, name: str) -> Scene:
    n = points.shape[0]
    sizes = np.zeros((n, 3))
    sizes[:, 0] = radius
    poses = np.zeros((n, 7))
    poses[:, :3] = points
    poses[:, 3] = 1.0
    return Scene(types=np.full(n, SPHERE, np.int32), sizes=sizes, poses=poses,
                 names=tuple(f"{name}[{i}]" for i in range(n)))


def _cloud_problem(arr: np.ndarray) -> str | None:
    """Why ``arr`` is not a finite (N, 3) array of numbers, or None."""
    if arr.dtype.kind not in "iuf":
        return f"has dtype {arr.dtype}, not numbers"
    if arr.ndim != 2 or arr.shape[1] != 3:
        return f"has shape {arr.shape}, not (N, 3)"
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        return f"has a non-finite point (row {int(np.argmax(bad))}; {int(bad.sum())} of {len(arr)})"
    return None


def scene_from_description(description: dict, where: str = "scene description") -> Scene:
    """Rebuild a :class:`Scene` from :meth:`Scene.describe`'s dict (e.g. read back from JSON).

    Quaternions are checked to be unit (to 1e-6) and kept as stored, so a round
    trip is exact. Raises TinodeError naming ``where`` and the key.
    """
    if not isinstance(description, dict):
        _fail(f"{where}: expected a table with keys {', '.join(_DESCRIPTION_KEYS)}, got {_show(description)}")
    unknown = sorted(set(description) - set(_DESCRIPTION_KEYS))
    if unknown:
        _fail(f"{where}: unknown key {unknown[0]!r} (a scene description has {', '.join(_DESCRIPTION_KEYS)})")
    for key in _DESCRIPTION_KEYS:
        if key not in description:
            _fail(f"{where}: missing key {key!r}")
    types = description["types"]
    if isinstance(types, np.ndarray):
        types = types.tolist()
    if not isinstance(types, (list, tuple)):
        _fail(f"{where}: 'types' must be a list of shape names, got {_show(types)}")
    codes = []
    for i, t in enumerate(types):
        if isinstance(t, bytes):
            t = t.decode("utf-8", "replace")
        if t not in _TYPE_CODES:
            _fail(f"{where}: 'types'[{i}] must be one of {', '.join(_TYPE_CODES)}, got {_show(t)}")
        codes.append(_TYPE_CODES[t])
    m = len(codes)
    arrays = {}
    for key, width in (("sizes", 3), ("poses", 7)):
        value = description[key]
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            _fail(f"{where}: {key!r} must be {m} rows of {width} numbers")
        if m == 0 and arr.size == 0:
            arr = arr.reshape(0, width)
        if arr.shape != (m, width) or np.asarray(value).dtype.kind not in "iuf":
            _fail(f"{where}: {key!r} must be {m} rows of {width} numbers, got shape {arr.shape}")
        if not np.isfinite(arr).all():
            _fail(f"{where}: {key!r} has a non-finite value (row {int(np.argmax(~np.isfinite(arr).all(1)))})")
        arrays[key] = arr
    if (arrays["sizes"] < 0).any():
        _fail(f"{where}: 'sizes' has a negative value (row {int(np.argmax((arrays['sizes'] < 0).any(1)))})")
    norms = np.linalg.norm(arrays["poses"][:, 3:], axis=1)
    off = np.abs(norms - 1.0) > UNIT_TOLERANCE
    if off.any():
        row = int(np.argmax(off))
        _fail(f"{where}: 'poses' row {row} has a non-unit quaternion (norm {norms[row]:.9g})")
    names = description["names"]
    if isinstance(names, np.ndarray):
        names = names.tolist()
    names = [n.decode("utf-8", "replace") if isinstance(n, bytes) else n for n in names] \
        if isinstance(names, (list, tuple)) else names
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        _fail(f"{where}: 'names' must be a list of strings")
    if len(names) != m:
        _fail(f"{where}: 'names' has {len(names)} entries for {m} primitive(s)")
    return Scene(types=np.array(codes, np.int32), sizes=arrays["sizes"], poses=arrays["poses"],
                 names=tuple(names))


# --- reading scene documents ----------------------------------------------------


def _load_document(path: Path) -> dict:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        _fail(f"{path}: no such file")
    except OSError as exc:
        _fail(f"{path}: cannot read: {exc}")
    if path.suffix.lower() == ".json":
        try:
            return json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            _fail(f"{path}: not valid JSON: {exc}")
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        _fail(f"{path}: not valid TOML: {exc}")


def load_scene(path) -> Scene:
    """Read a scene file (TOML; ``.json`` for JSON of the same structure).

    Point files are found relative to the scene file's folder.

    Raises:
        TinodeError: one line naming the file, the entry and the key of the first
            problem (see the module's docstring for the rules).
    """
    path = Path(path)
    doc = _load_document(path)
    return _parse(doc, str(path), path.parent)


def as_scene(scene) -> Scene | None:
    """A :class:`Scene` from None (None), a Scene (itself), a path to a scene file, or a dict
    of the file's structure (``{"sphere": [{"center": [...], "radius": 0.1}]}``; errors name it
    "scene", and its point files are relative to the working directory)."""
    if scene is None or isinstance(scene, Scene):
        return scene
    if isinstance(scene, (str, os.PathLike)):
        return load_scene(scene)
    if isinstance(scene, dict):
        return _parse(scene, "scene", None)
    _fail(f"scene: expected a Scene, a scene file's path or a dict, got {type(scene).__name__}")


def _parse(doc, src: str, base: Path | None) -> Scene:
    if not isinstance(doc, dict):
        _fail(f"{src}: expected a table at the top level, got {_show(doc)}")
    for kind in doc:
        if kind not in SHAPES:
            _fail(f"{src}: unknown shape {kind!r} (shapes: {', '.join(SHAPES)})")
    parts = []
    for kind, tables in doc.items():
        if isinstance(tables, dict):
            entries = [(f"[{kind}]", tables)]
        elif isinstance(tables, (list, tuple)):
            entries = [(f"[[{kind}]] #{i + 1}", t) for i, t in enumerate(tables)]
        else:
            _fail(f"{src}: {kind!r} must be a table or an array of tables, got {_show(tables)}")
        for number, (label, table) in enumerate(entries, start=1):
            where = f"{src}: {label}"
            if not isinstance(table, dict):
                _fail(f"{where}: expected a table (keys: {_KEYS_TEXT[kind]}), got {_show(table)}")
            name = table.get("name")
            if "name" in table:
                if not isinstance(name, str) or not name:
                    _fail(f"{where}: 'name' must be a non-empty string, got {_show(name)}")
                where = f"{where} ({json.dumps(name, ensure_ascii=False)})"
            for key in table:
                if key not in _KEYS[kind]:
                    _fail(f"{where}: unknown key {key!r} (a {kind} has {_KEYS_TEXT[kind]})")
            parts.append(_entry(kind, table, where, name or f"{kind} {number}", base))
    return Scene.concat(*parts)


def _vector(table: dict, key: str, size: int, where: str) -> np.ndarray:
    if key not in table:
        _fail(f"{where}: missing key {key!r}")
    value = table[key]
    if isinstance(value, np.ndarray):
        ok = value.shape == (size,) and value.dtype.kind in "iuf"
    elif isinstance(value, (list, tuple)):
        ok = len(value) == size and all(_is_number(x) for x in value)
    else:
        ok = False
    if not ok:
        _fail(f"{where}: {key!r} must be a list of {size} numbers, got {_show(value)}")
    arr = np.array(value, dtype=np.float64)
    if not np.isfinite(arr).all():
        _fail(f"{where}: {key!r} has a non-finite value, got {_show(value)}")
    return arr


def _scalar(table: dict, key: str, where: str, allow_zero: bool = False) -> float:
    if key not in table:
        _fail(f"{where}: missing key {key!r}")
    value = table[key]
    if not _is_number(value):
        _fail(f"{where}: {key!r} must be a number, got {_show(value)}")
    if not math.isfinite(value):
        _fail(f"{where}: {key!r} must be a finite number, got {value}")
    if value < 0 or (value == 0 and not allow_zero):
        _fail(f"{where}: {key!r} must be {'>= 0' if allow_zero else '> 0'}, got {value}")
    return float(value)


def _orientation(table: dict, where: str) -> np.ndarray:
    if "orientation" not in table:
        return _IDENTITY.copy()
    q = _vector(table, "orientation", 4, where)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > UNIT_TOLERANCE:
        _fail(f"{where}: 'orientation' must be a unit quaternion (w, x, y, z), "
              f"got {_show(table['orientation'])} with norm {norm:.9g}")
    return q / norm


def _z_to(u: np.ndarray) -> np.ndarray:
    """Unit quaternion of the shortest rotation taking local z to the unit vector u."""
    ux, uy, uz = u
    # w = 1 + uz, written without cancellation when u is near -z.
    w = 1.0 + uz if uz >= 0 else (ux * ux + uy * uy) / (1.0 - uz)
    q = np.array([w, -uy, ux, 0.0])
    norm = np.linalg.norm(q)
    if norm < 1e-150:  # u = -z exactly: half a turn about x
        return np.array([0.0, 1.0, 0.0, 0.0])
    return q / norm


def _segment(kind: str, table: dict, where: str):
    """(center, quaternion, half length) of a capsule or cylinder, either form."""
    ends = [k for k in ("a", "b") if k in table]
    if ends:
        mixed = [k for k in ("center", "length", "orientation") if k in table]
        if mixed:
            _fail(f"{where}: {mixed[0]!r} given with {ends[0]!r}: give either a and b, "
                  "or center, length and orientation")
        a, b = _vector(table, "a", 3, where), _vector(table, "b", 3, where)
        d = b - a
        length = float(np.linalg.norm(d))
        if kind == "cylinder" and not length > 0:
            _fail(f"{where}: 'a' and 'b' coincide (a cylinder's length must be > 0)")
        quat = _z_to(d / length) if length > 0 else _IDENTITY.copy()
        return (a + b) / 2, quat, length / 2
    center = _vector(table, "center", 3, where)
    length = _scalar(table, "length", where, allow_zero=kind == "capsule")
    return center, _orientation(table, where), length / 2


def _entry(kind: str, table: dict, where: str, name: str, base: Path | None) -> Scene:
    if kind == "points":
        radius = _scalar(table, "radius", where)
        points = _read_points(table, where, base)
        label = table["name"] if "name" in table else str(table["file"])
        return _spheres(points, radius, label)
    size = np.zeros(3)
    if kind == "box":
        center = _vector(table, "center", 3, where)
        edges = _vector(table, "size", 3, where)
        if not (edges > 0).all():
            _fail(f"{where}: 'size' must be > 0 along every axis, got {_show(table['size'])}")
        size[:], quat = edges / 2, _orientation(table, where)
    elif kind == "sphere":
        center = _vector(table, "center", 3, where)
        size[0], quat = _scalar(table, "radius", where), _IDENTITY.copy()
    else:
        center, quat, half = _segment(kind, table, where)
        size[0], size[1] = _scalar(table, "radius", where), half
    code = _TYPE_CODES[kind]
    return Scene(types=np.array([code], np.int32), sizes=size[None], poses=np.concatenate([center, quat])[None],
                 names=(name,))


# --- point files ----------------------------------------------------------------


def _read_points(table: dict, where: str, base: Path | None) -> np.ndarray:
    if "file" not in table:
        _fail(f"{where}: missing key 'file'")
    value = table["file"]
    if not isinstance(value, (str, os.PathLike)) or not str(value):
        _fail(f"{where}: 'file' must be a file name (.npy, .npz or .ply), got {_show(value)}")
    path = Path(value)
    if base is not None and not path.is_absolute():
        path = base / path
    suffix = path.suffix.lower()
    if suffix not in (".npy", ".npz", ".ply"):
        _fail(f"{where}: 'file' must be a .npy, .npz or .ply file, got {_show(str(value))}")
    if not path.is_file():
        _fail(f"{where}: 'file' {path}: no such file")
    try:
        if suffix == ".ply":
            arr = _read_ply(path)
        elif suffix == ".npy":
            with open(path, "rb") as f:
                if f.read(6) != b"\x93NUMPY":
                    raise ValueError("not a .npy file")
            arr = np.load(path, allow_pickle=False)
        else:
            if not zipfile.is_zipfile(path):
                raise ValueError("not a .npz file (not a zip archive)")
            with np.load(path, allow_pickle=False) as loaded:
                keys = list(loaded.files)
                if "points" in keys:
                    arr = loaded["points"]
                elif len(keys) == 1:
                    arr = loaded[keys[0]]
                else:
                    raise ValueError(f"holds arrays {', '.join(keys) or '(none)'}; "
                                     "expected one array or one named 'points'")
    except (OSError, ValueError, EOFError, KeyError, IndexError, zipfile.BadZipFile) as exc:
        _fail(f"{where}: 'file' {path}: cannot read: {exc}")
    problem = _cloud_problem(np.asarray(arr))
    if problem:
        _fail(f"{where}: 'file' {path} {problem}")
    return np.asarray(arr, dtype=np.float64)


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def _read_ply(path: Path) -> np.ndarray:
    """(N, 3) x, y, z of a PLY file's vertex element (ascii or binary_little_endian)."""
    raw = path.read_bytes()
    if not raw.startswith(b"ply"):
        raise ValueError("not a PLY file (it does not start with 'ply')")
    end = raw.find(b"end_header")
    if end < 0:
        raise ValueError("not a PLY file (no 'end_header')")
    newline = raw.find(b"\n", end)
    body = b"" if newline < 0 else raw[newline + 1:]
    fmt, elements = None, []  # elements: [name, count, [(name, type) or (name, (count_t, item_t))]]
    for line in raw[:end].decode("ascii", "replace").splitlines()[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append([words[1], int(words[2]), []])
        elif words[0] == "property" and elements and len(words) == 3 and words[1] in _PLY_TYPES:
            elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
        elif (words[0] == "property" and elements and len(words) == 5 and words[1] == "list"
              and words[2] in _PLY_TYPES and words[3] in _PLY_TYPES):
            elements[-1][2].append((words[4], (_PLY_TYPES[words[2]], _PLY_TYPES[words[3]])))
        else:
            raise ValueError(f"unexpected PLY header line {line.strip()!r}")
    if fmt not in ("ascii", "binary_little_endian"):
        raise ValueError(f"PLY format {fmt!r} is not supported (ascii or binary_little_endian)")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise ValueError("the PLY file has no vertex element")
    vertex = elements[names.index("vertex")]
    props = [p for p, _ in vertex[2]]
    for axis in "xyz":
        if axis not in props:
            raise ValueError(f"the PLY vertex element has no property {axis!r}")
    if any(not isinstance(t, str) for _, t in vertex[2]):
        raise ValueError("PLY vertex elements with list properties are not supported")
    columns = [props.index(axis) for axis in "xyz"]
    if fmt == "ascii":
        words = body.split()
        at = 0
        for name, count, plist in elements:
            if name == "vertex":
                width = len(plist)
                chunk = words[at:at + count * width]
                if len(chunk) < count * width:
                    raise ValueError(f"the PLY file ends before its {count} vertices")
                values = np.array([float(w) for w in chunk], dtype=np.float64).reshape(count, width)
                return values[:, columns]
            for _ in range(count):
                for _, t in plist:
                    at += 1 + (int(words[at]) if not isinstance(t, str) else 0)
        raise AssertionError("unreachable")
    offset = 0
    for name, count, plist in elements:
        if name == "vertex":
            dtype = np.dtype([(p, "<" + t) for p, t in plist])
            if len(body) - offset < count * dtype.itemsize:
                raise ValueError(f"the PLY file ends before its {count} vertices")
            v = np.frombuffer(body, dtype=dtype, count=count, offset=offset)
            return np.stack([v[a].astype(np.float64) for a in "xyz"], axis=1)
        if all(isinstance(t, str) for _, t in plist):
            offset += count * np.dtype([(p, "<" + t) for p, t in plist]).itemsize
            continue
        for _ in range(count):
            for _, t in plist:
                if isinstance(t, str):
                    offset += np.dtype(t).itemsize
                else:
                    n = int(np.frombuffer(body, dtype="<" + t[0], count=1, offset=offset)[0])
                    offset += np.dtype(t[0]).itemsize + n * np.dtype(t[1]).itemsize
    raise AssertionError("unreachable")
