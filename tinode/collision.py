"""A robot's collision geometry, the pairs of links worth checking, and their kernel arrays.

:func:`build_collision_model` reads every ``<collision>`` element of a URDF
(sphere, box, cylinder, capsule; a mesh as its oriented bounding box where
trimesh reads the file, else the element is left unchecked and named) and
chooses the pairs as a setup assistant would: links on one rigid body (fixed
joints merged) or joined by one joint are left out, and so are pairs in
contact at the zero configuration or in at least :data:`ALWAYS` of random
ones; an SRDF's ``<disable_collisions>`` adds to that. The result is plain
data, stored in model files, and names links and joints rather than kernel
indices, so geometry read from one description fits any robot with the same
joints. :func:`collision_set` compiles it, with a scene, for the kernels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lxml import etree

from .errors import TinodeError
from .kernels import collision as _kc
from .kernels import distance as _dist
from .mjcf import mjcf_exclusions
from .optional import install_hint, installed, require
from .packages import resolve_mesh
from .pose import quat_to_matrix
from .robot import Robot, node_frames_chain, node_parents, robot_from_urdf

# A pair in contact in at least this share of random configurations is always
# in contact, so checking it tells nothing (MoveIt's setup assistant's rule).
ALWAYS = 0.95
# Random configurations the pair rule samples: resolves a 95 % share to about +-0.7 %.
PAIR_SAMPLES = 1000

_SHAPES = {"sphere": _dist.SPHERE, "capsule": _dist.CAPSULE, "box": _dist.BOX, "cylinder": _dist.CYLINDER}
SHAPE_NAMES = {v: k for k, v in _SHAPES.items()}


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _floats(text: str | None, count: int, where: str, default=None) -> np.ndarray:
    if text is None:
        if default is None:
            raise TinodeError(f"{where}: missing")
        return np.asarray(default, dtype=np.float64)
    try:
        values = np.array([float(v) for v in text.split()])
    except ValueError:
        raise TinodeError(f"{where}: not {count} numbers: {text!r}") from None
    if values.shape != (count,) or not np.isfinite(values).all():
        raise TinodeError(f"{where}: not {count} finite numbers: {text!r}")
    return values


def _origin(element, where: str) -> np.ndarray:
    T = np.eye(4)
    o = element.find("origin")
    if o is not None:
        T[:3, :3] = _rpy_matrix(_floats(o.get("rpy"), 3, f"{where} origin rpy", (0, 0, 0)))
        T[:3, 3] = _floats(o.get("xyz"), 3, f"{where} origin xyz", (0, 0, 0))
    return T


def _rt(T: np.ndarray) -> np.ndarray:
    return np.concatenate([T[:3, :3].reshape(9), T[:3, 3]])


def _from_rt(row) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(row[:9]).reshape(3, 3)
    T[:3, 3] = row[9:12]
    return T


@dataclass(frozen=True)
class CollisionModel:
    """Collision geometry per link and the link pairs to check.

    Attributes:
        links: (L,) names of the links that carry geometry.
        link_joint: (L,) the movable joint whose child frame carries each link ('' for the base frame).
        link_origin: (L, 12) each link's frame in that frame: rotation row-major, translation [m].
        geom_link: (G,) int index into ``links``; geom_type (G,) shape codes (kernels.distance);
        geom_size: (G, 3) sizes in the kernels' layout [m]; geom_origin: (G, 12) in the link frame.
        pairs: (Q, 2) int link index pairs that are checked.
        disabled: ((link, link, reason), ...) pairs left out: 'adjacent', 'default' (in contact at
            the zero configuration), 'always' (in contact in >= ALWAYS of random ones), 'srdf', or
            an MJCF's own ('mjcf-parent', 'mjcf-exclude', 'mjcf-contype').
        unchecked: ((link, why), ...) collision elements that could not be read.
    """

    links: tuple[str, ...]
    link_joint: tuple[str, ...]
    link_origin: np.ndarray
    geom_link: np.ndarray
    geom_type: np.ndarray
    geom_size: np.ndarray
    geom_origin: np.ndarray
    pairs: np.ndarray
    disabled: tuple[tuple[str, str, str], ...]
    unchecked: tuple[tuple[str, str], ...] = ()

    @property
    def n_geoms(self) -> int:
        return int(len(self.geom_type))

    def describe(self) -> dict:
        """JSON-ready plain data (what a model file stores)."""
        return {"links": list(self.links), "link_joint": list(self.link_joint),
                "link_origin": self.link_origin.tolist(), "geom_link": self.geom_link.tolist(),
                "geom_type": self.geom_type.tolist(), "geom_size": self.geom_size.tolist(),
                "geom_origin": self.geom_origin.tolist(), "pairs": self.pairs.tolist(),
                "disabled": [list(d) for d in self.disabled], "unchecked": [list(u) for u in self.unchecked]}

    def summary(self) -> str:
        """One line: links, primitives by shape, pairs checked and left out, elements unchecked."""
        shapes = ", ".join(f"{int((self.geom_type == c).sum())} {name}" for c, name in SHAPE_NAMES.items()
                           if (self.geom_type == c).any())
        text = (f"{len(self.links)} links, {self.n_geoms} primitives ({shapes or 'none'}), "
                f"{len(self.pairs)} link pairs checked, {len(self.disabled)} left out")
        if self.unchecked:
            text += f"; unchecked: {', '.join(sorted({link for link, _ in self.unchecked}))}"
        return text


def collision_from_description(stored: dict, where: str) -> CollisionModel:
    """The CollisionModel of :meth:`CollisionModel.describe`'s output.

    Raises:
        TinodeError: a missing entry or arrays that do not fit together.
    """
    try:
        links = tuple(stored["links"])
        model = CollisionModel(
            links=links, link_joint=tuple(stored["link_joint"]),
            link_origin=np.asarray(stored["link_origin"], dtype=np.float64).reshape(len(links), 12),
            geom_link=np.asarray(stored["geom_link"], dtype=np.int64).reshape(-1),
            geom_type=np.asarray(stored["geom_type"], dtype=np.int64).reshape(-1),
            geom_size=np.asarray(stored["geom_size"], dtype=np.float64).reshape(-1, 3),
            geom_origin=np.asarray(stored["geom_origin"], dtype=np.float64).reshape(-1, 12),
            pairs=np.asarray(stored["pairs"], dtype=np.int64).reshape(-1, 2),
            disabled=tuple(tuple(d) for d in stored["disabled"]),
            unchecked=tuple(tuple(u) for u in stored.get("unchecked", ())))
    except (KeyError, TypeError, ValueError) as exc:
        raise TinodeError(f"{where}: the model's collision entry is incomplete or inconsistent ({exc})") from None
    g = model.n_geoms
    if (len(model.link_joint) != len(links) or model.geom_link.shape != (g,) or model.geom_size.shape != (g, 3)
            or model.geom_origin.shape != (g, 12) or (g and not 0 <= model.geom_link.min() <= model.geom_link.max()
                                                       < len(links))
            or (len(model.pairs) and not 0 <= model.pairs.min() <= model.pairs.max() < len(links))):
        raise TinodeError(f"{where}: the model's collision entry does not fit together")
    return model


# ---------------------------------------------------------------- reading the URDF

@dataclass
class _Tree:
    """The URDF's links and joints as lxml reads them."""

    links: dict
    joints: list
    child_joint: dict


def _tree(text: str, where: str) -> _Tree:
    try:
        root = etree.fromstring(text.encode("utf-8"))
    except etree.XMLSyntaxError as exc:
        raise TinodeError(f"{where}: malformed XML: {exc}") from None
    links = {link.get("name"): link for link in root.findall("link")}
    joints = root.findall("joint")
    child_joint = {}
    for j in joints:
        child = j.find("child")
        if child is not None:
            child_joint[child.get("link")] = j
    return _Tree(links, joints, child_joint)


def _rest_value(joint) -> float:
    """A joint that no solve moves is held at 0, or at the nearer limit where 0 lies outside."""
    limit = joint.find("limit")
    if joint.get("type") in ("revolute", "prismatic") and limit is not None:
        lo, hi = float(limit.get("lower", 0)), float(limit.get("upper", 0))
        return min(max(0.0, lo), hi)
    return 0.0


def _joint_motion(joint, value: float) -> np.ndarray:
    T = np.eye(4)
    kind = joint.get("type")
    if value == 0.0 or kind not in ("revolute", "continuous", "prismatic"):
        return T
    axis_el = joint.find("axis")
    axis = np.array([1.0, 0, 0]) if axis_el is None else np.array([float(v) for v in axis_el.get("xyz").split()])
    axis /= np.linalg.norm(axis)
    if kind == "prismatic":
        T[:3, 3] = axis * value
    else:
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        T[:3, :3] = np.eye(3) + math.sin(value) * K + (1 - math.cos(value)) * K @ K
    return T


def node_joints(robot: Robot) -> tuple[str, ...]:
    """The URDF joint of each node of the robot's chain; a robot from an older model file, which does
    not store them, is compiled again from its URDF for them."""
    if robot.node_joints:
        return robot.node_joints
    again = robot_from_urdf(robot.urdf_text, ee=list(robot.ee_links), base=robot.base, name=robot.name)
    if not np.array_equal(again.chain.node_int, robot.chain.node_int):
        raise TinodeError(f"{robot.name}: the stored chain does not match its URDF")
    return again.node_joints


def _placements(tree: _Tree, robot: Robot, where: str) -> dict[str, tuple[str, np.ndarray]]:
    """Every link: (the robot's movable joint whose child frame carries it, or '' for the base frame;
    the link's frame in that one). Joints the robot does not move are held at their rest value."""
    nodes = set(node_joints(robot))
    cache: dict[str, tuple[str, np.ndarray]] = {}

    def up(link: str) -> tuple[str, np.ndarray]:
        """(carrier, T carrier->link) walking towards the root; carrier '' is the root."""
        if link in cache:
            return cache[link]
        j = tree.child_joint.get(link)
        if j is None:
            out = ("", np.eye(4))
        else:
            name = j.get("name")
            here = _origin(j, f"{where}: joint {name!r}")
            if name in nodes:
                out = (name, np.eye(4))
            else:
                carrier, T = up(j.find("parent").get("link"))
                out = (carrier, T @ here @ _joint_motion(j, _rest_value(j)))
        cache[link] = out
        return out

    if robot.base not in tree.links:
        raise TinodeError(f"{where}: the robot's base link {robot.base!r} is not in this URDF")
    base_carrier, base_T = up(robot.base)
    base_inv = np.linalg.inv(base_T)
    placed = {}
    for link in tree.links:
        carrier, T = up(link)
        # Links above the base, or on branches beside it, hang from the root, as the base does.
        placed[link] = (carrier, base_inv @ T) if carrier == base_carrier else (carrier, T)
    return placed


def _mesh_box(element, where: str, base_dir: Path | None):
    """(size (3,), T (4, 4)) of a mesh's oriented bounding box in the element's frame, or a reason it is unread."""
    mesh = element.find("geometry/mesh")
    name = mesh.get("filename", "")
    if not installed("trimesh"):
        return f"mesh {name}: trimesh is not installed ({install_hint('trimesh')}) to bound meshes"
    trimesh = require("trimesh")
    path, why = resolve_mesh(name, base_dir)
    if path is None:
        return f"mesh {name}: {why}"
    try:
        loaded = trimesh.load(str(path), force="mesh")
        scale = _floats(mesh.get("scale"), 3, f"{where} mesh scale", (1, 1, 1))
        loaded.apply_scale(scale)
        box = loaded.bounding_box_oriented
    except Exception as exc:  # trimesh raises many types on unreadable files
        return f"mesh {name}: unreadable ({type(exc).__name__})"
    return np.asarray(box.primitive.extents) / 2, np.asarray(box.primitive.transform)


def _primitive(element, where: str, base_dir: Path | None):
    """(shape, size (3,), T (4, 4) in the link frame) of one ``<collision>``, or a reason it is unread."""
    geometry = element.find("geometry")
    shape_el = None if geometry is None else next(iter(geometry), None)
    if shape_el is None:
        return "no geometry"
    kind = shape_el.tag
    T = _origin(element, where)
    if kind == "mesh":
        boxed = _mesh_box(element, where, base_dir)
        if isinstance(boxed, str):
            return boxed
        return _dist.BOX, boxed[0], T @ boxed[1]
    if kind not in _SHAPES:
        return f"unsupported geometry <{kind}>"

    def positive(attr: str) -> float:
        v = _floats(shape_el.get(attr), 1, f"{where} <{kind}> {attr}")[0]
        if not v > 0:
            raise TinodeError(f"{where} <{kind}> {attr}: must be positive, got {v:g}")
        return float(v)

    if kind == "sphere":
        size = (positive("radius"), 0.0, 0.0)
    elif kind == "box":
        full = _floats(shape_el.get("size"), 3, f"{where} <box> size")
        if not (full > 0).all():
            raise TinodeError(f"{where} <box> size: must be positive, got {shape_el.get('size')!r}")
        size = tuple(full / 2)
    else:
        size = (positive("radius"), positive("length") / 2, 0.0)
    return _SHAPES[kind], np.asarray(size, dtype=np.float64), T


def _fixed_groups(tree: _Tree) -> tuple[dict[str, int], set[tuple[int, int]]]:
    """Links joined by fixed joints as one group each ({link: group}), and the pairs of groups
    a single movable joint joins (sorted group pairs)."""
    index = {link: k for k, link in enumerate(tree.links)}
    # Union-find over link indices: a fixed joint merges its two ends.
    parent_of = {k: k for k in range(len(index))}

    def root(k):
        while parent_of[k] != k:
            parent_of[k] = parent_of[parent_of[k]]
            k = parent_of[k]
        return k

    ends = []
    for j in tree.joints:
        p, c = j.find("parent"), j.find("child")
        if p is None or c is None or p.get("link") not in index or c.get("link") not in index:
            continue
        a, b = index[p.get("link")], index[c.get("link")]
        if j.get("type") == "fixed":
            parent_of[root(a)] = root(b)
        else:
            ends.append((a, b))
    groups = {link: root(k) for link, k in index.items()}
    adjacent = {tuple(sorted((root(a), root(b)))) for a, b in ends}
    return groups, adjacent


def read_geometry(text: str, robot: Robot, where: str, base_dir: Path | None = None) -> dict:
    """The collision elements of a URDF document placed on ``robot``'s joints (no pairs yet).

    Returns a dict of CollisionModel's geometry fields (links, link_joint, link_origin,
    geom_*, unchecked), and "groups" (L,): each link's group of links joined by fixed
    joints, "adjacent": the pairs of groups one movable joint joins.
    Raises:
        TinodeError: malformed XML, a primitive with a missing or non-positive size.
    """
    tree = _tree(text, where)
    placed = _placements(tree, robot, where)
    links, joints, origins, unchecked = [], [], [], []
    g_link, g_type, g_size, g_origin = [], [], [], []
    for name, element in tree.links.items():
        found = []
        for c, col in enumerate(element.findall("collision")):
            got = _primitive(col, f"{where}: link {name!r} collision {c + 1}", base_dir)
            if isinstance(got, str):
                unchecked.append((name, got))
            else:
                found.append(got)
        if not found:
            continue
        carrier, T = placed[name]
        links.append(name)
        joints.append(carrier)
        origins.append(_rt(T))
        for shape, size, Tg in found:
            g_link.append(len(links) - 1)
            g_type.append(shape)
            g_size.append(size)
            g_origin.append(_rt(Tg))
    groups, adjacent = _fixed_groups(tree)
    return {"groups": np.array([groups[link] for link in links], dtype=np.int64), "adjacent": adjacent,
            "links": tuple(links), "link_joint": tuple(joints),
            "link_origin": np.array(origins).reshape(-1, 12), "geom_link": np.array(g_link, dtype=np.int64),
            "geom_type": np.array(g_type, dtype=np.int64), "geom_size": np.array(g_size).reshape(-1, 3),
            "geom_origin": np.array(g_origin).reshape(-1, 12), "unchecked": tuple(unchecked)}


# ---------------------------------------------------------------- the kernel arrays

def _link_nodes(model_links, link_joint, robot: Robot, where: str) -> np.ndarray:
    index = {name: k for k, name in enumerate(node_joints(robot))}
    nodes = []
    for link, joint in zip(model_links, link_joint):
        if joint and joint not in index:
            raise TinodeError(f"{where}: link {link!r} hangs from joint {joint!r}, which the robot does not move")
        nodes.append(index[joint] if joint else -1)
    return np.array(nodes, dtype=np.int64)


def _geom_arrays(robot: Robot, geo: dict, where: str) -> tuple[np.ndarray, np.ndarray]:
    """(geom_int, geom_float) of the robot's primitives, each placed in its node's frame."""
    nodes = _link_nodes(geo["links"], geo["link_joint"], robot, where)
    g_int = np.zeros((len(geo["geom_type"]), 2), dtype=np.int32)
    g_float = np.zeros((len(geo["geom_type"]), _kc.GEOM_FLOAT_COLS))
    for g, (link, shape) in enumerate(zip(geo["geom_link"], geo["geom_type"])):
        T = _from_rt(geo["link_origin"][link]) @ _from_rt(geo["geom_origin"][g])
        g_int[g] = (nodes[link], shape)
        g_float[g] = _kc.geom_row(shape, geo["geom_size"][g], T[:3, :3], T[:3, 3])
    return g_int, g_float


def _kernel_set(robot: Robot, g_int, g_float, pairs) -> _kc.CollisionSet:
    n_nodes = robot.chain.node_int.shape[0]
    return _kc.CollisionSet(frames=node_frames_chain(robot.chain, range(n_nodes)),
                            node_parent=node_parents(robot.chain).astype(np.int32),
                            geom_int=np.ascontiguousarray(g_int, dtype=np.int32),
                            geom_float=np.ascontiguousarray(g_float),
                            pairs=np.ascontiguousarray(np.asarray(pairs).reshape(-1, 2), dtype=np.int32))


def _geom_pairs(geom_link: np.ndarray, link_pairs) -> np.ndarray:
    out = [(ga, gb) for a, b in link_pairs
           for ga in np.flatnonzero(geom_link == a) for gb in np.flatnonzero(geom_link == b)]
    return np.array(out, dtype=np.int32).reshape(-1, 2)


def rest_configuration(robot: Robot) -> np.ndarray:
    """(dof,) the zero configuration, each joint clamped into its limits [rad, m]."""
    return np.clip(np.zeros(robot.dof), robot.lower, robot.upper)


def _contact_shares(cset: _kc.CollisionSet, groups: np.ndarray, n_groups: int, robot: Robot,
                    rng: np.random.Generator, samples: int) -> np.ndarray:
    """(n_groups,) share of random configurations in which a group of geometry pairs touches (min distance <= 0)."""
    d = _kc.pair_distances(cset, robot.uniform(samples, rng))
    touching = np.zeros((samples, n_groups), dtype=bool)
    np.logical_or.at(touching, (slice(None), groups), d <= 0)
    return touching.mean(axis=0)


def build_collision_model(robot: Robot, text: str | None = None, where: str | None = None,
                          base_dir: Path | None = None, srdf: str | Path | None = None,
                          srdf_only: bool = False, samples: int = PAIR_SAMPLES, seed: int = 0) -> CollisionModel | None:
    """The collision model of ``robot`` from a URDF's ``<collision>`` elements; None if it has none.

    Args:
        robot: the kinematic model the geometry rides on (its joints place the links).
        text: the URDF document holding the geometry (default the robot's own); another
            description of the same robot serves as long as the links hang from the same joints.
        where: how to name the document in messages; base_dir: where relative mesh paths start.
        srdf: an SRDF file whose ``<disable_collisions>`` leave pairs out, besides the default rule
            (``srdf_only``: instead of it).
        samples, seed: the random configurations of the 'always' rule.
    Raises:
        TinodeError: unreadable geometry or SRDF, an SRDF naming links the robot does not have.
    """
    where = where or robot.name
    geo = read_geometry(robot.urdf_text if text is None else text, robot, where, base_dir)
    links = geo["links"]
    if not links:
        return None
    nodes = _link_nodes(links, geo["link_joint"], robot, where)
    groups, adjacent = geo.pop("groups"), geo.pop("adjacent")
    disabled: dict[tuple[int, int], str] = {}
    candidates = []
    for a in range(len(links)):
        for b in range(a + 1, len(links)):
            if groups[a] == groups[b]:
                continue          # joined by fixed joints: one body
            if tuple(sorted((groups[a], groups[b]))) in adjacent:
                disabled[(a, b)] = "adjacent"
            elif nodes[a] != nodes[b]:
                candidates.append((a, b))
            # Else no joint the robot moves lies between them: their distance never changes, and a
            # pair in contact at rest would be left out as 'default' anyway.
    # Pairs a robot's MJCF says MuJoCo never collides (parent filter, <exclude>, contype/conaffinity).
    index = {name: k for k, name in enumerate(links)}
    for la, lb, why in mjcf_exclusions(robot):
        if la in index and lb in index:
            key = (min(index[la], index[lb]), max(index[la], index[lb]))
            if key in candidates:
                disabled[key] = why
                candidates.remove(key)
    if srdf is not None:
        for a, b, _ in read_srdf(srdf, links):
            key = (min(a, b), max(a, b))
            if key in candidates:
                disabled[key] = "srdf"
        candidates = [c for c in candidates if c not in disabled]
    if candidates and not srdf_only:
        g_int, g_float = _geom_arrays(robot, geo, where)
        pairs, groups = [], []
        for c, (a, b) in enumerate(candidates):
            gp = _geom_pairs(geo["geom_link"], [(a, b)])
            pairs.append(gp)
            groups.extend([c] * len(gp))
        cset = _kernel_set(robot, g_int, g_float, np.concatenate(pairs))
        groups = np.array(groups)
        at_rest = _kc.pair_distances(cset, rest_configuration(robot)[None])[0] <= 0
        touching_rest = np.zeros(len(candidates), dtype=bool)
        np.logical_or.at(touching_rest, groups, at_rest)
        shares = _contact_shares(cset, groups, len(candidates), robot, np.random.default_rng(seed), samples)
        for c, key in enumerate(candidates):
            if touching_rest[c]:
                disabled[key] = "default"
            elif shares[c] >= ALWAYS:
                disabled[key] = "always"
    checked = [c for c in candidates if c not in disabled]
    return CollisionModel(**{k: v for k, v in geo.items() if k != "unchecked"},
                          pairs=np.array(checked, dtype=np.int64).reshape(-1, 2),
                          disabled=tuple((links[a], links[b], why) for (a, b), why in sorted(disabled.items())),
                          unchecked=geo["unchecked"])


# ---------------------------------------------------------------- SRDF

def read_srdf(path: str | Path, links) -> list[tuple[int, int, str]]:
    """``<disable_collisions link1 link2 reason>`` of an SRDF as (index, index, reason) into ``links``.

    Pairs naming a link without geometry are dropped; a link the URDF lacks altogether is an error.
    Raises:
        TinodeError: unreadable XML, a missing attribute, a link that ``links`` does not hold.
    """
    path = Path(path)
    try:
        root = etree.fromstring(path.read_bytes())
    except (OSError, etree.XMLSyntaxError) as exc:
        raise TinodeError(f"{path}: not a readable SRDF: {exc}") from None
    index = {name: k for k, name in enumerate(links)}
    out = []
    for k, el in enumerate(root.iter("disable_collisions")):
        names = []
        for attr in ("link1", "link2"):
            name = el.get(attr)
            if not name:
                raise TinodeError(f"{path}:{el.sourceline}: disable_collisions #{k + 1}: missing {attr}")
            if name not in index:
                raise TinodeError(f"{path}:{el.sourceline}: disable_collisions #{k + 1}: {attr} {name!r} is not a "
                                  f"link with collision geometry ({', '.join(links)})")
            names.append(index[name])
        out.append((names[0], names[1], el.get("reason", "")))
    return out


_SRDF_REASONS = {"adjacent": "Adjacent", "default": "Default", "always": "Always", "srdf": "User",
                 "mjcf-parent": "User", "mjcf-exclude": "User", "mjcf-contype": "User"}


def to_srdf(model: CollisionModel, robot_name: str) -> str:
    """An SRDF document disabling the model's left-out pairs, with MoveIt's reason words."""
    lines = ['<?xml version="1.0"?>', f'<robot name="{robot_name}">']
    for a, b, why in model.disabled:
        lines.append(f'  <disable_collisions link1="{a}" link2="{b}" reason="{_SRDF_REASONS.get(why, why)}"/>')
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- with a scene

@dataclass(frozen=True)
class Compiled:
    """What a solve checks: the kernel arrays and what the user was told about them.

    cset: kernels.collision.CollisionSet; notes: lines for the user (pairs left out, links unchecked).
    """

    cset: _kc.CollisionSet
    notes: tuple[str, ...]


def collision_set(robot: Robot, model: CollisionModel | None, scene=None, self_collision: bool = True,
                  samples: int = 200, seed: int = 0) -> Compiled:
    """The kernel arrays of a robot's self-collision pairs and its pairs with a scene.

    Args:
        model: the robot's collision model (None: no robot geometry).
        scene: a :class:`tinode.scene.Scene` in the base frame, or None.
        self_collision: check the model's link pairs (False: the scene only).
        samples, seed: random configurations that find links touching a scene object in
            at least :data:`ALWAYS` of them (a base on its table): those pairs are left out, and said.
    """
    notes = []
    if model is None:
        g_int, g_float = np.zeros((0, 2), np.int32), np.zeros((0, _kc.GEOM_FLOAT_COLS))
        geom_link = np.zeros(0, dtype=np.int64)
        links: tuple = ()
    else:
        g_int, g_float = _geom_arrays(robot, vars(model), robot.name)
        geom_link, links = model.geom_link, model.links
        if model.unchecked:
            links_out = sorted({link for link, _ in model.unchecked})
            notes.append(f"{len(model.unchecked)} collision element(s) left unchecked, on {', '.join(links_out)} "
                         f"(first: {model.unchecked[0][1]}); `tinode collisions` lists them")
    pairs = _geom_pairs(geom_link, model.pairs) if model is not None and self_collision else np.zeros((0, 2), np.int32)
    if scene is not None and len(scene) and len(g_int):
        s_int = np.zeros((len(scene), 2), dtype=np.int32)
        s_int[:, 0] = -1
        s_int[:, 1] = scene.types
        s_float = np.stack([_kc.geom_row(t, size, _quat_matrix(p[3:]), p[:3])
                            for t, size, p in zip(scene.types, scene.sizes, scene.poses)])
        first = len(g_int)
        robot_g, scene_g = np.meshgrid(np.arange(first), np.arange(len(scene)), indexing="ij")
        scene_pairs = np.stack([robot_g.ravel(), first + scene_g.ravel()], axis=1).astype(np.int32)
        g_int, g_float = np.concatenate([g_int, s_int]), np.concatenate([g_float, s_float])
        # Links always touching an object are left out against it, and the user told once.
        link_of = geom_link[scene_pairs[:, 0]]
        groups = link_of * len(scene) + (scene_pairs[:, 1] - first)
        probe = _kernel_set(robot, g_int, g_float, scene_pairs)
        shares = _contact_shares(probe, groups, len(links) * len(scene), robot,
                                 np.random.default_rng(seed), samples)
        always = shares >= ALWAYS
        if always.any():
            told = sorted({(links[g // len(scene)], scene.names[g % len(scene)]) for g in np.flatnonzero(always)})
            notes.append("left out, touching in every configuration: " + ", ".join(f"{a} - {b}" for a, b in told[:10])
                         + (f" ({len(told)} pairs)" if len(told) > 10 else ""))
        scene_pairs = scene_pairs[~always[groups]]
        pairs = np.concatenate([pairs, scene_pairs])
    return Compiled(_kernel_set(robot, g_int, g_float, pairs), tuple(notes))


def _quat_matrix(q) -> np.ndarray:
    return quat_to_matrix(np.asarray(q, dtype=np.float64) / np.linalg.norm(q))
