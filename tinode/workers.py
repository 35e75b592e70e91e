"""The per-chunk work of big jobs, as picklable objects (a Ray actor holds one; so does a local run).

A worker is built from plain values (a model file, options) and loads what
it needs on its first chunk, so sending it to another process costs a few
bytes, and each process loads its model once.
"""

from __future__ import annotations

import numpy as np

from .csvfiles import pose_columns
from .jobs import Done, Work, chunk_seed
from .kernels import fk as _fk
from .optional import require


class SolverWorker:
    """A worker that loads its IKSolver from a model file on first use and pickles without it.

    Args:
        model: a model file (``IKModel.path``); solver: IKSolver keyword arguments.
        loaded: that file's IKModel where the caller has it already (a local run: the
            model is not read twice); it stays behind when the worker is pickled.
    """

    def __init__(self, model: str, solver: dict, loaded=None):
        self.model, self.solver_options = str(model), dict(solver)
        self._loaded, self._solver = loaded, None

    def __getstate__(self):
        return {**self.__dict__, "_loaded": None, "_solver": None}

    def solver(self):
        """The IKSolver, loaded on first use."""
        if self._solver is None:
            # Imported here: they bring torch, which `tinode fk` (FKWorker) never needs.
            from .modelfile import load_model
            from .solver import IKSolver

            self._solver = IKSolver(self._loaded or load_model(self.model), **self.solver_options)
        return self._solver


class SolveWorker(SolverWorker):
    """IK for a chunk of targets: :meth:`tinode.IKSolver.solve` seeded per chunk.

    Args:
        model: a model file (``IKModel.path``); loaded: as for :class:`SolverWorker`.
        solver: IKSolver keyword arguments (backend, steps, method, matmul, start_flow).
        options: solve keyword arguments (n, latent_std, refine, tolerances, max_iters,
            min_distance, locked, bounds); not ``seed`` or ``near``.
        seed: the job's seed; chunk i is solved with :func:`tinode.jobs.chunk_seed` (seed, i).
    Work inputs: ``targets`` (rows, n_ee, 7) and optionally ``near`` (rows, dof).
    Done arrays: joints (rows, n, dof), pos_err_mm, rot_err_deg, success (rows, n), targets;
    stats: solutions, exact, solved (targets with all n exact), starts, sample_s, refine_s, total_s.
    """

    def __init__(self, model: str, solver: dict, options: dict, seed: int, loaded=None):
        super().__init__(model, solver, loaded)
        self.options, self.seed = dict(options), int(seed)

    def __call__(self, work: Work) -> Done:
        targets = work.inputs["targets"]
        res = self.solver().solve(targets, seed=chunk_seed(self.seed, work.index), near=work.inputs.get("near"),
                                  **self.options)
        t = res.timings
        stats = {"solutions": float(res.success.size), "exact": float(res.success.sum()),
                 "solved": float(res.success.all(axis=1).sum()), "starts": float(res.starts.sum()),
                 "sample_s": t["sample"], "refine_s": t["refine"], "total_s": t["total"],
                 "free": float(res.free.sum()) if res.free is not None else 0.0}
        arrays = {"joints": res.joints, "pos_err_mm": res.pos_err_mm, "rot_err_deg": res.rot_err_deg,
                  "success": res.success, "targets": targets}
        if res.free is not None:
            arrays.update(clearance_mm=res.clearance_mm, free=res.free)
        return Done(work.index, arrays, stats)


def solve_columns(joint_names, checked: bool = False):
    """The CSV columns of a solve result chunk: target,solution,<joints>,pos_err_mm,rot_err_deg,success,
    then clearance_mm,free where a collision check ran (``checked``)."""
    def columns(arrays: dict, start: int) -> dict:
        k, n, dof = arrays["joints"].shape
        cols = {"target": start + np.repeat(np.arange(k), n), "solution": np.tile(np.arange(n), k)}
        flat = np.asarray(arrays["joints"]).reshape(k * n, dof)
        cols.update({name: flat[:, j] for j, name in enumerate(joint_names)})
        cols.update(pos_err_mm=np.asarray(arrays["pos_err_mm"]).ravel(),
                    rot_err_deg=np.asarray(arrays["rot_err_deg"]).ravel(),
                    success=np.asarray(arrays["success"]).ravel().astype(np.int8))
        if checked:
            cols.update(clearance_mm=np.asarray(arrays["clearance_mm"]).ravel(),
                        free=np.asarray(arrays["free"]).ravel().astype(np.int8))
        return cols
    return columns


class FKWorker:
    """Forward kinematics of a chunk of joint configurations (in this process: FK needs no actors).

    Args:
        robot: a loaded :class:`tinode.Robot`.
        device: the process's :class:`tinode.device.Device` (None: host arrays, Taichi's arch). Where kernels
            take tensors (CUDA), a chunk crosses to it once as a tensor and its poses come back once.
    Work inputs: ``joints`` (rows, dof). Done arrays: ``poses`` (rows, n_ee, 7).
    """

    def __init__(self, robot, device=None):
        self.robot, self.device = robot, device

    def __call__(self, work: Work) -> Done:
        q = work.inputs["joints"]
        if self.device is None or not self.device.resident:
            return Done(work.index, {"poses": self.robot.fk(q)})
        q = require("torch").as_tensor(np.asarray(q), device=self.device.torch)   # in its dtype, as robot.fk computes it
        return Done(work.index, {"poses": _fk.forward(self.robot.chain, q)[0].cpu().numpy()})


def pose_columns_of(ee_links):
    """The CSV columns of an FK chunk: x..qz, or LINK.x..LINK.qz per end effector."""
    names = pose_columns(ee_links, prefixed=len(ee_links) > 1)

    def columns(arrays: dict, start: int) -> dict:
        flat = np.asarray(arrays["poses"]).reshape(len(arrays["poses"]), -1)
        return {name: flat[:, j] for j, name in enumerate(names)}
    return columns
