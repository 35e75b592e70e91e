"""A 3D viewer in the browser for solve and path results (viser, the optional ``[view]`` extra).

The robot is drawn as capsules between its joint frames (what URDFs without
meshes, like the built-ins, need): each capsule is a mesh fixed in its parent
joint's frame, sent once, so showing another configuration only moves the
frames, n_nodes poses per robot. For a path every waypoint's frames are
computed up front (one batched FK), so playing sends nothing heavier than a
joint vector's worth of poses per frame and computes nothing.

With collision geometry (the model's, or ``geometry=``) its primitives can be
drawn on the shown configuration, and with a collision check (as a solve's:
``collision=``, ``scene=``, ``margin_mm=``) the links in collision are drawn
red. The check runs once per result, for every configuration in it, grouped
by what touches what (two links, or a link and a scene object), so a slider
or the player only looks its answer up. A scene is drawn in the base frame.

    viewer = Viewer(load_result("solutions.h5"), model)   # a Result from a solve or path output
    viewer.serve()                                          # until Ctrl-C
"""

from __future__ import annotations

import json
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .collision import collision_set
from .csvfiles import joints_from_table, read_table
from .errors import TinodeError
from .kernels.collision import G_POS, G_ROT, G_SIZE, min_distance
from .kernels.distance import BOX, CAPSULE, CYLINDER, SPHERE
from .pose import matrix_to_quat, quat_to_matrix
from .scene import as_scene
from .solver import IKSolver, model_geometry

SOLID, GHOST = (70, 130, 220), (160, 170, 185)
RADIUS = 0.03                  # capsule radius [m]
PLAY_FPS = 30
GEOMETRY, CONTACT, OBSTACLE = (60, 190, 120), (230, 30, 30), (150, 150, 160)
GEOMETRY_OPACITY, CONTACT_OPACITY, OBSTACLE_OPACITY = 0.35, 0.75, 0.45
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
           "#17becf")


@dataclass
class Result:
    """A solve or path result as the viewer shows it.

    Attributes:
        kind: 'solve' or 'path'.
        joints: solve: (k, n, dof) solutions per target; path: (W, dof) waypoints.
        targets: (k or W, n_ee, 7) target poses, or None where the file has none (a CSV).
        pos_err_mm, rot_err_deg: (k, n) or (W,) errors; success: (k, n) bool (solve only, else None).
        joint_names: the columns' joints.
        source: the file it was read from.
        clearance_mm, free: (k, n) smallest distance over the checked pairs [mm] and whether it is above
            the margin, as a collision-checked solve wrote them; None where the file has none.
    """

    kind: str
    joints: np.ndarray
    targets: np.ndarray | None
    pos_err_mm: np.ndarray
    rot_err_deg: np.ndarray
    success: np.ndarray | None
    joint_names: list
    source: str
    clearance_mm: np.ndarray | None = None
    free: np.ndarray | None = None


def load_result(path, joint_names=None) -> Result:
    """Read a `tinode solve` or `tinode path` output (.csv, .npz, .h5).

    Args:
        path: the result file.
        joint_names: the model's joints (a CSV's columns are matched to them; arrays are
            reordered when the file names its joints in another order).
    Raises:
        TinodeError: an unreadable file, or one that is neither result.
    """
    path = str(path)
    suffix = Path(path).suffix.lower()
    if not Path(path).is_file():
        raise TinodeError(f"{path}: no such file")
    if suffix == ".csv":
        return _from_csv(path, joint_names)
    if suffix not in (".npz", ".h5", ".hdf5"):
        raise TinodeError(f"{path}: unknown result format {suffix or '(none)'!r}; use .csv, .npz or .h5")
    arrays, meta = _read_arrays(path)
    if "joints" not in arrays:
        raise TinodeError(f"{path}: no array 'joints': not a tinode solve or path result")
    names = meta.get("joint_names") or list(joint_names or [])
    joints = arrays["joints"]
    if "success" in arrays:
        if joints.ndim != 3:
            raise TinodeError(f"{path}: joints has shape {joints.shape}; a solve result has (k, n, dof)")
        free = arrays.get("free")
        return Result("solve", joints, arrays.get("targets"), arrays["pos_err_mm"], arrays["rot_err_deg"],
                      arrays["success"].astype(bool), names, path, arrays.get("clearance_mm"),
                      None if free is None else free.astype(bool))
    if joints.ndim == 3:  # `tinode path --all`: the first path is the chosen one
        joints, pos, rot = joints[0], arrays["pos_err_mm"][0], arrays["rot_err_deg"][0]
    else:
        pos, rot = arrays["pos_err_mm"], arrays["rot_err_deg"]
    return Result("path", joints, arrays.get("targets"), pos, rot, None, names, path)


def _read_arrays(path: str) -> tuple[dict, dict]:
    if path.endswith(".npz"):
        try:
            data = np.load(path)
        except (OSError, ValueError) as exc:
            raise TinodeError(f"{path}: cannot read as .npz: {exc}") from None
        meta = json.loads(str(data["meta"])) if "meta" in data.files else {}
        return {k: data[k] for k in data.files if k != "meta"}, meta
    import h5py
    try:
        with h5py.File(path, "r") as f:
            arrays = {k: f[k][()] for k in f.keys() if isinstance(f[k], h5py.Dataset)}
            meta = {k: (json.loads(v) if isinstance(v, str) and v[:1] in "[{" else v) for k, v in f.attrs.items()}
    except OSError as exc:
        raise TinodeError(f"{path}: cannot read as HDF5: {exc}") from None
    return arrays, meta


def _from_csv(path: str, joint_names) -> Result:
    table = read_table(path)
    names = list(joint_names)
    cols = set(table.header)
    for needed in ("pos_err_mm", "rot_err_deg"):
        if needed not in cols:
            raise TinodeError(f"{path}:1: missing column {needed!r}: not a tinode solve or path result")
    q = joints_from_table(table, names)           # the other columns are bookkeeping
    errors = table.floats(["pos_err_mm", "rot_err_deg"])
    if {"target", "solution"} <= cols:
        idx = table.floats(["target", "solution"]).astype(int)
        k, n = idx[:, 0].max() + 1, idx[:, 1].max() + 1
        if len(q) != k * n:
            raise TinodeError(f"{path}: {len(q)} rows for {k} targets x {n} solutions")
        success = table.floats(["success"])[:, 0].astype(bool).reshape(k, n) if "success" in cols else \
            np.ones((k, n), bool)
        checked = {"clearance_mm", "free"} <= cols
        clearance, free = table.floats(["clearance_mm", "free"]).T.reshape(2, k, n) if checked else (None, None)
        return Result("solve", q.reshape(k, n, -1), None, errors[:, 0].reshape(k, n), errors[:, 1].reshape(k, n),
                      success, names, path, clearance, None if free is None else free.astype(bool))
    if "waypoint" in cols:
        if "path" in cols:  # --all: keep the first (chosen) path
            first = table.floats(["path"])[:, 0] == 0
            q, errors = q[first], errors[first]
        return Result("path", q, None, errors[:, 0], errors[:, 1], None, names, path)
    raise TinodeError(f"{path}:1: no 'target'/'solution' or 'waypoint' column: not a tinode solve or path result")


def capsule(tip: np.ndarray, radius: float = RADIUS, sides: int = 12, rings: int = 4):
    """(vertices (V, 3), faces (F, 3)) of a capsule from the origin to ``tip`` (3,) [m]."""
    tip = np.asarray(tip, float)
    length = float(np.linalg.norm(tip))
    axis = tip / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
    helper = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    # Latitude rings: a hemisphere at the origin, then one at the tip.
    lat = np.concatenate([np.linspace(-np.pi / 2, 0, rings + 1), np.linspace(0, np.pi / 2, rings + 1)])
    shift = np.concatenate([np.zeros(rings + 1), np.full(rings + 1, length)])
    phi = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v                     # (sides, 3)
    verts = (radius * np.cos(lat)[:, None, None] * ring[None] + (radius * np.sin(lat) + shift)[:, None, None] * axis)
    verts = verts.reshape(-1, 3)
    faces = []
    for i in range(len(lat) - 1):
        for j in range(sides):
            a, b = i * sides + j, i * sides + (j + 1) % sides
            faces += [(a, b + sides, b), (a, a + sides, b + sides)]
    return verts, np.array(faces, dtype=np.int32)


def _quat_conj_rotate(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """p (…, 3) expressed in the frame whose rotation is the unit quaternion q (…, 4): R(q)^T p."""
    return np.einsum("...ji,...j->...i", quat_to_matrix(q), p)


class Figure:
    """A robot drawn as capsules between joint frames; the geometry is fixed, only frame poses change.

    Args:
        robot: a :class:`tinode.Robot`.
    """

    def __init__(self, robot):
        self.robot = robot
        self.parents = robot.joint_parents
        q0 = np.clip(np.zeros(robot.dof), robot.lower, robot.upper)
        frames, ee = robot.joint_frames(q0[None])[0], robot.fk(q0[None])[0]
        # Each capsule runs from a parent frame to its child's origin, constant in the parent's frame.
        self.links = []                                  # (parent node or -1, tip in the parent's frame)
        for k, parent in enumerate(self.parents):
            self.links.append((int(parent), self._local(frames, int(parent), frames[k, :3])))
        ee_node = robot.chain.ee_node
        for e in range(robot.n_ee):
            self.links.append((int(ee_node[e]), self._local(frames, int(ee_node[e]), ee[e, :3])))

    @staticmethod
    def _local(frames, parent: int, point) -> np.ndarray:
        if parent < 0:
            return np.asarray(point, float)
        return _quat_conj_rotate(frames[parent, 3:], np.asarray(point) - frames[parent, :3])

    def add(self, server, name: str, color, opacity: float | None = None) -> list:
        """Add the robot to a ViserServer under ``name``; returns the handles :meth:`pose` moves."""
        scene = server.scene
        handles = [scene.add_frame(f"{name}/f{k}", show_axes=False) for k in range(len(self.parents))]
        base = scene.add_frame(f"{name}/base", show_axes=False)
        for i, (parent, tip) in enumerate(self.links):
            verts, faces = capsule(tip)
            where = f"{name}/f{parent}" if parent >= 0 else f"{name}/base"
            scene.add_mesh_simple(f"{where}/link{i}", verts, faces, color=color, opacity=opacity)
        return [base] + handles

    def frames(self, q: np.ndarray) -> np.ndarray:
        """(N, n_nodes, 7) joint frame poses of (N, dof) configurations (what :meth:`pose` takes)."""
        return self.robot.joint_frames(np.atleast_2d(q))

    @staticmethod
    def pose(handles, frames: np.ndarray) -> None:
        """Move a drawn robot to one configuration's frames (n_nodes, 7)."""
        for h, f in zip(handles[1:], frames):
            h.position, h.wxyz = f[:3], f[3:]


class MeshFigure:
    """A robot drawn with its URDF's visual meshes (viser's ViserUrdf), the interface of :class:`Figure`.

    Args:
        robot: a :class:`tinode.Robot`; meshes: the directory its URDF's mesh file names are relative to
            (``package://`` names are looked up there too).
    Raises:
        TinodeError: the URDF has no visual mesh that loads from ``meshes``.
    """

    def __init__(self, robot, meshes):
        import io
        import logging

        import yourdfpy
        from lxml import etree

        from .notes import note
        from .packages import resolve_mesh

        logging.getLogger("yourdfpy").setLevel(logging.ERROR)
        self.robot = robot

        def handler(fname: str) -> str:
            """package:// names by the package search (--package-dir, ROS_PACKAGE_PATH), others from
            ``meshes``; a mesh found nowhere is named once and left out."""
            path, why = resolve_mesh(fname, meshes)
            if path is not None:
                return str(path)
            guess = yourdfpy.filename_handler_magic(fname, dir=str(meshes))
            if not Path(guess).is_file():
                note(f"mesh {fname}: {why}; drawn without it")
            return guess

        # Visual geometry only: collision elements (tinode's <capsule> among them) are not drawn.
        root = etree.fromstring(robot.urdf_text.encode())
        for element in root.xpath("link/collision"):
            element.getparent().remove(element)
        self.urdf = yourdfpy.URDF.load(io.BytesIO(etree.tostring(root)), build_scene_graph=True,
                                       load_meshes=True, build_collision_scene_graph=False,
                                       load_collision_meshes=False, filename_handler=handler)
        if not self.urdf.scene.geometry:
            raise TinodeError(f"--meshes {meshes}: none of the URDF's visual meshes loads from there")
        names = list(self.urdf.actuated_joint_names)
        self.columns = [names.index(n) for n in robot.joint_names if n in names]
        self.ours = [j for j, n in enumerate(robot.joint_names) if n in names]
        self.width = len(names)
        self.parents = np.zeros(len(self.urdf.actuated_joint_names))   # one "frame" per actuated joint

    def add(self, server, name: str, color, opacity: float | None = None):
        from viser.extras import ViserUrdf

        override = None if opacity is None else (*[c / 255 for c in color], opacity)
        return [ViserUrdf(server, self.urdf, root_node_name=name, mesh_color_override=override)]

    def frames(self, q: np.ndarray) -> np.ndarray:
        """(N, actuated joints) configurations in the URDF's actuated order (others at 0)."""
        q = np.atleast_2d(q)
        full = np.zeros((len(q), self.width))
        full[:, self.columns] = q[:, self.ours]
        return full

    @staticmethod
    def pose(handles, frames: np.ndarray) -> None:
        handles[0].update_cfg(frames)


def set_visible(handles, visible: bool) -> None:
    """Show or hide a robot drawn by :meth:`Figure.add` or :meth:`MeshFigure.add`."""
    for h in handles:
        if hasattr(h, "show_visual"):
            h.show_visual = visible
        else:
            h.visible = visible


def add_primitive(scene, name: str, shape: int, size, position, wxyz, color, opacity: float):
    """Draw one convex primitive; returns its viser handle.

    Args:
        scene: a ViserServer's ``scene``; name: its scene-tree path (a child of a frame moves with it).
        shape: a :mod:`tinode.kernels.distance` code; size: (3,) in that module's layout [m] (box half
            extents; sphere radius; capsule and cylinder radius and half length, along the local z).
        position: (3,) [m] and wxyz: (4,) its pose in the parent frame.
    """
    pose = {"position": tuple(np.asarray(position, float)), "wxyz": tuple(np.asarray(wxyz, float))}
    if shape == BOX:
        return scene.add_box(name, color=color, dimensions=tuple(2 * np.asarray(size[:3], float)), opacity=opacity,
                             **pose)
    if shape == SPHERE:
        return scene.add_icosphere(name, radius=float(size[0]), color=color, opacity=opacity, **pose)
    if shape == CYLINDER:
        return scene.add_cylinder(name, radius=float(size[0]), height=2 * float(size[1]), color=color,
                                  opacity=opacity, **pose)
    if shape == CAPSULE:
        verts, faces = capsule((0.0, 0.0, 2 * float(size[1])), radius=float(size[0]))
        verts[:, 2] -= size[1]                      # centred on its pose, as the kernels place it
        return scene.add_mesh_simple(name, verts, faces, color=color, opacity=opacity, **pose)
    raise TinodeError(f"{name}: unknown shape code {shape}")


# load_scene names the points of a cloud "<name>[i]" (tinode.scene).
_CLOUD_POINT = re.compile(r"^(.*)\[\d+\]$")


def scene_objects(scene) -> tuple[list[str], np.ndarray]:
    """What a scene holds as a person names it: (object names, (M,) object index of each primitive).

    A point cloud's spheres (named ``<name>[i]``) are one object; every other primitive is its own.
    """
    names, index, seen = [], [], {}
    for i, (name, shape) in enumerate(zip(scene.names, scene.types)):
        cloud = _CLOUD_POINT.match(name) if shape == SPHERE else None
        key = ("cloud", cloud.group(1)) if cloud else ("one", i)
        if key not in seen:
            seen[key] = len(names)
            names.append(cloud.group(1) if cloud else name)
        index.append(seen[key])
    return names, np.asarray(index, dtype=np.int64)


def add_scene(server, scene, objects: tuple[list[str], np.ndarray]) -> list:
    """Draw a :class:`tinode.scene.Scene` in the base frame under ``/scene``: one handle per object of
    :func:`scene_objects` (a point cloud as viser points of its spheres' diameter)."""
    names, index = objects
    handles = []
    for obj, name in enumerate(names):
        members = np.flatnonzero(index == obj)
        where = f"/scene/o{obj}"
        if scene.names[members[0]] != name:                  # a cloud's points: "<name>[i]"
            points = scene.poses[members, :3]
            handles.append(server.scene.add_point_cloud(
                where, points.astype(np.float32), colors=OBSTACLE, point_size=2 * float(scene.sizes[members[0], 0]),
                point_shape="circle", precision="float32"))
        else:
            g = members[0]
            handles.append(add_primitive(server.scene, where, int(scene.types[g]), scene.sizes[g], scene.poses[g, :3],
                                         scene.poses[g, 3:], OBSTACLE, OBSTACLE_OPACITY))
    return handles


class CollisionFigure:
    """A robot's collision primitives, translucent, each fixed in the frame of the joint that carries its link.

    A link's primitives are sent only while it is shown (:meth:`show`), so hidden geometry costs the page
    nothing; showing another configuration moves the n_nodes frames, as :class:`Figure` does.

    Args:
        robot: a :class:`tinode.Robot`; model: its :class:`tinode.collision.CollisionModel`.
    Attributes:
        links: the model's link names; drawn: {link index: (colour, handles)} of the links on the page.
        frames, base: the frames the primitives hang from: per node (:meth:`Robot.joint_frames`' order), and
            the base's (``node`` -1); node, geom_link: (G,) each primitive's node and link.
    """

    def __init__(self, robot, model):
        cset = collision_set(robot, model, self_collision=False).cset
        rows = cset.geom_float
        self.node, self.shape = cset.geom_int[:, 0], cset.geom_int[:, 1]
        self.size = rows[:, G_SIZE:G_SIZE + 3]
        self.position = rows[:, G_POS:G_POS + 3]
        self.wxyz = matrix_to_quat(rows[:, G_ROT:G_ROT + 9].reshape(-1, 3, 3))
        self.geom_link, self.links = model.geom_link, model.links
        self.n_nodes = len(robot.joint_parents)
        self.drawn: dict[int, tuple] = {}

    def add(self, server, name: str) -> None:
        """Put the frames the primitives hang from into a ViserServer under ``name`` (no primitive yet)."""
        self.scene, self.name = server.scene, name
        self.frames = [self.scene.add_frame(f"{name}/f{k}", show_axes=False) for k in range(self.n_nodes)]
        self.base = self.scene.add_frame(f"{name}/base", show_axes=False)

    def show(self, frames: np.ndarray, everything: bool, colliding=frozenset()) -> None:
        """Pose the frames at one configuration's (n_nodes, 7) and draw every link's primitives
        (``everything``) or only the colliding links' (indices into :attr:`links`), these in red."""
        for h, f in zip(self.frames, frames):
            h.position, h.wxyz = f[:3], f[3:]
        for link in range(len(self.links)):
            red = link in colliding
            color, opacity = (CONTACT, CONTACT_OPACITY) if red else (GEOMETRY, GEOMETRY_OPACITY)
            was = self.drawn.get(link)
            if not (everything or red):
                if was is not None:
                    for h in self.drawn.pop(link)[1]:
                        h.remove()
            elif was is None:
                geoms = np.flatnonzero(self.geom_link == link)
                self.drawn[link] = (color, [self._add(g, color, opacity) for g in geoms])
            elif was[0] != color:
                for h in was[1]:
                    h.color, h.opacity = color, opacity
                self.drawn[link] = (color, was[1])

    def _add(self, g: int, color, opacity: float):
        parent = f"{self.name}/f{self.node[g]}" if self.node[g] >= 0 else f"{self.name}/base"
        return add_primitive(self.scene, f"{parent}/g{g}", int(self.shape[g]), self.size[g], self.position[g],
                             self.wxyz[g], color, opacity)


class Contacts:
    """A solve's collision check, answered per group of primitive pairs that join the same two things:
    two links, or a link and a scene object (a point cloud is one object), one kernel launch per group.

    Args:
        solver: an IKSolver (its :attr:`geometry` and :meth:`collision_check`, so the pairs and the scene
            pairs left out are the solve's own).
        collision, scene: as for :meth:`IKSolver.solve` (scene: a Scene or None).
        margin_mm: pairs closer than this are in collision [mm].
        objects: :func:`scene_objects` of the scene.
    Attributes:
        mode: what is checked: 'self', 'scene' or 'none'.
        groups: (link a, link b or -1, scene object or -1) per column of :meth:`distances`.
        labels: 'link a - link b' or 'link a - object' per group.
    """

    def __init__(self, solver, collision, scene, margin_mm: float, objects):
        self.mode, compiled = solver.collision_check(collision, scene)
        self.margin_mm = margin_mm
        geo = solver.geometry
        members: dict[tuple, list] = {}
        if compiled is not None and geo is not None:
            # collision_set lists the robot's primitives first, the scene's after them.
            first = geo.n_geoms
            for p, (ga, gb) in enumerate(compiled.cset.pairs):
                key = ((int(geo.geom_link[ga]), int(geo.geom_link[gb]), -1) if gb < first
                       else (int(geo.geom_link[ga]), -1, int(objects[1][gb - first])))
                members.setdefault(key, []).append(p)
        self.groups = list(members)
        self.labels = [f"{geo.links[a]} - {geo.links[b] if b >= 0 else objects[0][o]}" for a, b, o in self.groups]
        self._sets = [compiled.cset._replace(pairs=np.ascontiguousarray(compiled.cset.pairs[idx]))
                      for idx in members.values()]

    def distances(self, q: np.ndarray) -> np.ndarray:
        """(N, groups) smallest signed distance [m] within each group for (N, dof) configurations."""
        q = np.atleast_2d(q)
        return np.stack([min_distance(s, q) for s in self._sets], axis=1) if self._sets else np.zeros((len(q), 0))

    def colliding(self, distances: np.ndarray) -> np.ndarray:
        """Indices of the groups in collision (closer than the margin) of one configuration's (groups,) row."""
        return np.flatnonzero(distances <= self.margin_mm / 1000.0)


class Viewer:
    """The page for one result: robot, targets, and the controls of its kind; collision geometry, a scene
    and the links in collision where there are.

    Args:
        result: from :func:`load_result`.
        model: the IKModel whose robot the result is for.
        host, port: where the server listens (127.0.0.1 unless told otherwise).
        meshes: a directory the URDF's mesh files are found in: draw the meshes instead of capsules.
        scene: obstacles in the base frame, drawn (a Scene, a scene file's path or its dict: :func:`as_scene`).
        collision, margin_mm, geometry, srdf: the collision check whose colliding links are drawn red, as
            for :class:`IKSolver` and :meth:`IKSolver.solve` (default: 'scene' with a scene, else 'self'
            where the robot has geometry, else none); geometry's primitives are drawn when the
            "Collision geometry" box is ticked (at first when the result was collision-checked).
    Attributes:
        contacts: the :class:`Contacts` of the check, or None where nothing is checked.
        collision_figure: the :class:`CollisionFigure` of the geometry, or None where the robot has none.
        colliding: names of the links in collision in the shown configuration.
        notes: what compiling the check told (pairs left out, geometry unchecked).
    Raises:
        TinodeError: viser is not installed, the result's joints are not the model's, a bad scene or geometry.
    """

    def __init__(self, result: Result, model, host: str = "127.0.0.1", port: int = 8080, meshes=None, scene=None,
                 collision: str | None = None, margin_mm: float = 0.0, geometry=None, srdf=None):
        try:
            import viser
        except ImportError:
            raise TinodeError("the viewer needs viser: pip install 'tinode[view]' (or pip install viser)") from None
        robot = model.robot
        if result.joint_names and list(result.joint_names) != list(robot.joint_names):
            raise TinodeError(f"{result.source}: its joints ({', '.join(result.joint_names[:3])}, ...) are not the "
                              f"model's ({', '.join(robot.joint_names[:3])}, ...); pass the model it came from")
        self.result, self.robot = result, robot
        self._check(model, scene, collision, margin_mm, geometry, srdf)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.gui.configure_theme(control_width="medium", show_share_button=False)
        self.figure = Figure(robot) if meshes is None else MeshFigure(robot, meshes)
        self.scene = self.server.scene
        self.scene.set_up_direction("+z")
        self.scene.add_grid("/grid", width=2.0, height=2.0, cell_size=0.1, plane="xy")
        self.obstacle_handles = [] if self.obstacles is None else add_scene(self.server, self.obstacles, self.objects)
        if self.collision_figure is not None:
            self.collision_figure.add(self.server, "/collision")
        self._frame_camera()
        self._lock = threading.Lock()
        self.playing = False
        if result.kind == "solve":
            self._build_solve()
        else:
            self._build_path()

    def _check(self, model, scene, collision, margin_mm, geometry, srdf) -> None:
        """The scene, geometry and collision check, and their answers for every configuration of the result
        (before the server starts, so a bad file fails first)."""
        self.obstacles = as_scene(scene)
        self.objects = scene_objects(self.obstacles) if self.obstacles is not None else ([], np.zeros(0, np.int64))
        geo = model_geometry(model, geometry, srdf)
        configs = self.result.joints.reshape(-1, self.robot.dof)
        self.contacts, self.distances, self.notes = None, None, ()
        # By IKSolver's rule, no mode, no geometry and no scene check nothing: no solver needed.
        if collision != "none" and (collision is not None or geo is not None or self.obstacles is not None):
            solver = IKSolver(model, geometry=geo)
            self.contacts = Contacts(solver, collision, self.obstacles, margin_mm, self.objects)
            self.distances = self.contacts.distances(configs)          # (configurations, groups) [m]
            self.notes = solver.notes
        self.collision_figure = None if geo is None else CollisionFigure(self.robot, geo)
        self.node_frames = None if geo is None else self.robot.joint_frames(configs)
        self.colliding: tuple[str, ...] = ()

    def _collision_controls(self, gui, refresh) -> None:
        """The geometry box and the list of colliding pairs, where there is geometry or a check."""
        if self.collision_figure is not None:
            # On where the solve checked collisions: its verdicts are about this geometry.
            self.show_geometry = gui.add_checkbox("Collision geometry", initial_value=self.result.free is not None)
            self.show_geometry.on_update(lambda _: refresh())
        if self.contacts is not None:
            self.contact_text = gui.add_markdown("")

    def _show_collisions(self, index: int) -> None:
        """Geometry and colliding links of the result's configuration ``index`` (row of ``joints`` flattened
        to (-1, dof))."""
        hits = self.contacts.colliding(self.distances[index]) if self.contacts is not None else []
        links = {link for g in hits for link in self.contacts.groups[g][:2] if link >= 0}
        if self.collision_figure is not None:
            self.collision_figure.show(self.node_frames[index], bool(self.show_geometry.value), links)
            self.colliding = tuple(self.collision_figure.links[link] for link in sorted(links))
        if self.contacts is not None and not self.contacts.groups:
            self.contact_text.content = ("**In collision**: nothing to check" + (
                "" if self.collision_figure is not None else " (the robot has no collision geometry: `geometry=`, "
                                                             "`--geometry URDF`)"))
        elif self.contacts is not None:
            margin = f", margin {self.contacts.margin_mm:g} mm" if self.contacts.margin_mm else ""
            rows = [f"- {self.contacts.labels[g]}: {1000 * self.distances[index, g]:.3g} mm" for g in hits]
            self.contact_text.content = (f"**In collision** ({self.contacts.mode}{margin}): "
                                         + ("\n\n" + "\n".join(rows) if rows else "none"))

    def _frame_camera(self) -> None:
        # Look at the workspace from a corner, far enough to see all of it.
        q = self.result.joints.reshape(-1, self.robot.dof)[:64]
        points = np.concatenate([self.robot.joint_frames(q)[..., :3].reshape(-1, 3), np.zeros((1, 3))])
        centre = (points.min(axis=0) + points.max(axis=0)) / 2
        reach = max(float(np.linalg.norm(points - centre, axis=1).max()), 0.3)
        self.server.initial_camera.look_at = tuple(centre)
        self.server.initial_camera.position = tuple(centre + reach * np.array([1.8, 1.4, 1.0]))

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}/"

    # -- solve: a target selector, its n solutions (one solid, the others translucent) -----------------
    def _build_solve(self):
        r = self.result
        k, n, _ = r.joints.shape
        self.robots = [self.figure.add(self.server, f"/solution{i}", SOLID if i == 0 else GHOST,
                                       None if i == 0 else 0.25) for i in range(n)]
        self.targets = [self.scene.add_frame(f"/target{e}", axes_length=0.12, axes_radius=0.006)
                        for e in range(self.robot.n_ee)]
        gui = self.server.gui
        gui.add_markdown(f"**{Path(r.source).name}**: {k} targets x {n} solutions")
        self.target = gui.add_slider("Target", min=0, max=max(k - 1, 0), step=1, initial_value=0)
        self.solution = gui.add_slider("Solid solution", min=0, max=max(n - 1, 0), step=1, initial_value=0)
        self.show_all = gui.add_checkbox("Show the other solutions", initial_value=True)
        self.table = gui.add_markdown("")
        self._collision_controls(gui, self.show_target)
        self.clearance_mm, self.free = self._freedom()
        for handle in (self.target, self.solution, self.show_all):
            handle.on_update(lambda _: self.show_target())
        self.show_target()

    def _freedom(self) -> tuple:
        """(k, n) clearance [mm] and freedom of every solution: as the solve wrote them, else from this check;
        (None, None) where there is neither."""
        r = self.result
        if r.free is not None:
            return r.clearance_mm, r.free
        if self.contacts is None:
            return None, None
        clearance = 1000 * self.distances.min(axis=1, initial=np.inf).reshape(r.success.shape)
        return clearance, clearance > self.contacts.margin_mm

    def show_target(self) -> None:
        """Draw the selected target's solutions and fill the side panel."""
        r = self.result
        t, solid = int(self.target.value), int(self.solution.value)
        q = r.joints[t]
        order = [solid] + [i for i in range(len(q)) if i != solid]
        frames = self.figure.frames(q[order])
        with self._lock:
            for slot, handles in enumerate(self.robots):
                self.figure.pose(handles, frames[slot])
                set_visible(handles, slot == 0 or bool(self.show_all.value))
            poses = r.targets[t] if r.targets is not None else self.robot.fk(q[solid][None])[0]
            for handle, pose in zip(self.targets, poses):
                handle.position, handle.wxyz = pose[:3], pose[3:]
            self._show_collisions(t * len(q) + solid)
        checked = self.free is not None
        rows = ["| # | mm | deg | exact |" + (" free | clearance mm |" if checked else ""),
                "| --- | --- | --- | --- |" + (" --- | --- |" if checked else "")]
        for i in range(len(q)):
            mark = "**" if i == solid else ""
            rows.append(f"| {mark}{i}{mark} | {r.pos_err_mm[t, i]:.4g} | {r.rot_err_deg[t, i]:.4g} | "
                        f"{'yes' if r.success[t, i] else 'no'} |"
                        + (f" {'yes' if self.free[t, i] else 'no'} | {self.clearance_mm[t, i]:.4g} |" if checked
                           else ""))
        note = "" if r.targets is not None else "\n\n(the file has no targets: the frame shows the solid solution's pose)"
        self.table.content = "\n".join(rows) + note

    # -- path: the Cartesian curve, the robot along it, joint curves, the largest step ------------------
    def _build_path(self):
        r = self.result
        w = len(r.joints)
        self.path_frames = self.figure.frames(r.joints)           # every waypoint once, up front
        reached = self.robot.fk(r.joints)
        curve = r.targets if r.targets is not None else reached
        for e in range(self.robot.n_ee):
            points = curve[:, e, :3]
            segments = np.stack([points[:-1], points[1:]], axis=1)
            self.scene.add_line_segments(f"/path{e}", segments, colors=(230, 120, 30), thickness=0.006)
        steps = np.abs(np.diff(r.joints, axis=0)).max(axis=1) if w > 1 else np.zeros(1)
        self.largest = int(np.argmax(steps)) + 1 if w > 1 else 0
        for e in range(self.robot.n_ee):
            self.scene.add_icosphere(f"/largest{e}", radius=0.015, color=(220, 30, 30),
                                     position=reached[self.largest, e, :3])
        self.robots = [self.figure.add(self.server, "/robot", SOLID)]
        gui = self.server.gui
        gui.add_markdown(f"**{Path(r.source).name}**: {w} waypoints; largest joint step "
                         f"{steps.max():.4f} (rad/m) into waypoint {self.largest} (red)")
        self.waypoint = gui.add_slider("Waypoint", min=0, max=max(w - 1, 0), step=1, initial_value=0)
        self.play = gui.add_checkbox("Play", initial_value=False)
        self.speed = gui.add_slider("Speed [waypoints/s]", min=1, max=240, step=1, initial_value=60)
        self.errors = gui.add_markdown("")
        self._collision_controls(gui, self.show_waypoint)
        self._joint_plot(gui)
        self.waypoint.on_update(lambda _: self.show_waypoint())
        self.play.on_update(lambda _: setattr(self, "playing", bool(self.play.value)))
        self.show_waypoint()
        threading.Thread(target=self._player, daemon=True).start()

    def _joint_plot(self, gui) -> None:
        from viser import uplot

        r = self.result
        x = np.arange(len(r.joints), dtype=np.float64)
        names = r.joint_names or [f"q{j}" for j in range(r.joints.shape[1])]
        series = [uplot.Series(label="waypoint")] + [
            uplot.Series(label=name, stroke=PALETTE[j % len(PALETTE)], width=1.5) for j, name in enumerate(names)]
        gui.add_uplot((x, *[r.joints[:, j].astype(np.float64) for j in range(r.joints.shape[1])]),
                      tuple(series), scales={"x": uplot.Scale(time=False, auto=True)},
                      legend=uplot.Legend(show=False), title="joints [rad, m] per waypoint", aspect=1.6)

    def show_waypoint(self) -> None:
        """Put the robot at the slider's waypoint."""
        i = int(self.waypoint.value)
        with self._lock:
            self.figure.pose(self.robots[0], self.path_frames[i])
            self._show_collisions(i)
        r = self.result
        self.errors.content = f"waypoint {i}: {r.pos_err_mm[i]:.4g} mm, {r.rot_err_deg[i]:.4g} deg"

    def _player(self) -> None:
        last = time.monotonic()
        while True:
            time.sleep(1 / PLAY_FPS)
            now = time.monotonic()
            if self.playing and len(self.result.joints) > 1:
                advance = max(1, int(round((now - last) * float(self.speed.value))))
                self.waypoint.value = (int(self.waypoint.value) + advance) % len(self.result.joints)
            last = now

    def serve(self) -> None:
        """Serve until Ctrl-C."""
        try:
            while True:
                time.sleep(1.0)
        finally:
            self.server.stop()
