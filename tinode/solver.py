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

import functools
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from .chainflow import ChainSampler
from .collision import CollisionModel, build_collision_model, collision_set
from .config import COLLISION_MODES, DEFAULTS, SolveConfig, configured
from .device import select as select_device
from .errors import TinodeError
from .integration import DEFAULT as DEFAULT_RAW
from .kernels import collision as _kc
from .kernels import fk as _fk
from .kernels import refine as _refine
from .arrays import namespace
from .kernels import runtime
from .kernels.runtime import is_tensor
from .modelfile import measured_start_rate
from .pose import as_targets, bounded_errors, pose_errors
from .scene import Scene, as_scene
from .tracking import Tracker, track_inputs

# The integrator of refinement starts: a start only has to land in the right basin, and
# midpoint-2 keeps most of RK4's diversity at an eighth of RK4-8's network evaluations
# (bench/solve.py; docs/history.md, "Solver constants"). Raw output uses the model's own
# measured integrator (raw_integrator).
START_INTEGRATOR = ("midpoint", 2)
# A distilled flow's first round: its paths cross less, so Euler-2 lands nearly where
# midpoint-2 does at half the evaluations; later rounds use START_INTEGRATOR (bench/solve.py).
DISTILLED_FIRST_ROUND = ("euler", 2)
# Per-start exact rate assumed where none was measured (`tinode eval --save`): low, so an
# unmeasured flow's first round errs towards more starts; and the floor of a round's rate.
DEFAULT_EXACT_RATE = 0.67
MIN_RATE = 0.05
# Null-space rounds that move the nearest solution towards its reference (IKSolver._toward).
NEAR_ROUNDS = 2
# A round of this many starts or fewer costs its fixed part more than its starts, so it is
# sized for a sure finish (SURE deviations above the mean) instead (bench/solve.py, 1 to 100 targets).
SMALL_ROUND = 128
SURE = 2.33
# A round's start still GIVE_UP_MM off after GIVE_UP_AFTER iterations stops: a fresh start
# costs less than its remaining iterations (bench/solve.py; docs/history.md).
GIVE_UP_AFTER = 15
GIVE_UP_MM = 3.0
# A target whose starts refine exactly less often than this ((exact + 1) / (starts + 2)) lies
# where the flow sends latents astray: its later starts are uniform within the limits.
UNIFORM_BELOW = 0.2
# Times a raw sample carried beyond a joint limit is drawn again before it is kept clamped:
# the flow's mass outside the limits is its error (docs/history.md, "Solver constants").
REDRAWS = 4
# The largest joint change a tracked answer may make [rad]: a controller's step at 1 kHz
# is far smaller, so a larger one is a jump to another branch, which the flow replaces.
TRACK_STEP = 0.1


@dataclass
class _Job:
    """One solve's inputs, on the device, from its arguments to its answer."""

    config: SolveConfig
    targets: np.ndarray          # (k, n_ee, 7) poses
    T: torch.Tensor              # the same, on the device
    bounds: np.ndarray | None    # (n_ee, 6) per-axis bounds (as_bounds)
    limits: tuple                # (lower, upper) (dof,) tensors, locked joints held
    hold: dict                   # {joint index: value} of the locked joints
    ref: torch.Tensor | None     # (k, dof) references of ``near``, within the limits
    mode: str                    # the collision check: 'self', 'scene' or 'none'
    check: tuple | None          # (CollisionSet, margin [m]), what refine() takes
    gen: torch.Generator
    timings: dict

    def latents(self, m: int, dof: int) -> torch.Tensor:
        """(m, dof) float32 latents scaled by the latent std, on the device."""
        return torch.randn(m, dof, generator=self.gen, device=self.T.device, dtype=torch.float32) * \
            self.config.latent_std


class _Kept(NamedTuple):
    """Each target's n slots, filled in order: ``slots`` are (k, n, dof) joints and (k, n) iterations,
    errors [mm, deg], success and clearance [mm] as refinement measured them; ``found`` (k,) how many
    of each target's are exact."""

    slots: tuple
    found: torch.Tensor

    @classmethod
    def empty(cls, k: int, n: int, dof: int, device) -> _Kept:
        zeros = functools.partial(torch.zeros, device=device)
        return cls((zeros((k, n, dof), dtype=torch.float64), zeros((k, n), dtype=torch.int32),
                    zeros((k, n), dtype=torch.float64), zeros((k, n), dtype=torch.float64),
                    zeros((k, n), dtype=torch.bool), zeros((k, n), dtype=torch.float64)),
                   zeros(k, dtype=torch.int64))


def model_geometry(model, geometry=None, srdf=None):
    """The collision model a solver checks (None: the robot has no geometry).

    ``geometry``: a CollisionModel, or a URDF path to read one from; None: the one the
    model file stores, else one built from its stored URDF. With ``srdf``, the pairs are
    chosen again with its ``<disable_collisions>`` added.
    """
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
        self._scene_files: dict = {}     # scene file path -> its Scene, read on first use
        self.notes: tuple[str, ...] = ()
        # The held refinements of track() and _quick() (_held), and the last one track() used.
        self._trackers: dict = {}
        self._last_tracker: tuple | None = None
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
        if isinstance(scene, (str, os.PathLike)):
            # A loop that passes the same file each call reads it once (and compiles its set once).
            path = os.fspath(scene)
            scene = self._scene_files.get(path) or self._scene_files.setdefault(path, as_scene(path))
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
        _, compiled = self.collision_check(collision, scene)
        if compiled is None:
            return None
        joints = np.asarray(joints, dtype=np.float64)
        d = _kc.min_distance(compiled.cset, joints.reshape(-1, self.robot.dof))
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

    def solve(self, targets, n: int = 1, config: SolveConfig | None = None, *, refine: bool = True,
              seed: int | None = None, near=None, scene=None, **settings) -> Solutions:
        """Solve IK for every target: n exact solutions each, or n raw ones.

        A small solve on the CPU without controls is one round on numpy arrays and held buffers
        (:meth:`_quick`). Otherwise the stages, each a method: :meth:`_job` (inputs onto the
        device), :meth:`_rounds` (rounds of starts (:meth:`_starts`), refined, the exact ones
        kept (:meth:`_keep`)), :meth:`_fall_back` (targets left short), :meth:`_nearest_first`
        (``near``) and :meth:`_answer`.

        Args:
            targets: (k, 7 * n_ee) or (7 * n_ee,) poses, x, y, z [m], qw, qx, qy, qz per end effector.
            n: solutions per target (>= 1).
            config: a :class:`tinode.config.SolveConfig` (default: its defaults); ``settings``,
                its field names as keywords (``tol_pos_mm=0.5``, ``locked={...}``), override it.
            refine: run the LM refinement; False returns the raw flow output, a sample beyond a
                joint limit drawn again (:data:`REDRAWS`), then clamped to the limits.
            seed: seeds the latents, so a call is repeatable.
            near: (dof,) or (k, dof) reference configurations [rad, m], e.g. where the robot
                is now: each joins its target's first starts (a target it already reaches is
                solved from it), the nearest exact starts are kept, a target's solutions
                come back sorted by joint-space distance to its reference, nearest first,
                and the nearest is moved towards the reference along the null space.
            scene: obstacles in the base frame: a :class:`tinode.scene.Scene`, a scene file's
                path, or its dict (:func:`tinode.scene.as_scene`). With a collision check,
                refinement pushes checked pairs apart (a hinge on their signed distance), and a
                solution succeeds only when every pair is farther apart than the margin: a
                target with no free exact solution within its starts comes back failed.
        Returns:
            :class:`Solutions`.
        """
        t0 = time.perf_counter()
        cfg = configured(config, settings)
        if n < 1:
            raise TinodeError(f"n must be at least 1, got {n}")
        if not refine and (near is not None or cfg.min_distance > 0):
            raise TinodeError("near and min_distance choose among refined solutions; they need refinement")
        quick = self._quick(targets, n, cfg, seed, scene, t0) if refine and near is None else None
        if quick is not None:
            return quick
        return self._solve(targets, n, cfg, refine, seed, near, scene, t0)

    def _solve(self, targets, n: int, cfg: SolveConfig, refine: bool, seed, near, scene, t0: float) -> Solutions:
        """:meth:`solve` by its stages on the device (the round loop)."""
        job = self._job(targets, cfg, seed, near, scene)
        if not refine:
            return self._raw_solutions(job, n, t0)
        kept, starts, failures = self._rounds(job, n)
        self._fall_back(job, kept, failures, n)
        if job.ref is not None:
            kept = self._nearest_first(job, kept)
        return self._answer(job, kept, starts, t0)

    def _quick(self, targets, n: int, cfg: SolveConfig, seed, scene, t0: float) -> Solutions | None:
        """A small solve on the CPU in one round, on numpy arrays and buffers held per shape; None
        where it does not apply, and :meth:`_solve` takes the call.

        The round is the one :meth:`_rounds` would draw first (sized for a sure finish, each
        target's first n exact starts kept in draw order), without its torch bookkeeping: the
        starts are sampled on numpy arrays (:meth:`tinode.chainflow.ChainSampler.sample`) and
        refined by a held :class:`tinode.kernels.refine.Refiner`. The targets it leaves short
        go to :meth:`_solve`, with their starts added. It applies without controls beyond
        tolerances, iterations and bounds (no locked joints, min_distance or collision check),
        where the round is at most SMALL_ROUND starts that the fused kernel samples.
        """
        if cfg.min_distance > 0 or cfg.locked or self.device.torch.type != "cpu" or runtime.PASS_TENSORS_ON_CPU:
            return None
        if self.collision_check(cfg.collision, scene)[1] is not None:
            return None
        targets = as_targets(targets, self.robot.n_ee)
        k, dof = len(targets), self.robot.dof
        full = np.full(k, n)
        budget = self._budget(cfg, n, {}, None)
        counts, total = _round_counts(full, self._first_rate(cfg), np.ones(k, bool), np.full(k, budget), SURE, np.ceil)
        per = int(counts[0])
        # The round must leave the budget a start for a target it leaves short.
        if total > SMALL_ROUND or per >= budget or not self.starter.numpy_ready(total):
            return None
        ts = time.perf_counter()
        z = np.random.default_rng(seed).standard_normal((total, dof), dtype=np.float32) * np.float32(cfg.latent_std)
        method, steps = self.integrator(True, first_round=True)
        q0 = self.starter.sample(targets, z, steps=steps, method=method, repeats=per)
        tr = time.perf_counter()
        q, pos, rot, iters, _, _ = self._held(total, cfg, "none", None, math.inf)(np.repeat(targets, per, axis=0), q0)
        ok = self.exact(q, pos, rot, cfg.tol_pos_mm, cfg.tol_rot_deg)
        found = ok.reshape(k, per).sum(axis=1)
        # Each target's first n exact starts, in draw order (argsort is stable on the failures' True).
        pick = np.argsort(~ok.reshape(k, per), axis=1, kind="stable")[:, :n]

        def kept(a):
            a = a.reshape(k, per, *a.shape[1:])
            return np.take_along_axis(a, pick.reshape(k, n, *([1] * (a.ndim - 2))), axis=1)

        out = Solutions(kept(q), kept(pos), kept(rot), kept(ok), np.full(k, per), kept(iters),
                        {"sample": tr - ts, "refine": time.perf_counter() - tr}, "none")
        short = np.flatnonzero(found < n)
        if len(short):
            # The round loop goes on where this round left: its budget, and its rounds sized by the rate seen here.
            seen = min(max(float(ok.mean()), MIN_RATE), 1.0)
            rest = self._solve(targets[short], n, cfg.replace(max_starts=budget - per, starts_per_solution=1.0 / seen),
                               True, None if seed is None else [seed, 1], None, scene, t0)
            for name in ("joints", "pos_err_mm", "rot_err_deg", "success", "iterations"):
                getattr(out, name)[short] = getattr(rest, name)
            out.starts[short] += rest.starts
            for phase in ("sample", "refine"):
                out.timings[phase] += rest.timings[phase]
        out.timings["total"] = time.perf_counter() - t0
        return out

    def _held(self, k: int, cfg: SolveConfig, mode: str, cset, max_step: float) -> Tracker:
        """The held refinement of k samples under ``cfg`` (tolerances, iterations, bounds, locked
        joints, margin), collision mode and compiled set, and step bound: made on first use."""
        def make():
            lower, upper, _ = self.locked_limits(dict(cfg.locked))
            return Tracker(self.robot.chain, k, cfg, (lower, upper), mode, cset, max_step,
                           as_bounds(cfg.bounds, self.robot.n_ee))
        return runtime.kept(self._trackers, (k, cfg, mode, None if cset is None else id(cset), max_step), make)

    def _job(self, targets, cfg: SolveConfig, seed, near, scene) -> _Job:
        """A solve's inputs checked and moved to the device once: from here to the answer every
        per-start array stays there."""
        mode, compiled = self.collision_check(cfg.collision, scene)
        targets = as_targets(targets, self.robot.n_ee)
        k, dev = len(targets), self.device.torch
        lower, upper, hold = self.locked_limits(dict(cfg.locked))
        ref = None if near is None else torch.as_tensor(np.clip(self.references(near, k), lower, upper), device=dev)
        gen = torch.Generator(device=dev)
        gen.manual_seed(torch_seed(seed))
        return _Job(cfg, targets, torch.as_tensor(targets, device=dev), as_bounds(cfg.bounds, self.robot.n_ee),
                    tuple(torch.as_tensor(v, device=dev) for v in (lower, upper)), hold, ref, mode,
                    None if compiled is None else (compiled.cset, cfg.margin_mm / 1000.0), gen,
                    {"sample": 0.0, "refine": 0.0})

    def _raw_solutions(self, job: _Job, n: int, t0: float) -> Solutions:
        """n raw flow samples per target, judged by the success rule (refine=False)."""
        k, dof, cfg = len(job.targets), self.robot.dof, job.config
        ts = time.perf_counter()
        raw = self.integrator(False)
        q = self.sampler.sample(job.T, job.latents(k * n, dof), steps=raw[1], method=raw[0], repeats=n,
                                held=job.hold)
        q = self.within_limits(q, job.T.repeat_interleave(n, 0), lambda m: job.latents(m, dof), raw,
                               job.hold).cpu().numpy()
        job.timings["sample"] = time.perf_counter() - ts
        joints = q.reshape(k, n, dof)
        pos, rot, ok = self.errors(joints, job.targets[:, None], cfg.tol_pos_mm, cfg.tol_rot_deg, job.bounds)
        clear = free = None
        if job.check is not None:
            clear = 1000.0 * _kc.min_distance(job.check[0], q).reshape(k, n)
            free = clear > cfg.margin_mm
            ok = ok & free
        job.timings["total"] = time.perf_counter() - t0
        return Solutions(joints, pos, rot, ok, np.full(k, n), np.zeros((k, n), np.int32), job.timings,
                         job.mode, clear, free)

    def _rounds(self, job: _Job, n: int):
        """Rounds of fresh starts, refined, until every target has its n exact solutions or has used
        its start budget. Returns (kept, starts per target (k,), failures: (target, score, slot
        values) per round, the starts that did not refine exactly)."""
        k, dof, dev, cfg = len(job.targets), self.robot.dof, self.device.torch, job.config
        kept = _Kept.empty(k, n, dof, dev)
        starts = torch.zeros(k, dtype=torch.int64, device=dev)
        exact = torch.zeros(k, dtype=torch.int64, device=dev)     # exact starts per target, kept or not
        failures = []
        rate = self._first_rate(cfg)
        budget = self._budget(cfg, n, job.hold, job.check)
        first = True
        while True:
            deficit = n - kept.found
            budget_left = budget - starts
            active = (deficit > 0) & (budget_left > 0)
            # The round's size is the one value each round reads back (twice for a small round):
            # the starts that meet each target's deficit on average at the exact rate seen so
            # far, rounded; the targets left short retry in a smaller round.
            counts, total = _round_counts(deficit, rate, active, budget_left, 0.0, torch.round)
            if total == 0:
                break
            small = total <= SMALL_ROUND
            if small:
                counts, total = _round_counts(deficit, rate, active, budget_left, SURE, torch.ceil)
            astray = (exact + 1) / (starts + 2) < UNIFORM_BELOW
            q0, idx, counts = self._starts(job, counts, total, astray, first)
            first = False
            ts = time.perf_counter()
            # A small round's starts never give up: it is sized for a sure finish, and another
            # round would cost more than their remaining iterations.
            res = self.refine(q0, job.T[idx], cfg, job.limits, job.bounds, give_up=not small, check=job.check)
            job.timings["refine"] += time.perf_counter() - ts
            starts += counts
            ok = res.ok
            exact += torch.bincount(idx[ok], minlength=k)
            rate = min(max(float(ok.double().mean()), MIN_RATE), 1.0)
            values = (res.q, res.iters, res.pos_err_mm, res.rot_err_deg, ok, res.clearance_mm)
            self._keep(job, kept, idx[ok], [v[ok] for v in values], deficit, n)
            score = torch.maximum(res.pos_err_mm / cfg.tol_pos_mm, res.rot_err_deg / cfg.tol_rot_deg)
            failures.append((idx[~ok], score[~ok], [v[~ok] for v in values]))
        return kept, starts, failures

    def _first_rate(self, cfg: SolveConfig) -> float:
        """The exact rate a solve's first round is sized by: 1 / ``starts_per_solution``, else
        :meth:`start_rate`, within [MIN_RATE, 1]."""
        return min(max(1.0 / cfg.starts_per_solution if cfg.starts_per_solution else self.start_rate(), MIN_RATE), 1.0)

    @staticmethod
    def _budget(cfg: SolveConfig, n: int, hold: dict, check) -> int:
        """Starts per target over all rounds: ``max_starts``, else max(32, 4 n) scaled up for the
        controls the flow's starts do not know (see :class:`tinode.config.SolveConfig`)."""
        if cfg.max_starts is not None:
            return cfg.max_starts
        scale = (2 if cfg.min_distance > 0 else 1) * (3 if hold else 1) * (3 if check is not None else 1)
        return max(32, 4 * n) * scale

    def _starts(self, job: _Job, counts, total: int, astray, first: bool):
        """A round's starts: (q0 (m, dof), their targets idx (m,), counts (k,)), target-major.

        ``counts[i]`` starts for target i from the flow that draws starts, or uniform within the
        limits for a target ``astray`` (its flow starts keep failing: :data:`UNIFORM_BELOW`). In
        the first round each reference (``near``) joins its target's starts, first.
        """
        k, dof, dev = len(job.targets), self.robot.dof, self.device.torch
        idx = torch.repeat_interleave(torch.arange(k, device=dev), counts, output_size=total)
        at = torch.nonzero(counts).squeeze(1)
        ts = time.perf_counter()
        flowing = ~astray[idx]
        n_flow = int(flowing.sum())
        method, steps = self.integrator(True, first_round=first)

        def draw(rows, m):
            z = job.latents(m, dof)
            if z.device.type == "cpu" and self.starter.numpy_ready(m):
                # A small batch samples on numpy views of the same memory: its operations cost less.
                return torch.from_numpy(self.starter.sample(job.T[rows].numpy(), z.numpy(), steps=steps,
                                                            method=method, repeats=counts[rows].numpy(),
                                                            held=job.hold))
            return self.starter.sample(job.T[rows], z, steps=steps, method=method, repeats=counts[rows],
                                       held=job.hold)

        if n_flow == total:
            q0 = draw(at, total)
        else:
            lower, upper = job.limits
            q0 = torch.empty((total, dof), dtype=torch.float64, device=dev)
            q0[~flowing] = lower + (upper - lower) * torch.rand(total - n_flow, dof, generator=job.gen, device=dev,
                                                                dtype=torch.float64)
            if n_flow:
                q0[flowing] = draw(at[~astray[at]], n_flow)
        job.timings["sample"] += time.perf_counter() - ts
        if job.ref is not None and first:
            q0 = torch.cat([job.ref, q0])
            idx = torch.cat([torch.arange(k, device=dev), idx])
            order = torch.argsort(idx, stable=True)
            q0, idx, counts = q0[order], idx[order], counts + 1
        return q0, idx, counts

    def _keep(self, job: _Job, kept: _Kept, t_ok, v_ok, deficit, n: int) -> None:
        """Exact starts (their targets ``t_ok``, grouped, and slot values ``v_ok``) into free slots, in
        place: in draw order, so the kept set is as random, hence as diverse, as the latents; nearest
        first with a reference; skipping near-duplicates with ``min_distance``."""
        if job.ref is not None:
            order = _grouped(t_ok, torch.linalg.norm(v_ok[0] - job.ref[t_ok], dim=1))
            t_ok, v_ok = t_ok[order], [v[order] for v in v_ok]
        if job.config.min_distance > 0:
            _keep_distinct(kept.slots, kept.found, t_ok, v_ok, n, job.config.min_distance)
        else:
            kept.found.add_(_fill(kept.slots, kept.found, t_ok, v_ok, deficit))

    def _fall_back(self, job: _Job, kept: _Kept, failures: list, n: int) -> None:
        """Targets that used up their budget get their least wrong starts in the free slots, in place,
        refined on to ``max_iters`` where they gave up early."""
        if not failures or not bool((kept.found < n).any()):
            return
        t_f, score = torch.cat([f[0] for f in failures]), torch.cat([f[1] for f in failures])
        v_f = [torch.cat([f[2][i] for f in failures]) for i in range(len(kept.slots))]
        order = _grouped(t_f, score)
        taken = _fill(kept.slots, kept.found, t_f[order], [v[order] for v in v_f], n - kept.found)
        ts = time.perf_counter()
        joints, iters, pos, rot, ok, clear = kept.slots
        cfg = job.config
        slot = torch.arange(joints.shape[1], device=joints.device)
        mask = ((slot >= kept.found[:, None]) & (slot < (kept.found + taken)[:, None]) & ~ok
                & (iters < cfg.max_iters))
        t, j = torch.nonzero(mask, as_tuple=True)
        if len(t):
            left = int((cfg.max_iters - iters[t, j]).max())
            res = self.refine(joints[t, j], job.T[t], cfg.replace(max_iters=left), job.limits, job.bounds,
                              check=job.check)
            joints[t, j], pos[t, j], rot[t, j], ok[t, j] = res.q, res.pos_err_mm, res.rot_err_deg, res.ok
            clear[t, j] = res.clearance_mm
            iters[t, j] += res.iters
        job.timings["refine"] += time.perf_counter() - ts

    def _nearest_first(self, job: _Job, kept: _Kept) -> _Kept:
        """Each target's solutions sorted by distance to its reference (later rounds and fallbacks
        filled slots after nearer ones), the nearest moved closer to it (:meth:`_toward`)."""
        order = torch.argsort(torch.linalg.norm(kept.slots[0] - job.ref[:, None], dim=2), dim=1, stable=True)
        slots = tuple(torch.take_along_dim(a, order[..., None] if a.dim() == 3 else order, 1) for a in kept.slots)
        ts = time.perf_counter()
        self._toward(job, slots)
        job.timings["refine"] += time.perf_counter() - ts
        return _Kept(slots, kept.found)

    def _toward(self, job: _Job, slots) -> None:
        """Move each target's nearest exact solution (slot 0) closer to its reference, in place.

        A refined start lands near, not at, the point of its self-motion manifold nearest the
        reference. Each of :data:`NEAR_ROUNDS` rounds steps along the Jacobian's null space
        towards the reference (first order: the pose stays), refines the result back to exact,
        and keeps it where it is exact and nearer.
        """
        joints, iters, pos, rot, ok, clear = slots
        rows = torch.nonzero(ok[:, 0]).squeeze(1)
        if len(rows) == 0:
            return
        q, goal = joints[rows, 0], job.ref[rows]
        lower, upper = job.limits
        free = (upper > lower).double()
        for _ in range(NEAR_ROUNDS):
            J = _fk.forward(self.robot.chain, q, with_jacobian=True)[1].reshape(len(q), -1, len(free)) * free
            step = (goal - q) * free
            null = step - (torch.linalg.pinv(J) @ (J @ step[..., None]))[..., 0]
            res = self.refine(torch.clamp(q + null, lower, upper), job.T[rows], job.config, job.limits, job.bounds,
                              check=job.check)
            better = res.ok & (torch.linalg.norm(res.q - goal, dim=1) < torch.linalg.norm(q - goal, dim=1))
            q = torch.where(better[:, None], res.q, q)
            at = rows[better]
            joints[at, 0], iters[at, 0] = res.q[better], res.iters[better]
            pos[at, 0], rot[at, 0] = res.pos_err_mm[better], res.rot_err_deg[better]
            clear[at, 0] = res.clearance_mm[better]

    def _answer(self, job: _Job, kept: _Kept, starts, t0: float) -> Solutions:
        """The one transfer of per-start data, the solutions themselves, with the exact smallest
        distance of each where collisions are checked (refinement knows it only within the hinge's
        reach)."""
        k, n, dof = kept.slots[0].shape
        joints, iters, pos, rot, ok = (a.cpu().numpy() for a in kept.slots[:5])
        clear = free = None
        if job.check is not None:
            clear = 1000.0 * _kc.min_distance(job.check[0], joints.reshape(-1, dof)).reshape(k, n)
            free = clear > job.config.margin_mm
        job.timings["total"] = time.perf_counter() - t0
        return Solutions(joints, pos, rot, ok, starts.cpu().numpy(), iters, job.timings, job.mode, clear, free)

    def track(self, targets, current, config: SolveConfig | None = None, *, max_step: float = TRACK_STEP,
              scene=None, seed: int | None = None, **settings) -> Solutions:
        """One solution per target, from the configuration the robot is in: the call of a control loop.

        Each target is refined from its current configuration, every target in one launch on
        buffers the solver keeps per (k, config) between calls; a target that does not
        converge there, or only by moving some joint more than ``max_step``, is solved with
        the flow (:meth:`solve` with ``near=current``: its starts near the target, the nearest
        exact one kept). Limits, locked joints and collisions hold as in :meth:`solve`.

        Args:
            targets: (k, 7 * n_ee) or (7 * n_ee,) poses; current: (k, dof) or (dof,) [rad, m].
            config, settings, scene: as for :meth:`solve` (its tolerances, iterations, bounds,
                locked joints and collision check; starts and distinctness are the fallback's). Pass
                the same config object and scene every call: the held refinement is then found
                without looking at them.
            max_step: the largest joint change a tracked answer may make [rad, m]; beyond it the
                answer is a jump, and the flow looks for a nearer one.
            seed: the fallback solve's.
        Returns:
            :class:`Solutions` with n = 1; ``starts`` counts the fallback's latents (0 where the
            current configuration sufficed). ``clearance_mm`` is exact within the hinge's reach
            (``margin_mm`` + kernels.refine.COLLISION_REACH), inf beyond it.
        """
        t0 = time.perf_counter()
        cfg = configured(config, settings)
        inputs = track_inputs(self.robot, targets, current)
        targets, current = inputs or track_inputs(self.robot, targets, current, checked=True)
        k = len(targets)
        last = self._last_tracker
        # A control loop passes the same config and scene every tick: the held refinement is found
        # by identity, without hashing the config.
        if last is not None and last[0] == k and last[1] is cfg and last[2] is scene and last[3] == max_step:
            tracker = last[4]
        else:
            mode, compiled = self.collision_check(cfg.collision, scene)
            tracker = self._held(k, cfg, mode, None if compiled is None else compiled.cset, max_step)
            self._last_tracker = (k, cfg, scene, max_step, tracker)
        q, pos, rot, iters, clear, ok = tracker(targets, current)
        starts = np.zeros(k, dtype=np.int64)
        if not ok.all():
            if inputs is not None:
                # The fallback's solve wants unit quaternions and says what is wrong with a target.
                targets, current = track_inputs(self.robot, targets, current, checked=True)
            rows = np.flatnonzero(~ok)
            far = self.solve(targets[rows], n=1, config=cfg.replace(collision=tracker.mode), seed=seed,
                             near=current[rows], scene=scene)
            took = far.success[:, 0]
            at = rows[took]
            q[at], pos[at], rot[at], iters[at] = far.joints[took, 0], far.pos_err_mm[took, 0], \
                far.rot_err_deg[took, 0], far.iterations[took, 0]
            if far.clearance_mm is not None:
                clear[at] = far.clearance_mm[took, 0]
            ok[at] = True
            starts[rows] = far.starts
        checked = clear is not None
        return Solutions(q[:, None], pos[:, None], rot[:, None], ok[:, None], starts, iters[:, None],
                         {"total": time.perf_counter() - t0}, tracker.mode, clear[:, None] if checked else None,
                         (clear > tracker.margin_mm)[:, None] if checked else None)

    def refine(self, q0, targets, config: SolveConfig = DEFAULTS, limits: tuple | None = None,
               bounds: np.ndarray | None = None, give_up: bool = False, check: tuple | None = None) -> Refined:
        """Starts refined towards their targets, judged by the one success rule (:class:`Refined`).

        Args:
            q0: (N, dof) starts [rad, m]; targets: (N, n_ee, 7) poses. numpy arrays, or
                tensors on the solver's device (the result is then tensors there too).
            config: its tolerances and ``max_iters`` (iterations per start) are used.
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
        args = dict(tol_pos=config.tol_pos_mm / 1000.0, tol_rot=math.radians(config.tol_rot_deg),
                    max_iters=config.max_iters, bounds=bounds)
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
        ok = self.exact(q, pos, rot, config.tol_pos_mm, config.tol_rot_deg)
        if check is not None:
            ok = ok & (clear > check[1])
        return Refined(q, pos, rot, iters, ok, 1000.0 * clear)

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
    """Starts per target for a round, (k,) int64, and their sum: the starts at which ``deviations``
    binomial deviations of a target's ``deficit`` still finish at ``rate``, within its budget.
    Tensors, or numpy arrays (``rounding`` is np.ceil or torch.ceil, ...)."""
    xp = namespace(deficit)
    want = rounding((deficit + deviations * xp.sqrt(deficit * (1 - rate))) / rate).clip(min=1)
    want = want.long() if is_tensor(want) else want.astype(np.int64)
    counts = xp.where(active, xp.minimum(want, budget_left), 0)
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
