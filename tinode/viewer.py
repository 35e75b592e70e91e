"""A 3D viewer in the browser for solve and path results (viser, the optional ``[view]`` extra).

The robot is drawn as capsules between its joint frames (what URDFs without
meshes, like the built-ins, need): each capsule is a mesh fixed in its parent
joint's frame, sent once, so showing another configuration only moves the
frames, n_nodes poses per robot. For a path every waypoint's frames are
computed up front (one batched FK), so playing sends nothing heavier than a
joint vector's worth of poses per frame and computes nothing.

    viewer = Viewer(load_result("solutions.h5"), model)   # a Result from a solve or path output
    viewer.serve()                                          # until Ctrl-C
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import TinodeError

SOLID, GHOST = (70, 130, 220), (160, 170, 185)
RADIUS = 0.03                  # capsule radius [m]
PLAY_FPS = 30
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
    """

    kind: str
    joints: np.ndarray
    targets: np.ndarray | None
    pos_err_mm: np.ndarray
    rot_err_deg: np.ndarray
    success: np.ndarray | None
    joint_names: list
    source: str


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
        return Result("solve", joints, arrays.get("targets"), arrays["pos_err_mm"], arrays["rot_err_deg"],
                      arrays["success"].astype(bool), names, path)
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
    from .csvfiles import joints_from_table, read_table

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
        return Result("solve", q.reshape(k, n, -1), None, errors[:, 0].reshape(k, n), errors[:, 1].reshape(k, n),
                      success, names, path)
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
    from .pose import quat_to_matrix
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


class Viewer:
    """The page for one result: robot, targets, and the controls of its kind.

    Args:
        result: from :func:`load_result`.
        model: the IKModel whose robot the result is for.
        host, port: where the server listens (127.0.0.1 unless told otherwise).
        meshes: a directory the URDF's mesh files are found in: draw the meshes instead of capsules.
    Raises:
        TinodeError: viser is not installed, or the result's joints are not the model's.
    """

    def __init__(self, result: Result, model, host: str = "127.0.0.1", port: int = 8080, meshes=None):
        try:
            import viser
        except ImportError:
            raise TinodeError("the viewer needs viser: pip install 'tinode[view]' (or pip install viser)") from None
        robot = model.robot
        if result.joint_names and list(result.joint_names) != list(robot.joint_names):
            raise TinodeError(f"{result.source}: its joints ({', '.join(result.joint_names[:3])}, ...) are not the "
                              f"model's ({', '.join(robot.joint_names[:3])}, ...); pass the model it came from")
        self.result, self.robot = result, robot
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.gui.configure_theme(control_width="medium", show_share_button=False)
        self.figure = Figure(robot) if meshes is None else MeshFigure(robot, meshes)
        self.scene = self.server.scene
        self.scene.set_up_direction("+z")
        self.scene.add_grid("/grid", width=2.0, height=2.0, cell_size=0.1, plane="xy")
        self._frame_camera()
        self._lock = threading.Lock()
        self.playing = False
        if result.kind == "solve":
            self._build_solve()
        else:
            self._build_path()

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
        for handle in (self.target, self.solution, self.show_all):
            handle.on_update(lambda _: self.show_target())
        self.show_target()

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
        rows = ["| # | mm | deg | exact |", "| --- | --- | --- | --- |"]
        for i in range(len(q)):
            mark = "**" if i == solid else ""
            rows.append(f"| {mark}{i}{mark} | {r.pos_err_mm[t, i]:.4g} | {r.rot_err_deg[t, i]:.4g} | "
                        f"{'yes' if r.success[t, i] else 'no'} |")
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
