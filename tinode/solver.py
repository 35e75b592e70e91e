"""Batched IK: latent samples -> CNF -> raw joints -> LM refinement -> exact, diverse solutions.

    solver = tinode.IKSolver(tinode.load_model("panda"))
    res = solver.solve(targets, n=10)        # targets (k, 7 * n_ee): x, y, z, qw, qx, qy, qz [, ...]
    res.joints                               # (k, 10, dof)

With refinement on, ``n`` asks for n exact solutions per reachable target. Starts
that do not converge (or give up early, still far off) are replaced by fresh
latents in further rounds, each round sized at the mean from the exact rate
seen so far (a round of a few starts, whose cost is its fixed part, for a sure
finish), until every target has its n or has used its retry budget; only those
targets come back with failures, their least wrong starts refined in full.

Every per-start array (latents, conditions, raw joints, refinement state,
errors, the kept slots) is a torch tensor on the solver's device from the
first latent to the last round; the host reads one number per round (the
round's size) and receives the solutions at the end. On a CPU the kernels
take those tensors as numpy views; on CUDA they take them as they are.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from .device import select as select_device
from .errors import TinodeError
from .kernels import collision as _kc
from .kernels import fk as _fk
from .kernels import refine as _refine
from .kernels.runtime import is_tensor
from .pose import bounded_errors, pose_errors
from .chainflow import ChainSampler
from .integration import DEFAULT as DEFAULT_RAW
from .modelfile import measured_start_rate

# The integrator each job needs (docs/models.md, "Integrator per job"): raw
# output is only as good as the integration, so the one measured per factor for
# the model (tinode.integration.tune: `tinode tune`, and the end of training),
# RK4-8 for a model never measured; a refined start only has to
# land in the right basin, and midpoint with 2 steps keeps most of RK4's
# diversity at an eighth of RK4-8's network evaluations. One solution per target
# takes it too: Euler-2 was as fast but left more targets inexact (bench/solve.py,
# 1000 Panda targets, n = 1: 99.6 % and 99.8 % exact against midpoint-2's 100 % in
# two runs, 2026-12-16 and 2026-12-17, at equal wall time), and it lost more with
# locked joints (joint 1 locked: 98.4 % against 99.8 %).
START_INTEGRATOR = ("midpoint", 2)
# A distilled flow (`tinode train --distill`) learnt one destination per latent, along
# paths that cross less, so two Euler steps land nearly where midpoint-2 does: its first
# round draws with Euler-2, half the network evaluations, and the few hard targets its
# starts miss are retried by later rounds at START_INTEGRATOR. The shipped Panda start
# flow against midpoint-2 in every round (`python bench/startflows.py robots/panda.tinode
# --every-round-alike`, 2026-12-18 07:30Z, the 2-core AMD VM; docs/latency.md): 1000 x 100
# 1.11 against 1.37 s (3.61 against 3.76 rad), 200,000 targets 2.42 against 2.82 s, as many
# targets left inexact (13 against 10 of 24,000 at 1000 a call); Euler-2 in every round
# left more (200 x 100: 380 against 297 of 80,000 solutions). Not for a flow trained on
# fresh samples: its Euler-2 starts were less diverse (2.85 rad at 200 x 100, under 3.0).
DISTILLED_FIRST_ROUND = ("euler", 2)
# Per-start exact rate assumed before the rate of the flow that draws the starts is known
# (`tinode eval --save` stores the model's and its start flow's): two thirds, so an
# unmeasured flow's first round errs towards more starts. And the floor that keeps round
# sizes finite on hard targets.
DEFAULT_EXACT_RATE = 0.67
MIN_RATE = 0.05
# Latent std of a solve unless told (refinement starts: wide for diversity, still near).
DEFAULT_LATENT_STD = 1.0
# Null-space rounds that move the nearest solution towards its reference (IKSolver._toward).
NEAR_ROUNDS = 2
# A round planned at this many starts or fewer costs its fixed part (launches, bookkeeping,
# the sampler's floor: 3-12 ms on a 2-core CPU) more than its starts (bench/sample.py,
# midpoint-2 on a 128-wide flow: the fused kernel at tile 1 takes 1 to 16 rows in 0.9-2.7 ms,
# torch 17 to 32 in about 4.4 ms, a 64-wide one 64 rows in 3.0 ms), so it is sized for a sure
# finish instead: enough starts that a target gets its solutions with 99 % (SURE deviations
# above the mean). A small job then rarely needs a second round, and neither does the last
# round of a large one. 128 rather than 32 (a throwaway script, calls alternating, 2026-12-18
# 08:56Z, the 2-core AMD VM, nothing else running): 30 targets x 4 15.1 -> 11.2 ms (Panda),
# 26.1 -> 18.0 ms (TOCABI); 100 targets 16.9 -> 16.2 and 31.2 -> 27.8 ms; 200 and 1000
# targets the same within the spread.
SMALL_ROUND = 128
SURE = 2.33
# A solve's starts still farther than GIVE_UP_MM from their targets after GIVE_UP_AFTER
# iterations stop there: a fresh start costs less than their remaining iterations. Panda
# start-flow starts as a solve draws them (20,000, a throwaway script, 2026-12-18, the 2-core
# AMD VM): 15.9 % never converge in 30 iterations and take 55 % of all iterations; 14.5 % of
# starts give up at 15 iterations and 3 mm, catching 87 % of the failures and 0.65 % of the
# starts that would have converged.
# A target left without its n solutions has its least wrong starts refined on, to max_iters.
# Small rounds (SMALL_ROUND) do not give up: a hard target whose every start creeps (the
# one-target row of bench/solve.py: all three starts 3.6-6.7 mm off at 15 iterations) took
# 3-4 rounds and 11 ms instead of one round and 3.4 ms.
GIVE_UP_AFTER = 15
GIVE_UP_MM = 3.0
# A target whose own starts have refined exactly less often than this, counting one exact
# start in two in advance ((exact + 1) / (starts + 2): after four failures and no success),
# lies where the flow sends its latents astray: its later starts are uniform within the
# limits (the locked ones included), which fail independently of the flow. The shipped
# Panda model (a throwaway script, calls alternating, one thread of the 2-core AMD VM,
# 2026-12-18 07:50Z): targets left inexact 14 -> 1 of 15,000 (1000 per call), 21 -> 8 of
# 60,000, 387 -> 297 of 80,000 solutions (200 x 100); with a joint locked, n = 3 on 1000
# targets: 99.56 -> 99.72 % (joint 1), 99.79 -> 99.94 % (joint 4), 7-15 % faster; times
# otherwise within the spread.
UNIFORM_BELOW = 0.2
# A raw sample that the flow carried beyond a joint limit (clamped onto it) is drawn again
# from a fresh latent, up to REDRAWS times, then kept clamped: the flow's mass outside the
# limits is its error, and raw output is its density within them. The shipped Panda model,
# 400 targets x 100 at latent std 0.5 (a throwaway script, 2026-12-18 09:03-09:05Z, one
# thread of the 2-core AMD VM, nothing else running; `tinode eval --save` after it: 95.00 ->
# 96.42 %, docs/models.md): 12.8 % of its samples had a joint on a limit, and those refined exactly
# 84.9 % of the time against 96.9 %; redrawn (12.8 -> 3.4 -> 1.2 -> 0.6 -> 0.3 % still out),
# the raw median fell 9.48 -> 8.84 mm, and the per-start exact rate rose 95.38 -> 96.63 %
# (diversity 3.15 -> 2.97 rad: mass no longer piled on the limits). A solve's refinement
# starts are not redrawn: a start that fails is replaced by the next round's.
REDRAWS = 4
# The largest joint change a tracked answer may make [rad]: a controller's step at 1 kHz
# is far smaller, so a larger one is a jump to another branch, which the flow replaces.
TRACK_STEP = 0.1
# What a solve's ``collision`` may check (IKSolver.collision_check).
COLLISION_MODES = ("self", "scene", "none")


def model_geometry(model, geometry=None, srdf=None):
    """The collision model a solver checks (None: the robot has no geometry).

    ``geometry``: a CollisionModel, or a URDF path to read one from; None: the one the
    model file stores, else one built from its stored URDF. With ``srdf``, the pairs are
    chosen again with its ``<disable_collisions>`` added.
    """
    from pathlib import Path

    from .collision import CollisionModel, build_collision_model

    if isinstance(geometry, CollisionModel) and srdf is None:
        return geometry
    if geometry is not None and not isinstance(geometry, CollisionModel):
        path = Path(geometry)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise TinodeError(f"{path}: cannot read: {exc}") from None
        return build_collision_model(model.robot, text, where=str(path), base_dir=path.parent, srdf=srdf)
    stored = getattr(model, "collision", None)
    if srdf is None and (stored is not None or getattr(model, "collision_stored", False)):
        return stored
    if "<collision" not in model.robot.urdf_text:
        return None
    return build_collision_model(model.robot, where=str(getattr(model, "path", model.robot.name)), srdf=srdf)


def locked_limits(robot, locked: dict) -> tuple[np.ndarray, np.ndarray, dict]:
    """(lower, upper, held): limits with each locked joint's range shrunk to its value, and
    {joint index: value} of the joints so held (what :meth:`IKSolver.flow` sets before later factors sample).

    Raises:
        TinodeError: an unknown joint name, or a value that is not finite or lies outside the joint's limits.
    """
    lower, upper = robot.lower.copy(), robot.upper.copy()
    names = robot.joint_names
    for name, value in locked.items():
        if name not in names:
            raise TinodeError(f"locked: unknown joint {name!r}; the joints are {', '.join(names)}")
        j, value = names.index(name), float(value)
        if not (np.isfinite(value) and lower[j] - 1e-9 <= value <= upper[j] + 1e-9):
            raise TinodeError(f"locked: {name} = {value} is outside its limits [{lower[j]:g}, {upper[j]:g}]")
        lower[j] = upper[j] = min(max(value, robot.lower[j]), robot.upper[j])
    return lower, upper, {names.index(name): float(lower[names.index(name)]) for name in locked}


def distilled(training: dict | None) -> bool:
    """Whether a flow was trained by distillation, from its training summary (a model's
    ``training`` or ``start_training``)."""
    return ((training or {}).get("settings") or {}).get("distill") is not None


def raw_integrator(model) -> tuple:
    """The model's raw integrator: (methods, steps) per factor as `tinode tune` stored it, else RK4-8."""
    stored = model.metrics.get("raw_integrator")
    if not stored:
        return DEFAULT_RAW
    return tuple(stored["method"]), tuple(int(s) for s in stored["steps"])


@dataclass
class Solutions:
    """What :meth:`IKSolver.solve` returns.

    Attributes:
        joints: (k, n, dof) joint values [rad, m], within the limits.
        pos_err_mm: (k, n) position error, worst over end effectors [mm]; with bounds, what lies beyond them.
        rot_err_deg: (k, n) rotation error (full geodesic angle), worst over end effectors [deg];
            with bounds, the norm of the rotation vector beyond them.
        success: (k, n) True where both errors meet the tolerances (and joints are within limits).
        starts: (k,) latent samples drawn per target, all rounds together.
        iterations: (k, n) refinement iterations of each returned solution (0 when raw).
        timings: seconds spent per phase: 'sample', 'refine', 'total'.
        collision: what was checked: 'self', 'scene' (the scene and self-collision) or 'none'.
        clearance_mm: (k, n) smallest signed distance over the checked pairs [mm] (negative in
            penetration), None when nothing was checked.
        free: (k, n) clearance above the margin, None when nothing was checked. With a
            check, ``success`` requires it.
    """

    joints: np.ndarray
    pos_err_mm: np.ndarray
    rot_err_deg: np.ndarray
    success: np.ndarray
    starts: np.ndarray
    iterations: np.ndarray
    timings: dict = field(default_factory=dict)
    collision: str = "none"
    clearance_mm: np.ndarray | None = None
    free: np.ndarray | None = None

    @property
    def exact_rate(self) -> float:
        """Share of returned solutions that meet the tolerances."""
        return float(self.success.mean()) if self.success.size else 0.0

    @property
    def targets_solved(self) -> float:
        """Share of targets with every one of their n solutions exact."""
        return float(self.success.all(axis=1).mean()) if self.success.size else 0.0


@dataclass
class Refined:
    """What :meth:`IKSolver.refine` returns, one row per start: numpy arrays, or tensors on the device.

    Attributes:
        q: (N, dof) refined joints [rad, m], within the limits.
        pos_err_mm: (N,) position error, worst over end effectors [mm] (beyond the bounds, with some).
        rot_err_deg: (N,) rotation error, full geodesic angle, worst over end effectors [deg] (ditto).
        iters: (N,) refinement iterations.
        ok: (N,) the success rule: both errors within the tolerances, every joint within its limits,
            and with a collision check every pair apart by more than the margin.
        clearance_mm: (N,) smallest signed distance over the checked pairs [mm]: exact within the
            hinge's reach (kernels.refine.COLLISION_REACH past the margin), a lower bound beyond it;
            1e33 unchecked.
    """

    q: np.ndarray
    pos_err_mm: np.ndarray
    rot_err_deg: np.ndarray
    iters: np.ndarray
    ok: np.ndarray
    clearance_mm: np.ndarray


def as_targets(targets, n_ee: int) -> np.ndarray:
    """(k, 7 * n_ee) or (7 * n_ee,) or (k, n_ee, 7) poses -> (k, n_ee, 7) float64, unit quaternions.

    Raises:
        TinodeError: a shape that does not fit ``n_ee`` end effectors, a non-finite value,
            or a zero quaternion.
    """
    arr = np.asarray(targets, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim == 2 and arr.shape[1] == 7 * n_ee:
        arr = arr.reshape(len(arr), n_ee, 7)
    if arr.ndim != 3 or arr.shape[1:] != (n_ee, 7):
        raise TinodeError(f"targets must have shape (k, {7 * n_ee}) for {n_ee} end effector(s), "
                          f"got {np.shape(targets)}")
    if not np.isfinite(arr).all():
        row = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise TinodeError(f"target {row} has a non-finite value")
    norms = np.linalg.norm(arr[..., 3:], axis=-1, keepdims=True)
    if (norms < 1e-9).any():
        row = int(np.argwhere(norms[..., 0] < 1e-9)[0, 0])
        raise TinodeError(f"target {row} has a zero quaternion")
    arr = arr.copy()
    arr[..., 3:] /= norms
    return arr


def as_bounds(bounds, n_ee: int) -> np.ndarray | None:
    """(n_ee, 6) per-axis bounds [m, rad] from (6,), (n_ee, 6) or (6 * n_ee,); None stays None.

    Raises:
        TinodeError: another shape, a negative or NaN bound (``inf`` frees an axis).
    """
    if bounds is None:
        return None
    arr = np.asarray(bounds, dtype=np.float64)
    if arr.shape == (6 * n_ee,):
        arr = arr.reshape(n_ee, 6)
    if arr.shape not in ((6,), (n_ee, 6)):
        raise TinodeError(f"bounds: need 6 values (x, y, z [m], rx, ry, rz [rad]) for every end effector or "
                          f"6 per end effector ({6 * n_ee}), got shape {np.shape(bounds)}")
    if np.isnan(arr).any() or (arr < 0).any():
        raise TinodeError("bounds: must not be negative or NaN (inf frees an axis)")
    return np.array(np.broadcast_to(arr, (n_ee, 6)))


class IKSolver:
    """Many exact IK solutions for many targets, in batches.

    Args:
        model: an IKModel (``tinode.load_model``).
        backend: sampler backend ('auto', 'torch', 'taichi-fused', 'taichi-split').
        matmul: dtype of the split backend's hidden products ('auto', 'float32',
            'bfloat16'; see :mod:`tinode.sampler`).
        steps, method: fixed-step integration of the flow; by default chosen per job
            (see :meth:`integrator`).
        device: 'auto', 'cpu', 'cuda' or 'cuda:N' (:func:`tinode.device.select`; default the
            process's choice). A solve keeps every start's latents, joints, refinement state
            and errors there, from sampling to the returned solutions, which alone come back
            to the host.
        start_flow: draw refinement starts from the model's start flow, a cheaper network
            (:attr:`IKModel.start_flow`); None: when the model carries one. Raw output and
            paths always come from the model's own flow.
        geometry: collision geometry to check instead of the model's own: a
            :class:`tinode.collision.CollisionModel`, or the path of a URDF with ``<collision>``
            elements whose links hang from the model's joints (e.g. for a model trained on a
            URDF without them).
        srdf: an SRDF file whose ``<disable_collisions>`` pairs are left out too.
    """

    def __init__(self, model, backend: str = "auto", steps: int | None = None, method: str | None = None,
                 matmul: str = "auto", device: str | None = None, start_flow: bool | None = None,
                 geometry=None, srdf=None):
        self.model = model
        self.robot = model.robot
        self.geometry = model_geometry(model, geometry, srdf)
        # Compiled collision sets per (mode, scene), and what compiling them told the user.
        self._collision_sets: dict = {}
        self.notes: tuple[str, ...] = ()
        # Refiners of track() per (k, settings): their buffers and prepared launch are reused.
        self._trackers: dict = {}
        self.device = select_device(device)
        dev = self.device.torch
        self.sampler = ChainSampler(model.robot, model.space, model.flow.to(dev), backend=backend,
                                    matmul=matmul, device=dev)
        if start_flow and model.start_flow is None:
            raise TinodeError(f"{model.path}: the model carries no start flow (add one with "
                              f"`tinode export MODEL OUT --start-flow SMALL.tinode`)")
        use_start = model.start_flow is not None if start_flow is None else bool(start_flow)
        # The sampler of refinement starts: the start flow's, else the model's own.
        self.starter = (ChainSampler(model.robot, model.start_space, model.start_flow.to(dev), backend=backend,
                                     matmul=matmul, device=dev) if use_start else self.sampler)
        # Whether the flow that draws the starts is distilled (see DISTILLED_FIRST_ROUND).
        self.starter_distilled = distilled(model.start_training if use_start else model.training)
        self.steps = steps
        self.method = method

    def collision_check(self, collision: str | None = None, scene=None):
        """(mode, compiled set or None) of a solve's ``collision`` and ``scene`` arguments.

        ``collision``: 'self', 'scene' (the scene and self-collision), 'none', or None: 'scene'
        with a scene, 'self' when the robot has collision geometry, else 'none'. The compiled
        sets are kept per scene object, so a loop over calls compiles once; what compiling
        told (pairs left out, geometry unchecked) is added to :attr:`notes`.

        Raises:
            TinodeError: an unknown mode, 'self' on a robot without geometry, 'scene' without a scene.
        """
        from .scene import Scene, as_scene

        scene_obj = scene if isinstance(scene, Scene) or scene is None else as_scene(scene)
        if collision is None:
            collision = "scene" if scene_obj is not None else ("self" if self.geometry is not None else "none")
        if collision not in COLLISION_MODES:
            raise TinodeError(f"collision: {collision!r} is not one of {', '.join(COLLISION_MODES)}")
        if collision == "none":
            return "none", None
        if collision == "self" and self.geometry is None:
            raise TinodeError(f"collision: {self.robot.name} has no collision geometry (its URDF has no "
                              "<collision> elements); give a scene or use 'none'")
        if collision == "scene" and scene_obj is None:
            raise TinodeError("collision: 'scene' needs a scene")
        key = (collision, id(scene_obj) if collision == "scene" else None)
        hit = self._collision_sets.get(key)
        if hit is None or hit[0] is not scene_obj:
            from .collision import collision_set

            compiled = collision_set(self.robot, self.geometry, scene_obj if collision == "scene" else None)
            hit = self._collision_sets[key] = (scene_obj, compiled)
            self.notes += tuple(n for n in compiled.notes if n not in self.notes)
        return collision, hit[1]

    def check_for(self, collision: str | None = None, scene=None, margin_mm: float = 0.0) -> tuple | None:
        """What :meth:`refine` takes as ``check`` for a solve's collision arguments: (CollisionSet,
        margin [m]), or None when nothing is checked (see :meth:`collision_check`)."""
        if not margin_mm >= 0:
            raise TinodeError(f"margin must not be negative, got {margin_mm}")
        _, compiled = self.collision_check(collision, scene)
        return None if compiled is None else (compiled.cset, margin_mm / 1000.0)

    def clearance(self, joints, collision: str | None = None, scene=None) -> np.ndarray | None:
        """Smallest signed distance [mm] over the checked pairs of (..., dof) joints, shaped (...);
        None when the check is 'none' (see :meth:`collision_check`)."""
        from .kernels.collision import min_distance

        _, compiled = self.collision_check(collision, scene)
        if compiled is None:
            return None
        joints = np.asarray(joints, dtype=np.float64)
        d = min_distance(compiled.cset, joints.reshape(-1, self.robot.dof))
        return 1000.0 * d.reshape(joints.shape[:-1])

    def integrator(self, refine: bool, first_round: bool = False) -> tuple:
        """(method, steps) for a job: the caller's choice; else for raw output the model's
        measured integrator (methods and steps, tuples of one per factor; RK4-8 if it has
        none), for refinement starts midpoint-2, or Euler-2 in a solve's first round where
        a distilled flow draws them (:data:`DISTILLED_FIRST_ROUND`)."""
        if self.method or self.steps:
            return self.method or DEFAULT_RAW[0], int(self.steps or DEFAULT_RAW[1])
        if not refine:
            return raw_integrator(self.model)
        return DISTILLED_FIRST_ROUND if first_round and self.starter_distilled else START_INTEGRATOR

    def start_rate(self) -> float:
        """The share of refinement starts expected to refine exactly, which sizes a solve's first
        round: what `tinode eval --save` measured for the flow that draws them, its starts drawn
        as a solve's first round draws them (the start flow's own where it draws them), else
        :data:`DEFAULT_EXACT_RATE`."""
        rate = measured_start_rate(self.model.start_metrics if self.starter is not self.sampler
                                   else self.model.metrics)
        return DEFAULT_EXACT_RATE if rate is None else rate

    def flow(self, targets: np.ndarray, z: np.ndarray, integrator: tuple[str, int], repeats=None,
             held: dict | None = None) -> np.ndarray:
        """Raw joints: latents pushed through the flow, clamped to the limits.

        Args:
            targets: (M, n_ee, 7) poses, one per latent; or (k, n_ee, 7) with ``repeats``.
            z: (M, dof) float32 latents (already scaled by the latent std).
            integrator: (method, steps), e.g. from :meth:`integrator`.
            repeats: None, an int n (each target serves n consecutive latents) or a (k,)
                array of counts; the conditioning of a shared target is computed once.
        Returns:
            (M, dof) float64 joints: numpy for numpy latents, a tensor on the device for tensors.
        """
        return self.sampler.sample(targets, z, steps=integrator[1], method=integrator[0], repeats=repeats, held=held)

    def sample_raw(self, targets: np.ndarray, counts: np.ndarray, latent_std: float,
                   rng: np.random.Generator, integrator: tuple[str, int], held: dict | None = None) -> np.ndarray:
        """Raw joints for ``counts[i]`` fresh latents per target (k, n_ee, 7): (sum(counts), dof), target-major;
        a sample beyond a joint limit is drawn again (:data:`REDRAWS`)."""
        def fresh(m):
            return rng.standard_normal((m, self.robot.dof), dtype=np.float32) * np.float32(latent_std)
        q = self.flow(targets, fresh(int(np.sum(counts))), integrator, repeats=counts, held=held)
        return self.within_limits(q, np.repeat(targets, counts, axis=0), fresh, integrator, held)

    def within_limits(self, q, targets, fresh, integrator: tuple, held: dict | None = None):
        """Raw joints with each row the flow carried beyond a joint limit (clamped onto it: an
        unfolded, unheld joint exactly on a limit) drawn again from a fresh latent, up to
        :data:`REDRAWS` times; what is still beyond then stays clamped.

        Args:
            q: (M, dof) raw joints from :meth:`flow` (numpy, or a tensor on the device), changed in place.
            targets: (M, n_ee, 7) each row's target, of q's kind.
            fresh: ``fresh(m)`` -> (m, dof) float32 latents (scaled by the latent std), of q's kind.
        Returns:
            q.
        """
        robot = self.robot
        free = ~self.model.space.folded & (robot.lower < robot.upper)
        free[list(held or {})] = False
        if is_tensor(q):
            lower, upper, free = (torch.as_tensor(a, device=q.device) for a in (robot.lower, robot.upper, free))
        else:
            lower, upper = robot.lower, robot.upper
        for _ in range(REDRAWS):
            beyond = (((q <= lower) | (q >= upper)) & free).any(1)
            rows = torch.nonzero(beyond).squeeze(1) if is_tensor(q) else np.flatnonzero(beyond)
            if len(rows) == 0:
                break
            q[rows] = self.flow(targets[rows], fresh(len(rows)), integrator, held=held)
        return q

    def solve(self, targets, n: int = 1, latent_std: float = DEFAULT_LATENT_STD, refine: bool = True,
              seed: int | None = None, tol_pos_mm: float = 0.1, tol_rot_deg: float = 0.1,
              max_iters: int = 30, starts_per_solution: float | None = None,
              max_starts: int | None = None, near=None, min_distance: float = 0.0,
              locked: dict | None = None, bounds=None, collision: str | None = None, scene=None,
              margin_mm: float = 0.0) -> Solutions:
        """Solve IK for every target.

        Args:
            targets: (k, 7 * n_ee) or (7 * n_ee,) poses, x, y, z [m], qw, qx, qy, qz per end effector.
            n: solutions per target (>= 1).
            latent_std: standard deviation s of the latents z ~ N(0, s²I); smaller is more
                accurate raw, larger more diverse.
            refine: run the LM refinement; False returns the raw flow output, a sample beyond a
                joint limit drawn again (:data:`REDRAWS`), then clamped to the limits.
            seed: seeds the latents, so a call is repeatable.
            tol_pos_mm, tol_rot_deg: the success thresholds.
            max_iters: refinement iterations per start.
            starts_per_solution: latents per wanted solution in the first round (default: sized
                from :meth:`start_rate`).
            max_starts: latents per target over all rounds at most (default max(32, 4 n),
                twice that with ``min_distance``, three times with ``locked``:
                a hard target near the joint limits may need a few dozen starts for one
                exact solution, while an unreachable one should not cost hundreds).
            near: (dof,) or (k, dof) reference configurations [rad, m], e.g. where the robot
                is now: each joins its target's first starts (a target it already reaches is
                solved from it), the nearest exact starts are kept, a target's solutions
                come back sorted by joint-space distance to its reference, nearest first,
                and the nearest is moved towards the reference along the null space.
            min_distance: a target's solutions are pairwise at least this far apart
                (Euclidean joint-space distance [rad, m]); near-duplicates are replaced
                by further starts within ``max_starts``.
            locked: {joint name: value [rad, m]}: those joints keep exactly that value in
                every start and solution (refinement holds them as limits lower = upper).
            bounds: a partial pose, TRAC-IK's convention: (6,) for every end effector or
                (n_ee, 6), the deviation seen from the target's frame that counts as none per
                axis, x, y, z [m] and rotation vector x, y, z [rad]; ``inf`` frees an axis.
                Position only: (0, 0, 0, inf, inf, inf); free about the tool's z:
                (0, 0, 0, 0, 0, inf). Refinement minimizes what lies beyond the bounds,
                success is judged on it, and the returned errors are it.
            collision: 'self', 'scene' (the scene and self-collision) or 'none'; default 'scene'
                with a scene, else 'self' where the robot has collision geometry. Refinement
                pushes checked pairs apart (a hinge on their signed distance), and a solution
                succeeds only when every pair is farther apart than ``margin_mm``: a target
                with no free exact solution within its starts comes back failed.
            scene: obstacles in the base frame: a :class:`tinode.scene.Scene`, a scene file's
                path, or its dict (:func:`tinode.scene.as_scene`).
            margin_mm: the distance below which a pair counts as in collision [mm].
        Returns:
            :class:`Solutions`.
        """
        if n < 1:
            raise TinodeError(f"n must be at least 1, got {n}")
        if not min_distance >= 0:
            raise TinodeError(f"min distance must not be negative, got {min_distance}")
        if not refine and (near is not None or min_distance > 0):
            raise TinodeError("near and min_distance choose among refined solutions; they need refinement")
        if not latent_std > 0:
            raise TinodeError(f"latent std must be positive, got {latent_std}")
        t0 = time.perf_counter()
        check = self.check_for(collision, scene, margin_mm)
        mode = self.collision_check(collision, scene)[0]
        targets = as_targets(targets, self.robot.n_ee)
        bounds = as_bounds(bounds, self.robot.n_ee)
        k, dof, dev = len(targets), self.robot.dof, self.device.torch
        lower, upper, hold = self.locked_limits(locked or {})
        ref = None if near is None else np.clip(self.references(near, k), lower, upper)
        # The inputs cross to the device once; from here to the result every per-start array stays there.
        T = torch.as_tensor(targets, device=dev)
        ref = None if ref is None else torch.as_tensor(ref, device=dev)
        limits = tuple(torch.as_tensor(v, device=dev) for v in (lower, upper))
        gen = torch.Generator(device=dev)
        gen.manual_seed(torch_seed(seed))
        timings = {"sample": 0.0, "refine": 0.0}
        def latents(m):
            return torch.randn(m, dof, generator=gen, device=dev, dtype=torch.float32) * latent_std

        def draw(at, counts, total, sampler, integrator):
            return sampler.sample(T[at], latents(total), steps=integrator[1], method=integrator[0], repeats=counts,
                                  held=hold)

        if not refine:
            ts = time.perf_counter()
            raw = self.integrator(False)
            q = draw(slice(None), n, k * n, self.sampler, raw)
            q = self.within_limits(q, T.repeat_interleave(n, 0), latents, raw, hold).cpu().numpy()
            timings["sample"] = time.perf_counter() - ts
            joints = q.reshape(k, n, dof)
            pos, rot, ok = self.errors(joints, targets[:, None], tol_pos_mm, tol_rot_deg, bounds)
            clear = free = None
            if check is not None:
                from .kernels.collision import min_distance

                clear = 1000.0 * min_distance(check[0], q).reshape(k, n)
                free = clear > margin_mm
                ok = ok & free
            timings["total"] = time.perf_counter() - t0
            return Solutions(joints, pos, rot, ok, np.full(k, n), np.zeros((k, n), np.int32), timings,
                             mode, clear, free)

        found = torch.zeros(k, dtype=torch.int64, device=dev)     # exact solutions kept per target
        # Per slot: joints, refinement iterations, errors [mm, deg] and success, as refinement
        # measured them (its FK is the one an extra check would run again).
        slots = (torch.zeros((k, n, dof), dtype=torch.float64, device=dev),
                 torch.zeros((k, n), dtype=torch.int32, device=dev),
                 torch.zeros((k, n), dtype=torch.float64, device=dev),
                 torch.zeros((k, n), dtype=torch.float64, device=dev),
                 torch.zeros((k, n), dtype=torch.bool, device=dev),
                 torch.zeros((k, n), dtype=torch.float64, device=dev))
        starts = torch.zeros(k, dtype=torch.int64, device=dev)
        exact = torch.zeros(k, dtype=torch.int64, device=dev)     # exact starts per target, kept or not
        failures = []                                   # (target, score, slot values) per round
        rate = min(max(1.0 / starts_per_solution if starts_per_solution else self.start_rate(), MIN_RATE), 1.0)
        # Distinct solutions discard near-duplicates, so they get twice the starts; locked
        # joints three times, since the flow's starts do not know the lock (the same setting:
        # 97.8 % of targets solved at 32 starts, 99.6 % at 100 with n = 3); a collision check
        # three times, since the flow's starts do not know the geometry either (bench/collision.py).
        scale = (2 if min_distance > 0 else 1) * (3 if hold else 1) * (3 if check is not None else 1)
        budget = max(32, 4 * n) * scale if max_starts is None else int(max_starts)
        first = True
        while True:
            deficit = n - found
            budget_left = budget - starts
            active = (deficit > 0) & (budget_left > 0)
            # The round's size is the one value each round reads back (twice for a small round),
            # with how many of its starts the flow draws: they size the arrays.
            # The starts that meet each target's deficit on average at the exact rate
            # seen so far, rounded: the targets left short retry in a smaller round.
            # A large round's cost is its starts, so the fewest starts in all are
            # the fastest: n = 1 at 84 % takes one start, not the two that the
            # mean plus one binomial deviation (the rule until 2026-12-18) rounded
            # to (50,000 Panda targets: 1.29 starts per target against 2.16 and
            # 1.45x faster; 1000 x 100: 12 % faster; the same exact rates).
            counts, total = _round_counts(deficit, rate, active, budget_left, 0.0, torch.round)
            if total == 0:
                break
            small = total <= SMALL_ROUND
            if small:
                counts, total = _round_counts(deficit, rate, active, budget_left, SURE, torch.ceil)
            idx = torch.repeat_interleave(torch.arange(k, device=dev), counts, output_size=total)
            at = torch.nonzero(active).squeeze(1)

            ts = time.perf_counter()
            # A target whose flow starts keep failing lies where the flow sends its latents
            # astray; from then on its starts are uniform within the limits, which fail
            # independently of the flow (UNIFORM_BELOW).
            astray = (exact + 1) / (starts + 2) < UNIFORM_BELOW
            flowing = ~astray[idx]
            n_flow = int(flowing.sum())
            integrator = self.integrator(True, first_round=first)
            if n_flow == total:
                q0 = draw(at, counts[at], total, self.starter, integrator)
            else:
                q0 = torch.empty((total, dof), dtype=torch.float64, device=dev)
                q0[~flowing] = limits[0] + (limits[1] - limits[0]) * torch.rand(
                    total - n_flow, dof, generator=gen, device=dev, dtype=torch.float64)
                if n_flow:
                    at_flow = at[~astray[at]]
                    q0[flowing] = draw(at_flow, counts[at_flow], n_flow, self.starter, integrator)
            timings["sample"] += time.perf_counter() - ts
            if ref is not None and first:
                # The references join the first round, each as its target's first start.
                q0 = torch.cat([ref, q0])
                idx = torch.cat([torch.arange(k, device=dev), idx])
                order = torch.argsort(idx, stable=True)
                q0, idx = q0[order], idx[order]
                counts = counts + 1
            first = False
            ts = time.perf_counter()
            # A small round's starts never give up: it is sized for a sure finish, and another
            # round would cost more than their remaining iterations.
            res = self.refine(q0, T[idx], tol_pos_mm, tol_rot_deg, max_iters, limits, bounds, give_up=not small,
                              check=check)
            timings["refine"] += time.perf_counter() - ts
            starts += counts
            ok = res.ok
            exact += torch.bincount(idx[ok], minlength=k)
            rate = min(max(float(ok.double().mean()), MIN_RATE), 1.0)
            values = (res.q, res.iters, res.pos_err_mm, res.rot_err_deg, ok, res.clearance_mm)
            # Exact starts fill free slots in draw order, so the kept set is as
            # random, hence as diverse, as the latents; nearest first with a reference.
            t_ok, v_ok = idx[ok], [v[ok] for v in values]
            if ref is not None:
                order = _grouped(t_ok, torch.linalg.norm(v_ok[0] - ref[t_ok], dim=1))
                t_ok, v_ok = t_ok[order], [v[order] for v in v_ok]
            if min_distance > 0:
                _keep_distinct(slots, found, t_ok, v_ok, n, min_distance)
            else:
                found += _fill(slots, found, t_ok, v_ok, deficit)
            score = torch.maximum(res.pos_err_mm / tol_pos_mm, res.rot_err_deg / tol_rot_deg)
            failures.append((idx[~ok], score[~ok], [v[~ok] for v in values]))

        # Targets that used up their budget get their least wrong starts in the free slots.
        if failures and bool((found < n).any()):
            t_f, score = torch.cat([f[0] for f in failures]), torch.cat([f[1] for f in failures])
            v_f = [torch.cat([f[2][i] for f in failures]) for i in range(len(slots))]
            order = _grouped(t_f, score)
            taken = _fill(slots, found, t_f[order], [v[order] for v in v_f], n - found)
            ts = time.perf_counter()
            self._refine_on(T, slots, found, taken, (tol_pos_mm, tol_rot_deg, max_iters), limits, bounds, check)
            timings["refine"] += time.perf_counter() - ts

        if ref is not None:
            # Later rounds and fallbacks filled slots after nearer ones: sort each target's n.
            order = torch.argsort(torch.linalg.norm(slots[0] - ref[:, None], dim=2), dim=1, stable=True)
            slots = tuple(torch.take_along_dim(a, order[..., None] if a.dim() == 3 else order, 1) for a in slots)
            ts = time.perf_counter()
            self._toward(ref, T, slots, limits, bounds, (tol_pos_mm, tol_rot_deg, max_iters), check)
            timings["refine"] += time.perf_counter() - ts
        # The one transfer of per-start data: the solutions themselves.
        joints, iters, pos, rot, ok = (a.cpu().numpy() for a in slots[:5])
        clear = None
        if check is not None:
            # Refinement knows distances within the hinge's reach; the answer reports the exact smallest.
            from .kernels.collision import min_distance

            clear = 1000.0 * min_distance(check[0], joints.reshape(-1, dof)).reshape(k, n)
        timings["total"] = time.perf_counter() - t0
        checked = check is not None
        return Solutions(joints, pos, rot, ok, starts.cpu().numpy(), iters, timings, mode,
                         clear if checked else None, clear > margin_mm if checked else None)

    def track(self, targets, current, max_step: float = TRACK_STEP, tol_pos_mm: float = 0.1,
              tol_rot_deg: float = 0.1, max_iters: int = 30, locked: dict | None = None,
              collision: str | None = None, scene=None, margin_mm: float = 0.0, seed: int | None = None) -> Solutions:
        """One solution per target, from the configuration the robot is in: the call of a control loop.

        Each target is refined from its current configuration, every target in one launch on
        buffers the solver keeps per (k, settings) between calls; a target that does not
        converge there, or only by moving some joint more than ``max_step``, is solved with
        the flow (:meth:`solve` with ``near=current``: its starts near the target, the nearest
        exact one kept). Limits, locked joints and collisions hold as in :meth:`solve`.

        Args:
            targets: (k, 7 * n_ee) or (7 * n_ee,) poses; current: (k, dof) or (dof,) [rad, m].
            max_step: the largest joint change a tracked answer may make [rad, m]; beyond it the
                answer is a jump, and the flow looks for a nearer one.
            tol_pos_mm, tol_rot_deg, max_iters, locked, collision, scene, margin_mm: as for
                :meth:`solve`; seed: the fallback solve's.
        Returns:
            :class:`Solutions` with n = 1; ``starts`` counts the fallback's latents (0 where the
            current configuration sufficed). ``clearance_mm`` is exact within the hinge's reach.
        """
        if not margin_mm >= 0:
            raise TinodeError(f"margin must not be negative, got {margin_mm}")
        t0 = time.perf_counter()
        n_ee, dof = self.robot.n_ee, self.robot.dof
        flat = np.asarray(targets, dtype=np.float64)
        # The common call's checks in a few array operations; anything odd gets as_targets' messages.
        if flat.ndim in (1, 2) and flat.shape[-1] == 7 * n_ee and np.isfinite(flat).all():
            targets = flat.reshape(-1, n_ee, 7)
            norms = np.sqrt((targets[..., 3:] ** 2).sum(-1))
            if not (norms > 1e-9).all():
                targets = as_targets(flat, n_ee)
            elif np.abs(norms - 1).max() > 1e-12:
                targets = targets.copy()
                targets[..., 3:] /= norms[..., None]
        else:
            targets = as_targets(targets, n_ee)
        k = len(targets)
        current = np.asarray(current, dtype=np.float64)
        current = current.reshape(1, dof) if current.shape == (dof,) else current
        if current.shape != (k, dof) or not np.isfinite(current).all():
            raise TinodeError(f"current must be {k} finite configurations of {dof} joints, got shape {np.shape(current)}")
        mode, compiled = self.collision_check(collision, scene)
        check = None if compiled is None else (compiled.cset, margin_mm / 1000.0)
        key = (k, tol_pos_mm, tol_rot_deg, max_iters, tuple(sorted((locked or {}).items())), mode,
               None if check is None else (id(check[0]), check[1]))
        refiner = self._trackers.get(key)
        if refiner is None:
            lower, upper, _ = self.locked_limits(locked or {})
            cset, margin = check if check is not None else (None, 0.0)
            refiner = self._trackers[key] = _refine.Refiner(
                self.robot.chain, k, lower, upper, tol_pos=tol_pos_mm / 1000.0, tol_rot=math.radians(tol_rot_deg),
                max_iters=max_iters, collision=cset, margin=margin)
        res = refiner(current, targets)
        q = res.q.copy()
        pos, rot, clear = 1000.0 * res.pos_err, (180.0 / math.pi) * res.rot_err, 1000.0 * res.clearance
        ok = res.converged & (np.abs(q - current).max(axis=1) <= max_step)
        iters, starts = res.iters.copy(), np.zeros(k, dtype=np.int64)
        if not ok.all():
            rows = np.flatnonzero(~ok)
            far = self.solve(targets[rows], n=1, seed=seed, near=current[rows], tol_pos_mm=tol_pos_mm,
                             tol_rot_deg=tol_rot_deg, max_iters=max_iters, locked=locked, collision=mode,
                             scene=scene, margin_mm=margin_mm)
            took = far.success[:, 0]
            at = rows[took]
            q[at], pos[at], rot[at], iters[at] = far.joints[took, 0], far.pos_err_mm[took, 0], \
                far.rot_err_deg[took, 0], far.iterations[took, 0]
            if far.clearance_mm is not None:
                clear[at] = far.clearance_mm[took, 0]
            ok[at] = True
            starts[rows] = far.starts
        checked = check is not None
        free = clear > margin_mm if checked else None
        return Solutions(q[:, None], pos[:, None], rot[:, None], ok[:, None], starts, iters[:, None].astype(np.int32),
                         {"total": time.perf_counter() - t0}, mode, clear[:, None] if checked else None,
                         free[:, None] if checked else None)

    def refine(self, q0: np.ndarray, targets: np.ndarray, tol_pos_mm: float = 0.1, tol_rot_deg: float = 0.1,
               max_iters: int = 30, limits: tuple | None = None, bounds: np.ndarray | None = None,
               give_up: bool = False, check: tuple | None = None) -> Refined:
        """Starts refined towards their targets, judged by the one success rule (:class:`Refined`).

        Args:
            q0: (N, dof) starts [rad, m]; targets: (N, n_ee, 7) poses. numpy arrays, or
                tensors on the solver's device (the result is then tensors there too).
            tol_pos_mm, tol_rot_deg: the tolerances; max_iters: iterations per start.
            limits: (lower, upper) (dof,) arrays, e.g. from :meth:`locked_limits` (default: the robot's).
            bounds: None or (n_ee, 6) per-axis bounds (:func:`as_bounds`).
            give_up: stop a start still GIVE_UP_MM off after GIVE_UP_AFTER iterations
                (a solve's rounds, which draw fresh starts for it).
            check: None, or (kernels.collision.CollisionSet, margin [m]): the freedom the success
                rule then requires (:meth:`collision_check`). The starts are refined without
                the collision term first, which most free solutions never need; those that come
                out exact but in collision are refined again with it, from there.
        """
        lower, upper = limits if limits is not None else (self.robot.lower, self.robot.upper)
        args = dict(tol_pos=tol_pos_mm / 1000.0, tol_rot=math.radians(tol_rot_deg), max_iters=max_iters,
                    bounds=bounds)
        res = _refine.refine(self.robot.chain, q0, targets, lower, upper, **args,
                             give_up_after=GIVE_UP_AFTER if give_up else 0, give_up_pos=GIVE_UP_MM / 1000.0)
        q, pos_m, rot_r, iters, clear = res.q, res.pos_err, res.rot_err, res.iters, res.clearance
        if check is not None:
            cset, margin = check
            clear = _kc.min_distance(cset, q, exact=False, active=margin + _refine.COLLISION_REACH)
            hit = res.converged & (clear <= margin)
            rows = torch.nonzero(hit).squeeze(1) if is_tensor(hit) else np.flatnonzero(hit)
            if len(rows):
                again = _refine.refine(self.robot.chain, q[rows], targets[rows], lower, upper, **args,
                                       collision=cset, margin=margin)
                q, pos_m, rot_r, clear = q.clone() if is_tensor(q) else q.copy(), pos_m * 1, rot_r * 1, clear * 1
                q[rows], pos_m[rows], rot_r[rows], clear[rows] = again.q, again.pos_err, again.rot_err, again.clearance
                iters = iters + 0
                iters[rows] += again.iters
        pos, rot = 1000.0 * pos_m, (180.0 / math.pi) * rot_r
        ok = self.exact(q, pos, rot, tol_pos_mm, tol_rot_deg)
        if check is not None:
            ok = ok & (clear > check[1])
        return Refined(q, pos, rot, iters, ok, 1000.0 * clear)

    def _refine_on(self, targets, slots, found, taken, tolerances, limits, bounds, check) -> None:
        """Refine on, in place, the least wrong starts just put in free slots (``taken`` per target
        after ``found``) that gave up early, so each has had its ``max_iters`` iterations."""
        joints, iters, pos, rot, ok, clear = slots
        tol_pos_mm, tol_rot_deg, max_iters = tolerances
        slot = torch.arange(joints.shape[1], device=joints.device)
        mask = (slot >= found[:, None]) & (slot < (found + taken)[:, None]) & ~ok & (iters < max_iters)
        t, j = torch.nonzero(mask, as_tuple=True)
        if len(t) == 0:
            return
        left = int((max_iters - iters[t, j]).max())
        res = self.refine(joints[t, j], targets[t], tol_pos_mm, tol_rot_deg, left, limits, bounds, check=check)
        joints[t, j], pos[t, j], rot[t, j], ok[t, j] = res.q, res.pos_err_mm, res.rot_err_deg, res.ok
        clear[t, j] = res.clearance_mm
        iters[t, j] += res.iters

    def _toward(self, ref, targets, slots, limits, bounds, tolerances, check) -> None:
        """Move each target's nearest exact solution (slot 0) closer to its reference, in place.

        A refined start lands near, not at, the point of its self-motion
        manifold nearest the reference. Each round steps along the Jacobian's
        null space towards the reference (first order: the pose stays),
        refines the result back to exact, and keeps it where it is exact and
        nearer (Panda, 1000 targets, references 0.3 rad per joint off a
        solution: mean distance 0.686 -> 0.678 rad in two rounds, about 10 ms).
        """
        joints, iters, pos, rot, ok, clear = slots
        rows = torch.nonzero(ok[:, 0]).squeeze(1)
        if len(rows) == 0:
            return
        q, goal = joints[rows, 0], ref[rows]
        lower, upper = limits
        free = (upper > lower).double()
        for _ in range(NEAR_ROUNDS):
            J = _fk.forward(self.robot.chain, q, with_jacobian=True)[1].reshape(len(q), -1, len(free)) * free
            step = (goal - q) * free
            null = step - (torch.linalg.pinv(J) @ (J @ step[..., None]))[..., 0]
            res = self.refine(torch.clamp(q + null, lower, upper), targets[rows], *tolerances, limits, bounds,
                              check=check)
            better = res.ok & (torch.linalg.norm(res.q - goal, dim=1) < torch.linalg.norm(q - goal, dim=1))
            q = torch.where(better[:, None], res.q, q)
            at = rows[better]
            joints[at, 0], iters[at, 0] = res.q[better], res.iters[better]
            pos[at, 0], rot[at, 0] = res.pos_err_mm[better], res.rot_err_deg[better]
            clear[at, 0] = res.clearance_mm[better]

    def locked_limits(self, locked: dict) -> tuple[np.ndarray, np.ndarray, dict]:
        """:func:`locked_limits` of the solver's robot."""
        return locked_limits(self.robot, locked)

    def references(self, near, k: int) -> np.ndarray:
        """(k, dof) reference configurations from (dof,) or (k, dof) ``near``, clamped to the limits.

        Raises:
            TinodeError: another shape, or a non-finite value.
        """
        ref = np.asarray(near, dtype=np.float64)
        if ref.ndim == 1:
            ref = np.broadcast_to(ref, (k, ref.shape[0]))
        if ref.shape != (k, self.robot.dof):
            raise TinodeError(f"near must have shape ({self.robot.dof},) or ({k}, {self.robot.dof}), "
                              f"got {np.shape(near)}")
        if not np.isfinite(ref).all():
            raise TinodeError(f"near: reference {int(np.argwhere(~np.isfinite(ref))[0, 0])} has a non-finite value")
        return np.clip(ref, self.robot.lower, self.robot.upper)

    def errors(self, joints: np.ndarray, targets: np.ndarray, tol_pos_mm: float, tol_rot_deg: float,
               bounds: np.ndarray | None = None):
        """Errors of joints against targets by FK, worst over end effectors.

        Args:
            joints: (..., dof) configurations.
            targets: (..., n_ee, 7) poses whose leading dimensions broadcast against joints'.
            bounds: None, or (n_ee, 6) per-axis bounds (:func:`as_bounds`): the errors beyond them.
        Returns:
            pos_err_mm, rot_err_deg, success, each shaped like joints' leading dimensions.
        """
        lead = joints.shape[:-1]
        reached = self.robot.fk(joints.reshape(-1, self.robot.dof)).reshape(*lead, self.robot.n_ee, 7)
        pos, rot = pose_errors(targets, reached) if bounds is None else bounded_errors(targets, reached, bounds)
        pos, rot = pos.max(axis=-1), rot.max(axis=-1)
        return pos, rot, self.exact(joints, pos, rot, tol_pos_mm, tol_rot_deg)

    def exact(self, joints, pos_err_mm, rot_err_deg, tol_pos_mm: float, tol_rot_deg: float) -> np.ndarray:
        """The success rule, the one place it is written: both errors within the tolerances and every
        joint within its limits. Shapes: joints (..., dof), errors (...); returns (...) bool."""
        return (pos_err_mm <= tol_pos_mm) & (rot_err_deg <= tol_rot_deg) & self.robot.within_limits(joints)


def _round_counts(deficit, rate, active, budget_left, deviations: float, rounding):
    """Starts per target for a round, (k,) long, and their sum: the starts at which ``deviations``
    binomial deviations of a target's ``deficit`` still finish at ``rate``, within its budget."""
    want = torch.clamp(rounding((deficit + deviations * torch.sqrt(deficit * (1 - rate))) / rate), min=1).long()
    counts = torch.where(active, torch.minimum(want, budget_left), 0)
    return counts, int(counts.sum())


def torch_seed(seed) -> int:
    """A torch generator's seed from what numpy's default_rng accepts (an int, a list of ints, None: fresh)."""
    return int(np.random.SeedSequence(seed).generate_state(1, np.uint64)[0] >> np.uint64(1))


def _fill(slots, found, t, values, room):
    """Write candidates (grouped by target ``t``) into each target's free slots after ``found``, at most ``room[t]``.

    ``slots`` and ``values`` are parallel sequences: (k, n, ...) tensors and their
    candidates' (m, ...) values. Returns how many each of the k targets took.
    """
    rank = _rank_within(t)
    keep = rank < room[t]
    t, slot = t[keep], found[t[keep]] + rank[keep]
    for array, value in zip(slots, values):
        array[t, slot] = value[keep]
    return torch.bincount(t, minlength=len(found))


def _keep_distinct(slots, found, t, values, n: int, min_distance: float) -> None:
    """Fill free slots with candidates in the given order, skipping any closer than ``min_distance`` to a kept one.

    As :func:`_fill`, with joints first in ``slots`` and ``values``; each pass
    takes every target's next candidate at once, so the loop runs as many
    times as the most candidates any one target has.
    """
    joints = slots[0]
    rank = _rank_within(t)
    for r in range(int(rank.max()) + 1 if len(rank) else 0):
        at = torch.nonzero(rank == r).squeeze(1)
        ta, qa = t[at], values[0][at]
        free = found[ta] < n
        dist = torch.linalg.norm(joints[ta] - qa[:, None], dim=2)                       # (m, n)
        dist[torch.arange(n, device=dist.device)[None] >= found[ta][:, None]] = math.inf  # empty slots do not count
        take = free & (dist.min(dim=1).values >= min_distance)
        ta, slot = ta[take], found[ta[take]]
        for array, value in zip(slots, values):
            array[ta, slot] = value[at][take]
        found[ta] += 1


def _rank_within(groups):
    """Position of each element within its run of equal values in a sorted tensor: [0, 0, 1, 2, 2] -> [0, 1, 0, 0, 1]."""
    n = len(groups)
    index = torch.arange(n, device=groups.device)
    if n == 0:
        return index
    new_run = torch.ones(n, dtype=torch.bool, device=groups.device)
    new_run[1:] = groups[1:] != groups[:-1]
    return index - torch.cummax(torch.where(new_run, index, 0), dim=0).values


def _grouped(groups, key):
    """The order that sorts by ``groups``, then by ``key`` within a group (numpy's lexsort((key, groups)))."""
    by_key = torch.argsort(key, stable=True)
    return by_key[torch.argsort(groups[by_key], stable=True)]
