"""Reachability maps: which poses of a voxel grid over the workspace have exact IK solutions.

For each end effector, a grid of voxel centres covers its workspace (the
bounding box of FK of uniform configurations, or a given extent), and each
centre is tried at N orientations spread evenly over SO(3)
(:func:`orientations`). A voxel is first solved for its position alone
(rotation free, :func:`tinode.solver.as_bounds`): where no configuration
reaches the position, no orientation is reachable there, so the N full
solves are skipped: the poses beyond the arm's reach, most of a bounding box,
cost one solve per voxel instead of N. Other end effectors are free (their
bounds infinite; their flow condition a fixed neutral pose).

Per pose the map stores whether it is reachable and how many of the n asked
solutions were exact; per voxel the reachability index (the reachable share
of its orientations) and the mean manipulability sqrt(det(J J^T)) of its
exact solutions (J: that end effector's 6 x dof geometric Jacobian, metres
and radians).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from .atomic import atomic_path
from .errors import TinodeError
from .jobs import Done, Work, chunk_seed
from .optional import require
from .sources import Chunk
from .workers import SolverWorker

# psi**4 = psi + 4: with sqrt(2), the two irrational steps of the super-Fibonacci
# spiral (Alexa, CVPR 2022), whose points cover the unit quaternions evenly.
_PHI = math.sqrt(2.0)
_PSI = 1.533751168755204288118041
# Uniform configurations whose FK bounds the default extent.
EXTENT_SAMPLES = 200_000


def orientations(n: int) -> np.ndarray:
    """(n, 4) unit quaternions qw, qx, qy, qz spread evenly over SO(3), qw >= 0 (deterministic)."""
    if n < 1:
        raise TinodeError(f"orientations: need at least 1, got {n}")
    s = np.arange(n) + 0.5
    r, big_r = np.sqrt(s / n), np.sqrt(1.0 - s / n)
    alpha, beta = 2 * np.pi * s / _PHI, 2 * np.pi * s / _PSI
    q = np.stack([r * np.sin(alpha), r * np.cos(alpha), big_r * np.sin(beta), big_r * np.cos(beta)], axis=1)
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


@dataclass
class Grid:
    """Voxel centres over a box: ``origin`` is the first centre, ``shape`` (nx, ny, nz), ``voxel`` the edge [m]."""
    origin: np.ndarray
    shape: tuple
    voxel: float

    @classmethod
    def covering(cls, low, high, voxel: float) -> "Grid":
        """The grid of ``voxel``-sized cells whose centres cover the box [low, high] (each (3,) [m])."""
        if not voxel > 0:
            raise TinodeError(f"voxel: must be positive, got {voxel}")
        low, high = np.asarray(low, float), np.asarray(high, float)
        if (high < low).any():
            raise TinodeError(f"extent: each maximum must be at least its minimum, got {low.tolist()} .. {high.tolist()}")
        shape = tuple(int(v) for v in np.floor((high - low) / voxel).astype(int) + 1)
        span = (np.array(shape) - 1) * voxel
        return cls(origin=(low + high - span) / 2, shape=shape, voxel=float(voxel))

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def centres(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """(stop - start, 3) centres of voxels start .. stop in x-major order (index = (ix * ny + iy) * nz + iz)."""
        idx = np.arange(start, self.size if stop is None else stop)
        ijk = np.stack(np.unravel_index(idx, self.shape), axis=1)
        return self.origin + ijk * self.voxel


def workspace_box(robot, samples: int = EXTENT_SAMPLES, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(n_ee, 3) low and high corners of the end effectors' positions over uniform configurations [m]."""
    rng = np.random.default_rng(seed)
    low, high = np.full((robot.n_ee, 3), np.inf), np.full((robot.n_ee, 3), -np.inf)
    for start in range(0, samples, 50_000):
        p = robot.fk(robot.uniform(min(50_000, samples - start), rng))[..., :3]
        low, high = np.minimum(low, p.min(axis=0)), np.maximum(high, p.max(axis=0))
    return low, high


class VoxelSource:
    """The voxels of every end effector's grid as job rows: values (rows, 4) = end-effector index, centre x, y, z."""
    def __init__(self, grids: list[Grid], description: dict):
        self.grids = grids
        self.description = description
        self.starts = np.cumsum([0] + [g.size for g in grids])

    def fingerprint(self) -> dict:
        return self.description

    def count(self) -> int:
        return int(self.starts[-1])

    def chunks(self, rows: int, first: int = 0):
        total = self.count()
        for i in range(first, -(-total // rows)):
            a, b = i * rows, min((i + 1) * rows, total)
            blocks = []
            for e, grid in enumerate(self.grids):
                lo, hi = max(a, self.starts[e]), min(b, self.starts[e + 1])
                if lo < hi:
                    c = grid.centres(lo - self.starts[e], hi - self.starts[e])
                    blocks.append(np.concatenate([np.full((len(c), 1), float(e)), c], axis=1))
            yield Chunk(i, a, np.concatenate(blocks), lambda r, a=a: f"voxel {a + r}")


class ReachWorker(SolverWorker):
    """Reachability of a chunk of voxels (see the module docstring).

    Args:
        model: a model file; solver: IKSolver keyword arguments.
        quats: (N, 4) orientations tried at every voxel.
        neutral: (n_ee, 7) poses given as the free end effectors' targets.
        n: solutions asked per pose; options: further solve keyword arguments (tolerances,
            max_iters, max_starts, latent_std).
        seed: the job's seed (chunk i: seeds [seed, i, 0] for the positions, [seed, i, 1] for the poses).
    Work inputs: ``voxels`` (rows, 4). Done arrays: reachable, solutions (rows, N), index,
    manipulability (rows,); stats: poses, reachable, positions_reachable, starts, total_s.
    """
    def __init__(self, model: str, solver: dict, quats, neutral, n: int, options: dict, seed: int):
        super().__init__(model, solver)
        self.quats, self.neutral = np.asarray(quats, float), np.asarray(neutral, float)
        self.n, self.options, self.seed = int(n), dict(options), int(seed)

    def __call__(self, work: Work) -> Done:
        voxels = work.inputs["voxels"]
        m, nq = len(voxels), len(self.quats)
        out = {"reachable": np.zeros((m, nq), bool), "solutions": np.zeros((m, nq), np.int16),
               "index": np.zeros(m), "manipulability": np.full(m, np.nan)}
        stats = {"poses": float(m * nq), "reachable": 0.0, "positions_reachable": 0.0, "starts": 0.0, "total_s": 0.0}
        for e in np.unique(voxels[:, 0]).astype(int):
            rows = np.flatnonzero(voxels[:, 0] == e)
            self._voxels(e, rows, voxels[rows, 1:], work.index, out, stats)
        return Done(work.index, out, stats)

    def _targets(self, e: int, positions, quats) -> np.ndarray:
        t = np.broadcast_to(self.neutral, (len(positions), *self.neutral.shape)).copy()
        t[:, e, :3], t[:, e, 3:] = positions, quats
        return t

    def _bounds(self, e: int, rotation_free: bool) -> np.ndarray:
        b = np.full((len(self.neutral), 6), np.inf)
        b[e] = [0, 0, 0] + ([np.inf] * 3 if rotation_free else [0, 0, 0])
        return b

    def _voxels(self, e, rows, centres, index, out, stats) -> None:
        solver, nq = self.solver(), len(self.quats)
        identity = np.broadcast_to([1.0, 0, 0, 0], (len(centres), 4))
        at = solver.solve(self._targets(e, centres, identity), n=1, seed=chunk_seed(self.seed, index, 0),
                          bounds=self._bounds(e, True), **self.options)
        stats["starts"] += float(at.starts.sum())
        stats["total_s"] += at.timings["total"]
        live = np.flatnonzero(at.success[:, 0])
        stats["positions_reachable"] += float(len(live))
        if len(live) == 0:
            return
        poses = self._targets(e, np.repeat(centres[live], nq, axis=0), np.tile(self.quats, (len(live), 1)))
        res = solver.solve(poses, n=self.n, seed=chunk_seed(self.seed, index, 1), bounds=self._bounds(e, False), **self.options)
        stats["starts"] += float(res.starts.sum())
        stats["total_s"] += res.timings["total"]
        count = res.success.sum(axis=1).reshape(len(live), nq)
        out["solutions"][rows[live]] = count
        out["reachable"][rows[live]] = count > 0
        out["index"][rows[live]] = (count > 0).mean(axis=1)
        stats["reachable"] += float((count > 0).sum())
        exact = res.success.ravel()
        if exact.any():
            q = res.joints.reshape(-1, solver.robot.dof)[exact]
            jac = solver.robot.jacobian(q)[:, e]
            manip = np.sqrt(np.clip(np.linalg.det(jac @ jac.transpose(0, 2, 1)), 0, None))
            voxel = np.repeat(np.arange(len(live)), nq * self.n)[exact]
            total = np.bincount(voxel, manip, minlength=len(live))
            seen = np.bincount(voxel, minlength=len(live))
            with np.errstate(invalid="ignore", divide="ignore"):
                out["manipulability"][rows[live]] = np.where(seen > 0, total / seen, np.nan)


def check_map_path(path) -> None:
    """Refuse a map file name that is not .h5 / .hdf5, before any work is done."""
    if path is None or not str(path).lower().endswith((".h5", ".hdf5")):
        raise TinodeError(f"{path}: a reachability map is written as .h5")


def write_map(path, chunks, grids: list[Grid], ee_links, quats, attrs: dict) -> None:
    """Write a reachability map (.h5) from the job's chunks (voxel order, end effector after end effector).

    Layout: attributes ``attrs`` (JSON for non-scalars); ``orientations`` (N, 4);
    per end effector a group named for its link with attributes origin, shape,
    voxel and datasets centres (V, 3), reachable (V, N) bool, solutions (V, N),
    index (V,), manipulability (V,).
    """
    h5py = require("h5py")
    check_map_path(path)
    nq = len(quats)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        for name, value in attrs.items():
            f.attrs[name] = value if isinstance(value, (int, float, str)) else json.dumps(value)
        f["orientations"] = quats
        groups = []
        for link, grid in zip(ee_links, grids):
            g = f.create_group(link)
            g.attrs["origin"], g.attrs["shape"], g.attrs["voxel"] = grid.origin, grid.shape, grid.voxel
            g["centres"] = grid.centres()
            for name, shape, dtype in (("reachable", (grid.size, nq), bool), ("solutions", (grid.size, nq), np.int16),
                                       ("index", (grid.size,), np.float64),
                                       ("manipulability", (grid.size,), np.float64)):
                g.create_dataset(name, shape=shape, dtype=dtype, chunks=True)
            groups.append((g, grid.size))
        e, at = 0, 0
        for arrays in chunks():
            rows, done = len(arrays["index"]), 0
            while done < rows:
                g, size = groups[e]
                take = min(rows - done, size - at)
                for name in ("reachable", "solutions", "index", "manipulability"):
                    g[name][at:at + take] = arrays[name][done:done + take]
                done, at = done + take, at + take
                if at == size:
                    e, at = e + 1, 0
