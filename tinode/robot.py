"""A robot read from a URDF and compiled once into the flat arrays the kernels take.

``load_robot`` is the entry point: a built-in name or a robot description (URDF;
MJCF and xacro through :mod:`tinode.mjcf` and :mod:`tinode.xacrofile`, which turn
them into URDF), the base link and the end effectors. The result knows its active joints (the movable joints on
the paths from the base to the end effectors, in URDF order), their limits,
and computes batched FK and geometric Jacobians with one kernel launch.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lxml import etree

from . import robots as _robots
from .arrays import beside, numpy_on_cpu
from .errors import SettingError, TinodeError
from .kernels import fk as _fk
from .kernels.runtime import is_tensor
from .mjcf import compile_mjcf, mjcf_to_urdf
from .notes import note
from .optional import require
from .xacrofile import expand_xacro

_MOVABLE = ("revolute", "continuous", "prismatic")
_MAX_MIMIC_DEPTH = 16


def _parse_urdf(text: str, where: str):
    """yourdfpy's parse of a URDF document, meshes never opened."""
    yourdfpy = require("yourdfpy")     # it imports trimesh: a second or more, and robots from model files skip it
    logging.getLogger("yourdfpy").setLevel(logging.CRITICAL)
    data = text.encode("utf-8")
    try:
        # yourdfpy quietly re-parses broken XML in recovery mode; a strict parse
        # first makes malformed files an error instead of a guess.
        root = etree.fromstring(data)
    except etree.XMLSyntaxError as exc:
        raise TinodeError(f"{where}: malformed XML: {exc}") from None
    # Kinematics only: geometry goes to the collision reader, which also takes the <capsule> that yourdfpy
    # refuses.
    geometry = root.xpath("link/collision | link/visual")
    if geometry:
        for element in geometry:
            element.getparent().remove(element)
        data = etree.tostring(root)
    try:
        return yourdfpy.URDF.load(io.BytesIO(data), build_scene_graph=False,
                                  build_collision_scene_graph=False, load_meshes=False,
                                  load_collision_meshes=False)
    except Exception as exc:  # yourdfpy raises bare ValueError/KeyError/AttributeError on odd files
        raise TinodeError(f"{where}: not a readable URDF: {type(exc).__name__}: {exc}") from None


def _transform(origin) -> np.ndarray:
    return np.eye(4) if origin is None else np.asarray(origin, dtype=np.float64)


def _rt_row(T: np.ndarray) -> np.ndarray:
    return np.concatenate([T[:3, :3].reshape(9), T[:3, 3]])


def _names(items, limit: int = 40) -> str:
    items = list(items)
    shown = ", ".join(items[:limit])
    return shown + (f", ... ({len(items)} in all)" if len(items) > limit else "")


@dataclass(frozen=True)
class Robot:
    """A kinematic model: active joints, limits, end effectors, and batched FK.

    Attributes:
        name: built-in name or URDF file stem.
        urdf_text: the URDF document as read (kept so model files are self-contained).
        base: the link poses are expressed in.
        ee_links: end-effector link names, in the order poses are returned.
        joint_names: active joints in URDF order; q columns follow this order.
        joint_types: 'revolute' or 'prismatic' per active joint (continuous reads as revolute).
        lower, upper: (dof,) joint limits [rad or m]; continuous joints get -pi..pi.
        chain: the compiled tree (kernels.fk.Chain).
        node_joints: the URDF joint of each node of the chain (its frame is the joint's child
            link's); empty for a robot rebuilt from an older model file.
        source: what the URDF was made from, when it was: {"format": "mjcf" or "xacro", "file": its
            name, "text": the MJCF with its includes resolved (MJCF), "args" (xacro), ...}; empty for a
            URDF read as it is.
    """

    name: str
    urdf_text: str
    base: str
    ee_links: tuple[str, ...]
    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    chain: _fk.Chain = field(repr=False)
    node_joints: tuple[str, ...] = ()
    source: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def n_ee(self) -> int:
        return len(self.ee_links)

    @property
    def fingerprint(self) -> str:
        """sha256 of the kinematics that matter: URDF text, base, end effectors."""
        blob = json.dumps([self.urdf_text, self.base, list(self.ee_links)]).encode()
        return hashlib.sha256(blob).hexdigest()

    def _batch(self, q) -> tuple[np.ndarray, tuple]:
        """(N, dof) rows of (..., dof) ``q`` and its leading shape."""
        q = np.asarray(q)
        if not np.issubdtype(q.dtype, np.floating):
            q = q.astype(np.float64)
        if q.ndim == 0 or q.shape[-1] != self.dof:
            raise ValueError(f"{self.name}: q must have shape (..., {self.dof}), got {np.shape(q)}")
        return q.reshape(-1, self.dof), q.shape[:-1]

    def fk(self, q, out: np.ndarray | None = None) -> np.ndarray:
        """End-effector poses of joint configurations.

        Args:
            q: (..., dof) joint values [rad, m], e.g. (N, dof), (dof,) or a solve's (k, n, dof);
                float32 or float64.
            out: optional C-contiguous array of the return value's shape and
                dtype to write into (loops over large batches avoid fresh
                memory on every call).
        Returns:
            (..., n_ee, 7) poses x, y, z [m], qw, qx, qy, qz (qw >= 0) in the base frame, in the
            dtype of ``q``.
        """
        q, lead = self._batch(q)
        poses, _ = _fk.forward(self.chain, q, out=(_rows(out, lead), None))
        return _shaped(poses, out, lead)

    def fk_jacobian(self, q, out: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Poses and geometric Jacobians in one pass: ((..., n_ee, 7), (..., n_ee, 6, dof)) for
        (..., dof) ``q``.

        ``out`` is an optional (poses, jacobians) pair to write into, as for :meth:`fk`.
        """
        q, lead = self._batch(q)
        out = (None, None) if out is None else out
        poses, jac = _fk.forward(self.chain, q, with_jacobian=True, out=tuple(_rows(a, lead) for a in out))
        return _shaped(poses, out[0], lead), _shaped(jac, out[1], lead)

    def joint_frames(self, q) -> np.ndarray:
        """Poses of every movable joint's frame: (..., n_nodes, 7) for (..., dof) ``q``, in the order of
        :attr:`joint_parents` (the compiled tree's nodes, depth-first), base frame."""
        q, lead = self._batch(q)
        frames = _fk.forward(node_frames_chain(self.chain, range(self.chain.node_int.shape[0])),
                             np.ascontiguousarray(q, dtype=np.float64))[0]
        return frames.reshape(*lead, *frames.shape[1:])

    @property
    def joint_parents(self) -> np.ndarray:
        """(n_nodes,) the parent node of each node of :meth:`joint_frames` (-1: attached to the base)."""
        return node_parents(self.chain)

    def jacobian(self, q) -> np.ndarray:
        """Geometric Jacobians (..., n_ee, 6, dof) of (..., dof) ``q``: linear rows [m/rad] then angular,
        base frame."""
        return self.fk_jacobian(q)[1]

    def uniform(self, n: int, rng: np.random.Generator, dtype=np.float64) -> np.ndarray:
        """(n, dof) configurations drawn uniformly within the joint limits [rad, m]."""
        return (self.lower + (self.upper - self.lower) * rng.random((n, self.dof))).astype(dtype)

    @numpy_on_cpu
    def within_limits(self, q, tol: float = 1e-9) -> np.ndarray:
        """(...,) True where every joint of (..., dof) ``q`` lies within its limits (± tol); numpy or a tensor."""
        q = q if is_tensor(q) else np.asarray(q)
        return ((q >= beside(self.lower, q) - tol) & (q <= beside(self.upper, q) + tol)).all(-1)

    def describe(self) -> dict:
        """JSON-ready summary: what a model file stores to rebuild this robot.

        Besides the URDF it holds the compiled chain, so a model loads without
        parsing XML (:func:`robot_from_description`: no yourdfpy or trimesh import).
        """
        c = self.chain
        return {"name": self.name, "urdf": self.urdf_text, "base": self.base,
                "ee_links": list(self.ee_links), "joint_names": list(self.joint_names),
                "joint_types": list(self.joint_types), "lower": self.lower.tolist(), "upper": self.upper.tolist(),
                "chain": {"node_int": c.node_int.tolist(), "node_float": c.node_float.tolist(),
                          "ee_node": c.ee_node.tolist(), "ee_tip": c.ee_tip.tolist(), "n_slots": int(c.n_slots)},
                "node_joints": list(self.node_joints), **({"source": self.source} if self.source else {})}


def _rows(out, lead: tuple):
    """An ``out`` array of leading shape ``lead`` seen as (N, ...) rows, a view so that writes land in
    it (anything else goes on as it is, for the kernel's own check to refuse)."""
    if not isinstance(out, np.ndarray) or len(lead) == 1:
        return out
    if len(lead) == 0:
        return out[None]
    return out.reshape(-1, *out.shape[len(lead):]) if out.flags.c_contiguous else out


def _shaped(result: np.ndarray, out, lead: tuple) -> np.ndarray:
    """The array a caller gets: its own ``out`` where it gave one, else ``result`` in its leading shape."""
    return out if isinstance(out, np.ndarray) else result.reshape(*lead, *result.shape[1:])


def robot_from_description(stored: dict, where: str) -> Robot:
    """The Robot of :meth:`Robot.describe`'s output, from its compiled chain (no URDF parse).

    Raises:
        TinodeError: an entry that is missing or whose arrays do not fit together.
    """
    try:
        c = stored["chain"]
        names, ee_links = tuple(stored["joint_names"]), tuple(stored["ee_links"])
        dof, n_ee = len(names), len(ee_links)
        chain = _fk.Chain(node_int=np.asarray(c["node_int"], dtype=np.int32).reshape(-1, _fk.I_ANC + 2 * n_ee),
                          node_float=np.asarray(c["node_float"], dtype=np.float64).reshape(-1, _fk.NODE_FLOAT_COLS),
                          ee_node=np.asarray(c["ee_node"], dtype=np.int32).reshape(n_ee),
                          ee_tip=np.asarray(c["ee_tip"], dtype=np.float64).reshape(n_ee, 12),
                          n_slots=int(c["n_slots"]), dof=dof)
        robot = Robot(name=str(stored["name"]), urdf_text=str(stored["urdf"]), base=str(stored["base"]),
                      ee_links=ee_links, joint_names=names, joint_types=tuple(stored["joint_types"]),
                      lower=np.asarray(stored["lower"], dtype=np.float64).reshape(dof),
                      upper=np.asarray(stored["upper"], dtype=np.float64).reshape(dof), chain=chain,
                      node_joints=tuple(stored.get("node_joints", ())), source=dict(stored.get("source") or {}))
    except (KeyError, TypeError, ValueError) as exc:
        raise TinodeError(f"{where}: the model's robot entry is incomplete or inconsistent ({exc})") from None
    qidx = chain.node_int[:, _fk.I_QIDX]
    if chain.node_int.shape[0] == 0 or qidx.max() >= dof or qidx.min() < -1 or len(robot.joint_types) != dof:
        raise TinodeError(f"{where}: the model's compiled chain does not fit its {dof} joints")
    return robot


def robot_from_urdf(text: str, ee=None, base: str | None = None, name: str = "robot",
                    where: str | None = None) -> Robot:
    """Compile a URDF document into a :class:`Robot`.

    Args:
        text: the URDF XML.
        ee: an end-effector link name or a sequence of them; default the single
            leaf link below the base.
        base: the link poses are expressed in; default the root link.
        name: label used in messages and model files.
        where: how to name the source in error messages (default ``name``).
    """
    where = where or name
    urdf = _parse_urdf(text, where)
    joints = list(urdf.robot.joints)
    links = [link.name for link in urdf.robot.links]
    if not links:
        raise TinodeError(f"{where}: the URDF has no links")
    child_joint = {}
    for j in joints:
        if j.child in child_joint:
            raise TinodeError(f"{where}: link {j.child!r} is the child of two joints")
        for end in (j.parent, j.child):
            if end not in links:
                raise TinodeError(f"{where}: joint {j.name!r} names link {end!r}, which does not exist")
        child_joint[j.child] = j
    roots = [link for link in links if link not in child_joint]
    if len(roots) != 1:
        raise TinodeError(f"{where}: expected one root link, found {len(roots)}: {_names(roots)}")

    base = base or roots[0]
    if base not in links:
        raise TinodeError(f"{where}: unknown base link {base!r}; links are: {_names(links)}")

    def path_up(link: str) -> list | None:
        """Joints from ``base`` down to ``link`` (top first), or None if link is not below base."""
        chain = []
        while link != base:
            j = child_joint.get(link)
            if j is None:
                return None
            chain.append(j)
            link = j.parent
        return chain[::-1]

    if ee is None:
        parents = {j.parent for j in joints}
        leaves = [link for link in links if link not in parents and path_up(link) is not None
                  and link != base]
        if len(leaves) != 1:
            raise SettingError("ee", f"{where}: {len(leaves)} leaf links below {base!r}; choose the end "
                                     f"effector(s): {_names(leaves)}")
        ee_links = (leaves[0],)
    else:
        ee_links = (ee,) if isinstance(ee, str) else tuple(ee)
    if not ee_links:
        raise TinodeError(f"{where}: no end effector given")
    if len(set(ee_links)) != len(ee_links):
        raise TinodeError(f"{where}: end effector listed twice: {', '.join(ee_links)}")
    paths = []
    for link in ee_links:
        if link not in links:
            raise TinodeError(f"{where}: unknown end-effector link {link!r}; links are: {_names(links)}")
        path = path_up(link)
        if path is None:
            raise TinodeError(f"{where}: end effector {link!r} is not below the base link {base!r}")
        paths.append(path)

    order = {j.name: k for k, j in enumerate(joints)}
    by_name = {j.name: j for j in joints}
    for path in paths:
        for j in path:
            if j.type not in _MOVABLE + ("fixed",):
                raise TinodeError(f"{where}: joint {j.name!r} has type {j.type!r}; tinode supports "
                                  "revolute, continuous, prismatic and fixed joints")

    def leader(j):
        """(root leader joint, multiplier, offset) of a joint, following mimic chains."""
        mult, offset = 1.0, 0.0
        for _ in range(_MAX_MIMIC_DEPTH):
            if j.mimic is None:
                return j, mult, offset
            lead = by_name.get(j.mimic.joint)
            if lead is None or lead.type not in _MOVABLE:
                raise TinodeError(f"{where}: joint {j.name!r} mimics {j.mimic.joint!r}, "
                                  "which is not a movable joint")
            m = 1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier)
            o = 0.0 if j.mimic.offset is None else float(j.mimic.offset)
            mult, offset = mult * m, offset + mult * o
            j = lead
        raise TinodeError(f"{where}: mimic chain through {j.name!r} does not end")

    on_path = {j.name for path in paths for j in path if j.type in _MOVABLE}
    active = sorted({leader(by_name[n])[0].name for n in on_path}, key=order.__getitem__)
    qidx = {n: k for k, n in enumerate(active)}
    if not active:
        raise TinodeError(f"{where}: no movable joint between {base!r} and {', '.join(ee_links)}")

    lower, upper, types = [], [], []
    for n in active:
        j = by_name[n]
        if j.type == "continuous":
            lo, hi = -np.pi, np.pi
        else:
            if j.limit is None or j.limit.lower is None or j.limit.upper is None:
                raise TinodeError(f"{where}: joint {n!r} ({j.type}) has no <limit lower upper>")
            lo, hi = float(j.limit.lower), float(j.limit.upper)
            if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
                raise TinodeError(f"{where}: joint {n!r} has an empty or invalid range "
                                  f"[{lo}, {hi}]")
        lower.append(lo)
        upper.append(hi)
        types.append("prismatic" if j.type == "prismatic" else "revolute")

    chain, node_joints = _compile(paths, qidx, leader, where)
    return Robot(name=name, urdf_text=text, base=base, ee_links=ee_links,
                 joint_names=tuple(active), joint_types=tuple(types),
                 lower=np.array(lower), upper=np.array(upper), chain=chain, node_joints=tuple(node_joints))


def _node_path(chain: _fk.Chain, k: int) -> int:
    """An end effector whose path holds node ``k``."""
    n_ee = len(chain.ee_node)
    return next(e for e in range(n_ee) if chain.node_int[k, _fk.I_ANC + e])


def node_ancestry(chain: _fk.Chain, k: int) -> np.ndarray:
    """(n_nodes,) bool: the nodes from the root down to node ``k``, ``k`` included.

    Nodes are laid out depth-first, so along one end effector's path the
    ancestors of a node are the path's nodes up to it.
    """
    n = chain.node_int.shape[0]
    return chain.node_int[:, _fk.I_ANC + _node_path(chain, k)].astype(bool) & (np.arange(n) <= k)


def node_parents(chain: _fk.Chain) -> np.ndarray:
    """(n_nodes,) each node's parent node (-1 for a node on the base)."""
    parents = np.full(chain.node_int.shape[0], -1, dtype=np.int64)
    for k in range(len(parents)):
        above = np.flatnonzero(node_ancestry(chain, k))
        parents[k] = above[-2] if len(above) > 1 else -1
    return parents


def node_frames_chain(chain: _fk.Chain, nodes) -> _fk.Chain:
    """A chain whose "end effectors" are the frames of ``nodes`` (joint frames, no tip offset), for one FK launch."""
    nodes = list(nodes)
    n = chain.node_int.shape[0]
    node_int = np.zeros((n, _fk.I_ANC + 2 * len(nodes)), dtype=np.int32)
    node_int[:, :_fk.I_ANC] = chain.node_int[:, :_fk.I_ANC]
    for w, k in enumerate(nodes):
        node_int[:, _fk.I_ANC + w] = node_ancestry(chain, k)
    _fk.set_jacobian_modes(node_int)
    identity = np.concatenate([np.eye(3).reshape(9), np.zeros(3)])
    return _fk.Chain(node_int=node_int, node_float=chain.node_float, ee_node=np.array(nodes, dtype=np.int32),
                     ee_tip=np.tile(identity, (len(nodes), 1)), n_slots=chain.n_slots, dof=chain.dof)


def _compile(paths, qidx, leader, where) -> tuple[_fk.Chain, list[str]]:
    """Fold fixed joints away and lay the movable ones out depth-first as kernel arrays;
    the chain and the joint name of each node."""
    # Node per movable joint on any path; node parent and origin relative to it.
    nodes: dict[str, dict] = {}
    ee_info = []
    for path in paths:
        parent, T = None, np.eye(4)
        for j in path:
            T = T @ _transform(j.origin)
            if j.type == "fixed":
                continue
            if j.name not in nodes:
                nodes[j.name] = {"joint": j, "parent": parent, "origin": T, "children": []}
                if parent is not None:
                    nodes[parent]["children"].append(j.name)
            parent, T = j.name, np.eye(4)
        ee_info.append((parent, T))

    # Depth-first order, children in URDF (insertion) order, so a chain runs
    # node after node and only true branch points need a frame slot.
    roots = [n for n, v in nodes.items() if v["parent"] is None]
    ordered: list[str] = []
    stack = roots[::-1]
    while stack:
        n = stack.pop()
        ordered.append(n)
        stack.extend(nodes[n]["children"][::-1])
    index = {n: k for k, n in enumerate(ordered)}
    needs_slot = [n for k, n in enumerate(ordered)
                  if any(index[c] != k + 1 for c in nodes[n]["children"])]
    slot = {n: s for s, n in enumerate(needs_slot)}

    n_ee = len(paths)
    node_int = np.zeros((len(ordered), _fk.I_ANC + 2 * n_ee), dtype=np.int32)
    node_float = np.zeros((len(ordered), _fk.NODE_FLOAT_COLS))
    for k, n in enumerate(ordered):
        v = nodes[n]
        j = v["joint"]
        lead, mult, offset = leader(j)
        axis = np.array([1.0, 0.0, 0.0]) if j.axis is None else np.asarray(j.axis, dtype=np.float64)
        norm = np.linalg.norm(axis)
        if not norm > 0:
            raise TinodeError(f"{where}: joint {n!r} has a zero axis")
        parent = v["parent"]
        if parent is None:
            slot_in = _fk.SLOT_BASE
        elif index[parent] == k - 1:
            slot_in = _fk.SLOT_PREVIOUS
        else:
            slot_in = slot[parent]
        node_int[k, _fk.I_TYPE] = _fk.PRISMATIC if j.type == "prismatic" else _fk.REVOLUTE
        node_int[k, _fk.I_QIDX] = qidx.get(lead.name, -1)
        node_int[k, _fk.I_SLOT_IN] = slot_in
        node_int[k, _fk.I_SLOT_OUT] = slot.get(n, -1)
        node_float[k] = _fk.node_row(v["origin"], axis / norm, mult, offset,
                                     None if parent is None else node_float[index[parent]])
    for e, path in enumerate(paths):
        for j in path:
            if j.name in index:
                node_int[index[j.name], _fk.I_ANC + e] = 1
    _fk.set_jacobian_modes(node_int)
    ee_node = np.array([-1 if p is None else index[p] for p, _ in ee_info], dtype=np.int32)
    ee_tip = np.stack([_rt_row(T) for _, T in ee_info])
    return _fk.Chain(node_int=node_int, node_float=node_float, ee_node=ee_node, ee_tip=ee_tip,
                     n_slots=len(needs_slot), dof=len(qidx)), ordered


def robot_from_mjcf(path: str | Path, ee=None, base: str | None = None, name: str | None = None,
                    where: str | None = None) -> Robot:
    """A Robot of an MJCF file: MuJoCo compiles it, :mod:`tinode.mjcf` writes it as URDF.

    Its ``source`` holds {"format": "mjcf", "file", "text" (MuJoCo's rewrite, includes resolved),
    "exclusions", "unread"}.
    """
    path = Path(path)
    where = where or str(path)
    model, text, meshdir = compile_mjcf(path, where)
    name = name or path.stem
    made = mjcf_to_urdf(model, ee=ee, base=base, where=where, name=name, meshdir=meshdir, folder=path.parent)
    robot = robot_from_urdf(made.urdf_text, ee=list(made.ee_links), base=made.base, name=name,
                            where=f"{where} (as URDF)")
    for line in made.notes:
        note(line)
    source = {"format": "mjcf", "file": path.name, "text": text,
              "exclusions": [list(x) for x in made.exclusions], "unread": made.unread}
    return dataclasses.replace(robot, source=source)


def robot_from_xacro(path: str | Path, args=None, ee=None, base: str | None = None, name: str | None = None,
                     where: str | None = None) -> Robot:
    """A Robot of a xacro file: its expansion (:func:`tinode.xacrofile.expand_xacro`) read as URDF;
    ``source`` holds {"format": "xacro", "file", "args"}."""
    path = Path(path)
    where = where or str(path)
    text = expand_xacro(path, args, where)
    robot = robot_from_urdf(text, ee=ee, base=base, name=name or path.stem, where=f"{where} (expanded)")
    return dataclasses.replace(robot, source={"format": "xacro", "file": path.name, "args": dict(args or {})})


def load_robot(source: str | Path, ee=None, base: str | None = None, xacro_args=None) -> Robot:
    """A robot from a built-in name (see ``tinode robots``) or a robot description file.

    Args:
        source: built-in name ('panda', 'tocabi', 'planar3') or a path to a URDF, an MJCF file
            (MuJoCo's XML: a ``<mujoco>`` document, usually ``.xml``; needs the [mjcf] extra) or a
            ``.xacro`` file (needs the [xacro] extra).
        ee: end-effector link name(s) (MJCF: body or site names); default the built-in's end effectors,
            or the single leaf link (MJCF: body) below the base.
        base: base link (MJCF: body); default the built-in's base, or the root.
        xacro_args: {name: value} of the xacro file's arguments (``--xacro-arg name:=value``).
    Raises:
        TinodeError: unreadable file, unknown links, unsupported joints, xacro arguments for a file
            that is not xacro.
    """
    source = str(source)
    spec = _robots.builtin(source)
    path = Path(source)
    kind = None if spec is not None or not path.is_file() else _format_of(path)
    if xacro_args and kind != "xacro":
        raise TinodeError(f"--xacro-arg: {source} is not a .xacro file")
    if spec is not None:
        text = spec.urdf_path.read_text(encoding="utf-8")
        return robot_from_urdf(text, ee=ee or spec.ee, base=base or spec.base, name=source,
                               where=f"built-in robot {source!r}")
    if not path.exists():
        raise TinodeError(f"{source}: no such file, and not a built-in robot "
                          f"({', '.join(_robots.names())})")
    if kind == "mjcf":
        return robot_from_mjcf(path, ee=ee, base=base, name=path.stem, where=source)
    if kind == "xacro":
        name = path.stem.removesuffix(".urdf") or path.stem
        return robot_from_xacro(path, xacro_args or {}, ee=ee, base=base, name=name, where=source)
    try:
        text = path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TinodeError(f"{source}: cannot read: {exc}") from None
    return robot_from_urdf(text, ee=ee, base=base, name=path.stem, where=source)


def _format_of(path: Path) -> str:
    """'xacro' (by the name), 'mjcf' (a <mujoco> document) or 'urdf' (anything else, a <robot> document
    named .xml too)."""
    if path.suffix.lower() == ".xacro":
        return "xacro"
    try:
        for _, element in etree.iterparse(str(path), events=("start",)):
            return "mjcf" if element.tag == "mujoco" else "urdf"
    except (OSError, etree.XMLSyntaxError):
        pass
    return "urdf"           # the URDF reader names what is wrong with it
