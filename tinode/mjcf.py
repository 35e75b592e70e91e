"""MJCF (MuJoCo's XML) read through MuJoCo's own compiler and written out as an equivalent URDF.

MuJoCo compiles the file (``mujoco.MjSpec``: includes, ``<default>`` classes, ``<compiler angle>``,
``<frame>`` elements and ``childclass`` mean what MuJoCo says), and the compiled model is translated:

- each body is a link of its name; a body without joints hangs from its parent by a fixed joint;
- a hinge is a revolute joint (continuous where it is not limited), a slide a prismatic one, each turning
  about MuJoCo's anchor (``jnt_pos``) and axis (``jnt_axis``) in the body frame: the URDF joint sits at the
  anchor and a fixed joint goes back to the body's own frame; several joints of one body are a chain of
  links ``BODY__JOINT``, applied in MuJoCo's order. Joint values are MuJoCo's ``qpos`` (a joint's ``ref``
  is folded into its origin), limits its ``range``;
- each site is a link fixed to its body, so an end effector may be a body or a site;
- geoms MuJoCo can collide (contype or conaffinity set, or named by a ``<pair>``) are ``<collision>``
  elements: sphere, box (full edge lengths), cylinder (full length), capsule as ``<capsule radius length>``
  (the length of its cylinder part), an ellipsoid as its bounding sphere, a mesh as the box MuJoCo bounds
  its compiled vertices with; planes, height fields and SDFs are not read (named once);
- a free joint above the end effectors: the chain starts at the body below it (said once); a free or ball
  joint between the base and an end effector is refused, naming the joint. Bodies below other free joints
  (loose objects) are left out; a ball joint off the chain is held at its reference.

The generated URDF is what the Robot is compiled from and what model files rebuild it from; MuJoCo's own
rewrite of the file (includes resolved) rides along in ``Robot.source`` with the pairs MuJoCo never
collides (:func:`mjcf_exclusions`). Needs the ``mujoco`` package (``pip install 'tinode[mjcf]'``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .errors import SettingError, TinodeError
from .optional import require

# mjtJoint and mjtGeom codes (stable across MuJoCo 2 and 3).
_FREE, _BALL, _SLIDE, _HINGE = 0, 1, 2, 3
_PLANE, _HFIELD, _SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX, _MESH, _SDF = range(9)
_UNREAD = {_PLANE: "plane", _HFIELD: "hfield", _SDF: "sdf"}
_DSBL_FILTERPARENT = 1 << 9   # mjDSBL_FILTERPARENT


def _one_line(text: str) -> str:
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip())


def compile_mjcf(path: str | Path, where: str | None = None):
    """(MjModel, MuJoCo's rewrite of the file with its includes resolved or None, its meshdir) of an MJCF file.

    Raises:
        TinodeError: the file does not compile (MuJoCo's message, in one line, naming the file).
    """
    where = where or str(path)
    mujoco = require("mujoco", f"{where}: reading MJCF")
    try:
        spec = mujoco.MjSpec.from_file(str(path))
        try:
            model = spec.compile()
        except ValueError as exc:
            if "mass and inertia" not in str(exc):
                raise
            # A kinematic model (bodies without geoms or inertials): masses do not move a pose, so give
            # them the least MuJoCo takes rather than refuse the file.
            spec.compiler.boundmass, spec.compiler.boundinertia = 1e-6, 1e-12
            model = spec.compile()
    except Exception as exc:  # MuJoCo raises ValueError with its compiler's text
        raise TinodeError(f"{where}: MuJoCo cannot compile it: {_one_line(exc)}") from None
    try:
        text = spec.to_xml()
    except Exception:  # a model MuJoCo compiles but cannot write back (plugins): keep none
        text = None
    return model, text, spec.meshdir or ""


# ---------------------------------------------------------------- transforms

def _quat_matrix(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _pose(pos, quat) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _quat_matrix(quat)
    T[:3, 3] = pos
    return T


def _shift(v) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = v
    return T


def _turn(axis, angle: float) -> np.ndarray:
    """Rotation by ``angle`` about the unit ``axis`` (Rodrigues)."""
    T = np.eye(4)
    if angle == 0.0:
        return T
    x, y, z = axis
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    T[:3, :3] = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
    return T


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rpy_of(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll, pitch, yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix, accurate to rounding
    at and near pitch = +-90 deg too (yaw first, then pitch and roll from what is left)."""
    yaw = math.atan2(R[1, 0], R[0, 0])
    M = _rz(-yaw) @ R
    pitch = math.atan2(-M[2, 0], M[0, 0])
    M = _ry(-pitch) @ M
    return math.atan2(M[2, 1], M[1, 1]), pitch, yaw


def _num(v: float) -> str:
    v = float(v)
    return "0" if v == 0 else repr(v)


def _origin(T: np.ndarray) -> str:
    if np.array_equal(T, np.eye(4)):
        return ""
    xyz = " ".join(_num(v) for v in T[:3, 3])
    rpy = " ".join(_num(v) for v in rpy_of(T[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


# ---------------------------------------------------------------- translation

@dataclass
class MjcfUrdf:
    """A compiled MJCF model as URDF.

    Attributes:
        urdf_text: the URDF document.
        base: its link the poses are expressed in; ee_links: the end effectors' links (bodies or sites).
        exclusions: (link, link, reason) pairs MuJoCo never collides: "mjcf-parent" (a body and its parent,
            MuJoCo's filterparent), "mjcf-exclude" (an <exclude>), "mjcf-contype" (no two of their geoms
            pass the contype/conaffinity test); pairs on one rigid body are left to the pair rule.
        unread: geoms not written as collision geometry, with why.
        notes: what the user should hear of the translation (the chain starts below a free joint, bodies
            left out, geoms not read), one line each.
    """

    urdf_text: str
    base: str
    ee_links: tuple[str, ...]
    exclusions: list = field(default_factory=list)
    unread: list = field(default_factory=list)
    notes: list = field(default_factory=list)


def _names(items, limit: int = 30) -> str:
    items = list(items)
    return ", ".join(items[:limit]) + (f", ... ({len(items)} in all)" if len(items) > limit else "")


class _Names:
    """Unique names per namespace: the first use of a name keeps it, later ones get a suffix."""

    def __init__(self):
        self.taken: set[str] = set()

    def take(self, want: str) -> str:
        name, k = want, 1
        while name in self.taken:
            k += 1
            name = f"{want}_{k}"
        self.taken.add(name)
        return name


def mjcf_to_urdf(model, ee=None, base: str | None = None, where: str = "model", name: str = "robot",
                 meshdir: str = "", folder: str | Path | None = None) -> MjcfUrdf:
    """Translate a compiled MuJoCo model (``mujoco.MjModel``) into a URDF for the chain to ``ee``.

    Args:
        model: the compiled model.
        ee: end-effector body or site name(s); default the single leaf body below the base.
        base: the body poses are expressed in; default the world, or the body below a free joint that
            lies above the end effectors.
        where: how to name the source in messages; name: the URDF's robot name.
        meshdir, folder: the MJCF's ``<compiler meshdir>`` and its file's folder: visual mesh names are
            written relative to that folder, so a viewer given it finds them.
    Raises:
        TinodeError: an end effector that is neither a body nor a site, a base that is no body, a free or
            ball joint between the base and an end effector.
        SettingError: ("ee") no end effector given and not exactly one leaf body.
    """
    mujoco = require("mujoco", "reading MJCF")
    m = model
    obj = mujoco.mjtObj
    notes: list[str] = []

    def mj_name(kind, i):
        return mujoco.mj_id2name(m, kind, i) or ""

    body_names = [mj_name(obj.mjOBJ_BODY, i) or ("world" if i == 0 else f"body{i}") for i in range(m.nbody)]
    site_names = [mj_name(obj.mjOBJ_SITE, i) or f"site{i}" for i in range(m.nsite)]
    parent = [int(p) for p in m.body_parentid]
    body_id = {n: i for i, n in enumerate(body_names)}
    site_id = {n: i for i, n in enumerate(site_names)}
    joints_of = [list(range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])) for b in range(m.nbody)]
    jtype = [int(t) for t in m.jnt_type]
    jnames = _Names()
    for j in range(m.njnt):               # MuJoCo's names first, so that they are kept as they are
        jnames.take(mj_name(obj.mjOBJ_JOINT, j))
    joint_names = [mj_name(obj.mjOBJ_JOINT, j)
                   or jnames.take(f"{body_names[m.jnt_bodyid[j]]}_joint{j - m.body_jntadr[m.jnt_bodyid[j]]}")
                   for j in range(m.njnt)]

    def up(b: int) -> list[int]:
        """Bodies from ``b`` up to the world, ``b`` first."""
        out = [b]
        while out[-1] != 0:
            out.append(parent[out[-1]])
        return out

    # End effectors: bodies or sites, as (name, body, site or None).
    if ee is None:
        wanted = None
    else:
        wanted = (ee,) if isinstance(ee, str) else tuple(ee)
        if not wanted:
            raise TinodeError(f"{where}: no end effector given")
        if len(set(wanted)) != len(wanted):
            raise TinodeError(f"{where}: end effector listed twice: {', '.join(wanted)}")
    if base is not None and base not in body_id:
        raise TinodeError(f"{where}: unknown base body {base!r}; bodies are: {_names(body_names)}")

    ends = []
    for e in wanted or ():
        if e in body_id:
            ends.append((e, body_id[e], None))
        elif e in site_id:
            ends.append((e, int(m.site_bodyid[site_id[e]]), site_id[e]))
        else:
            raise TinodeError(f"{where}: end effector {e!r} is neither a body nor a site; bodies are: "
                              f"{_names(body_names)}; sites: {_names(site_names) or 'none'}")

    def free_above(b: int):
        """(the body, its free joint) of the free joint at or above body ``b``, or None."""
        for a in up(b):
            for j in joints_of[a]:
                if jtype[j] == _FREE:
                    return a, j
        return None

    base_id = None if base is None else body_id[base]
    if wanted is None:
        start = 0 if base_id is None else base_id
        below = [b for b in range(m.nbody) if b != start and start in up(b)]
        leaves = [b for b in below if not any(parent[c] == b for c in range(1, m.nbody))]
        if base_id is None:   # loose objects (below free joints) are no end effector unless nothing else is
            fixed = [b for b in leaves if free_above(b) is None]
            leaves = fixed or leaves
        if len(leaves) != 1:
            raise SettingError("ee", f"{where}: {len(leaves)} leaf bodies below {body_names[start]!r}; choose "
                                     f"the end effector(s), a body or a site: {_names(body_names[b] for b in leaves)}")
        ends = [(body_names[leaves[0]], leaves[0], None)]

    # The base: given, or the world, or the body below a free joint above every end effector.
    if base_id is None:
        frees = {free_above(b) for _, b, _ in ends}
        if len(frees) > 1:
            raise TinodeError(f"{where}: the end effectors hang from different free joints "
                              f"({_names(joint_names[f[1]] if f else 'the world' for f in frees)}); "
                              "give --base")
        free = frees.pop()
        if free is not None:
            base_id = free[0]
            notes.append(f"{where}: the chain starts at body {body_names[base_id]!r}, below its free joint "
                         f"{joint_names[free[1]]!r}")
        else:
            base_id = 0
    for e, b, _ in ends:
        path = up(b)
        if base_id not in path:
            raise TinodeError(f"{where}: end effector {e!r} is not below the base body {body_names[base_id]!r}")
        for a in path[:path.index(base_id)]:
            for j in joints_of[a]:
                if jtype[j] in (_FREE, _BALL):
                    kind = "free" if jtype[j] == _FREE else "ball"
                    raise TinodeError(f"{where}: joint {joint_names[j]!r} (body {body_names[a]!r}) is a {kind} "
                                      f"joint on the chain from {body_names[base_id]!r} to {e!r}; tinode reads "
                                      "hinge and slide joints")

    on_chain = set()
    for _, b, _ in ends:
        path = up(b)
        on_chain.update(j for a in path[:path.index(base_id)] for j in joints_of[a])

    # The bodies the URDF holds: below the root (the world, or the free body above the base), less the
    # bodies below other free joints.
    free = free_above(base_id)
    root = 0 if free is None else free[0]
    kept = []
    left_out = []
    for b in range(m.nbody):
        chain = up(b)
        if root not in chain:
            continue
        if any(jtype[j] == _FREE for a in chain[:chain.index(root)] for j in joints_of[a]):
            if any(jtype[j] == _FREE for j in joints_of[b]):
                left_out.append(body_names[b])
            continue
        kept.append(b)
    if left_out:
        notes.append(f"{where}: left out the bodies below free joints off the chain: {_names(left_out)}")

    links = _Names()
    link_of_body = {b: links.take(body_names[b]) for b in kept}
    lines = [f"<robot name={quoteattr(name)}>"]
    joints_xml: list[str] = []
    held_balls = []

    def joint_xml(jname, kind, parent_link, child_link, T, axis=None, limit=None):
        out = [f"  <joint name={quoteattr(jname)} type=\"{kind}\">",
               f"    <parent link={quoteattr(parent_link)}/><child link={quoteattr(child_link)}/>"]
        if _origin(T):
            out.append("    " + _origin(T))
        if axis is not None:
            out.append(f"    <axis xyz=\"{' '.join(_num(v) for v in axis)}\"/>")
        if limit is not None:
            out.append(f"    <limit lower=\"{_num(limit[0])}\" upper=\"{_num(limit[1])}\" effort=\"0\" "
                       "velocity=\"0\"/>")
        out.append("  </joint>")
        joints_xml.append("\n".join(out))

    extra_links: list[str] = []
    for b in kept:
        if b == root:
            continue
        B = _pose(m.body_pos[b], m.body_quat[b])
        moving = [j for j in joints_of[b] if jtype[j] in (_HINGE, _SLIDE)]
        held_balls += [joint_names[j] for j in joints_of[b] if jtype[j] == _BALL]
        prev_link, T = link_of_body[parent[b]], B
        if not moving:
            joint_xml(jnames.take(f"{body_names[b]}_weld"), "fixed", prev_link, link_of_body[b], T)
        for k, j in enumerate(moving):
            axis = np.asarray(m.jnt_axis[j], dtype=np.float64)
            axis = axis / np.linalg.norm(axis)
            anchor = np.asarray(m.jnt_pos[j], dtype=np.float64)
            ref = float(m.qpos0[m.jnt_qposadr[j]])
            if jtype[j] == _HINGE:
                T = T @ _shift(anchor) @ _turn(axis, -ref)
            else:
                T = T @ _shift(anchor) @ _shift(-ref * axis)
            last = k == len(moving) - 1
            if last and not anchor.any():
                child = link_of_body[b]
            else:
                child = links.take(f"{body_names[b]}__{joint_names[j]}")
                extra_links.append(child)
            if jtype[j] == _HINGE:
                limited = bool(m.jnt_limited[j])
                kind, limit = ("revolute", m.jnt_range[j]) if limited else ("continuous", None)
            else:
                kind, limit = "prismatic", (m.jnt_range[j] if m.jnt_limited[j] else None)
                if limit is None and j in on_chain:
                    raise TinodeError(f"{where}: slide joint {joint_names[j]!r} on the chain has no range; "
                                      "give it limited=\"true\" range=\"LOW HIGH\"")
            joint_xml(joint_names[j], kind, prev_link, child, T, axis, limit)
            prev_link, T = child, _shift(-anchor)
            if last and child != link_of_body[b]:
                joint_xml(jnames.take(f"{body_names[b]}_anchor"), "fixed", child, link_of_body[b], T)
    if held_balls:
        notes.append(f"{where}: ball joints off the chain held at their reference: {_names(held_balls)}")

    # Sites: links fixed to their bodies (a site named like a body gets a suffix, said where it is an end
    # effector).
    site_link = {}
    kept_set = set(kept)
    for s in range(m.nsite):
        b = int(m.site_bodyid[s])
        if b not in kept_set:
            continue
        site_link[s] = links.take(site_names[s])
        joint_xml(jnames.take(f"{site_names[s]}_site"), "fixed", link_of_body[b], site_link[s],
                  _pose(m.site_pos[s], m.site_quat[s]))
    ee_links = []
    for e, b, s in ends:
        ee_links.append(link_of_body[b] if s is None else site_link[s])
        if s is not None and site_link[s] != e:
            notes.append(f"{where}: site {e!r} is link {site_link[s]!r} (a body has its name)")

    # Geoms: collision elements of their body's link.
    geom_names = [mj_name(obj.mjOBJ_GEOM, g) for g in range(m.ngeom)]
    paired = {int(g) for g in np.concatenate([m.pair_geom1, m.pair_geom2])} if m.npair else set()
    collides = [bool(m.geom_contype[g] or m.geom_conaffinity[g]) or g in paired for g in range(m.ngeom)]
    per_body: dict[int, list[str]] = {b: [] for b in kept}
    geom_bodies: dict[int, list[int]] = {b: [] for b in kept}
    unread = []
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        if b not in kept_set or not collides[g]:
            continue
        label = geom_names[g] or f"geom{g} of {body_names[b]}"
        kind, size = int(m.geom_type[g]), np.asarray(m.geom_size[g], dtype=np.float64)
        T = _pose(m.geom_pos[g], m.geom_quat[g])
        if kind in _UNREAD:
            unread.append((label, _UNREAD[kind]))
            continue
        if kind == _SPHERE:
            shape = f'<sphere radius="{_num(size[0])}"/>'
        elif kind == _ELLIPSOID:
            shape = f'<sphere radius="{_num(size.max())}"/>'
        elif kind == _CAPSULE:
            shape = f'<capsule radius="{_num(size[0])}" length="{_num(2 * size[1])}"/>'
        elif kind == _CYLINDER:
            shape = f'<cylinder radius="{_num(size[0])}" length="{_num(2 * size[1])}"/>'
        elif kind == _BOX:
            shape = f'<box size="{" ".join(_num(2 * v) for v in size)}"/>'
        elif kind == _MESH:
            aabb = np.asarray(m.geom_aabb[g], dtype=np.float64)
            T = T @ _shift(aabb[:3])
            shape = f'<box size="{" ".join(_num(2 * v) for v in aabb[3:])}"/>'
        else:
            unread.append((label, f"geom type {kind}"))
            continue
        origin = _origin(T)
        gname = f" name={quoteattr(geom_names[g])}" if geom_names[g] else ""
        per_body[b].append(f"    <collision{gname}>{origin}<geometry>{shape}</geometry></collision>")
        geom_bodies[b].append(g)
    if unread:
        notes.append(f"{where}: geoms not read as collision geometry: "
                     f"{_names(f'{label} ({why})' for label, why in unread)}")
    visuals = _visuals(m, kept_set, meshdir, None if folder is None else Path(folder).resolve())

    for b in kept:
        if per_body[b] or visuals.get(b):
            lines.append(f"  <link name={quoteattr(link_of_body[b])}>")
            lines.extend(visuals.get(b, []))
            lines.extend(per_body[b])
            lines.append("  </link>")
        else:
            lines.append(f"  <link name={quoteattr(link_of_body[b])}/>")
    lines.extend(f"  <link name={quoteattr(n)}/>" for n in extra_links)
    lines.extend(f"  <link name={quoteattr(site_link[s])}/>" for s in sorted(site_link))
    lines.extend(joints_xml)
    lines.append("</robot>")
    exclusions = _exclusions(m, geom_bodies, link_of_body)
    return MjcfUrdf(urdf_text="\n".join(lines) + "\n", base=link_of_body[base_id], ee_links=tuple(ee_links),
                    exclusions=exclusions, unread=[f"{label} ({why})" for label, why in unread], notes=notes)


def _visuals(m, bodies: set[int], meshdir: str, folder: Path | None) -> dict[int, list[str]]:
    """{body: <visual> elements} of the geoms MuJoCo draws by default (groups 0 to 2, not transparent), for
    the viewer: primitives (a capsule as a cylinder and two spheres, an ellipsoid as its bounding sphere)
    and mesh files, named relative to the MJCF file's folder (``meshdir`` joined in) and placed and scaled
    so that MuJoCo's recentring of the mesh is undone."""
    out: dict[int, list[str]] = {}
    paths = bytes(m.paths) if hasattr(m, "paths") else b""
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        if b not in bodies or m.geom_group[g] > 2 or m.geom_rgba[g][3] == 0:
            continue
        kind, size = int(m.geom_type[g]), np.asarray(m.geom_size[g], dtype=np.float64)
        T = _pose(m.geom_pos[g], m.geom_quat[g])
        parts = []                                   # (T, geometry)
        if kind in (_SPHERE, _ELLIPSOID):
            parts.append((T, f'<sphere radius="{_num(size[:1 if kind == _SPHERE else 3].max())}"/>'))
        elif kind in (_CYLINDER, _CAPSULE):
            parts.append((T, f'<cylinder radius="{_num(size[0])}" length="{_num(2 * size[1])}"/>'))
            if kind == _CAPSULE:
                parts += [(T @ _shift((0, 0, z)), f'<sphere radius="{_num(size[0])}"/>') for z in (-size[1], size[1])]
        elif kind == _BOX:
            parts.append((T, f'<box size="{" ".join(_num(2 * v) for v in size)}"/>'))
        elif kind == _MESH and m.geom_dataid[g] >= 0 and hasattr(m, "mesh_pathadr"):
            k = int(m.geom_dataid[g])
            start = int(m.mesh_pathadr[k])
            if start < 0:
                continue
            file = paths[start:paths.index(b"\0", start)].decode()
            name = file if Path(file).is_absolute() or not meshdir else str(Path(meshdir) / file)
            if folder is not None and Path(name).is_absolute():
                try:
                    name = str(Path(name).relative_to(folder))
                except ValueError:
                    pass
            recentred = _pose(m.mesh_pos[k], m.mesh_quat[k])
            scale = " ".join(_num(v) for v in m.mesh_scale[k]) if hasattr(m, "mesh_scale") else "1 1 1"
            parts.append((T @ np.linalg.inv(recentred), f"<mesh filename={quoteattr(name)} scale=\"{scale}\"/>"))
        rgba = " ".join(_num(round(float(v), 6)) for v in m.geom_rgba[g])
        for T_part, shape in parts:
            out.setdefault(b, []).append(
                f"    <visual>{_origin(T_part)}<geometry>{shape}</geometry>"
                f"<material name=\"mj_geom{g}\"><color rgba=\"{rgba}\"/></material></visual>")
    return out


def _exclusions(m, geom_bodies: dict[int, list[int]], link_of_body: dict[int, str]) -> list:
    """(link, link, reason) of the body pairs MuJoCo never collides (see :class:`MjcfUrdf`)."""
    bodies = [b for b, gs in geom_bodies.items() if gs]
    weld = [int(w) for w in m.body_weldid]
    parent = [int(p) for p in m.body_parentid]
    filter_parent = not (int(m.opt.disableflags) & _DSBL_FILTERPARENT)
    signatures = {int(s) for s in m.exclude_signature} if m.nexclude else set()
    explicit = set()
    for g1, g2 in zip(m.pair_geom1, m.pair_geom2):
        b1, b2 = int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2])
        explicit.add((min(b1, b2), max(b1, b2)))
    out = []
    for i, a in enumerate(bodies):
        for b in bodies[i + 1:]:
            lo, hi = min(a, b), max(a, b)
            if weld[a] == weld[b] or (lo, hi) in explicit:
                continue
            wa, wb = weld[a], weld[b]
            if filter_parent and wa != 0 and wb != 0 and (wa == weld[parent[wb]] or wb == weld[parent[wa]]):
                why = "mjcf-parent"
            elif ((lo << 16) + hi) in signatures or ((hi << 16) + lo) in signatures:
                why = "mjcf-exclude"
            elif not any((m.geom_contype[g1] & m.geom_conaffinity[g2]) or (m.geom_contype[g2] & m.geom_conaffinity[g1])
                         for g1 in geom_bodies[a] for g2 in geom_bodies[b]):
                why = "mjcf-contype"
            else:
                continue
            out.append((link_of_body[a], link_of_body[b], why))
    return out


def mjcf_exclusions(robot) -> list[tuple[str, str, str]]:
    """(link, link, reason) of the link pairs MuJoCo never collides, for a Robot read from MJCF
    (empty for any other): the pair rule's extra input (see :class:`MjcfUrdf` for the reasons)."""
    source = getattr(robot, "source", None) or {}
    return [tuple(x) for x in source.get("exclusions", [])]
