"""Cartesian paths to joint trajectories, NODE IK's way.

K candidate latents, each shared by every waypoint of its candidate path, go
through the flow in one batch; because the flow is smooth in its condition, a
fixed latent traces a smooth joint path along a smooth Cartesian one. Each
waypoint is then refined from its raw solution. A candidate is rejected when
any waypoint misses the tolerances, or when any joint moves more than
``max_step`` between consecutive waypoints (the closing segment included on
closed paths). Among the accepted candidates the one with the least total
joint motion (sum over segments of the Euclidean joint-space step) is chosen,
or, with ``choose="error"``, the one with the least mean error (what NODE IK
reports for raw paths).

Joints the flow folds to one turn (:mod:`tinode.folding`) are unwrapped
along each raw trajectory before refinement and judgement, so a joint that
crosses its window's edge continues past it, within its limits, instead of
jumping back by a full turn.

A path from a given configuration (``start``, ``tinode path --start``) must
begin within ``max_step`` of it. Its candidates are the latent the flow's
inverse gives the start at the first waypoint and latents around it, each raw
candidate moved by a constant to begin at the start (a coarse integrator does
not carry a latent back to where it came from); if the first round still finds
nothing, the path is followed from the start waypoint by waypoint
(:func:`_follow`). A refined path whose first round finds nothing is followed
by continuation without a start too, from the round's exact first waypoints
farthest from the joint limits (:func:`_roomiest_first`, up to
:data:`FOLLOW_ANCHORS`); and every path's later rounds integrate with RK4-8,
then RK4-16 (:data:`LATER_INTEGRATORS`), unless the solver was given an
integrator. docs/history.md ("Paths from a start configuration") has the measurements that
chose each part.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .config import SolveConfig, configured
from .errors import TinodeError
from .folding import unwrap
from .integration import name as integrator_name
from .kernels.collision import min_distance
from .pathspec import PathSpec, load_spec
from .solver import as_bounds

CHOICES = ("motion", "error")
# Spread of the candidate latents around the start's latent in the first round (doubled each round).
START_SPREAD = 0.05
# The rounds after the first integrate their candidates with these, in turn (the last one for
# the rounds beyond): the first round uses the job's own (midpoint-2 when refining).
LATER_INTEGRATORS = (("rk4", 8), ("rk4", 16))
# Without a start, continuations from at most this many of the first round's exact first waypoints.
FOLLOW_ANCHORS = 4


def segments(traj: np.ndarray, closed: bool) -> np.ndarray:
    """Joint changes between consecutive waypoints.

    Args:
        traj: (..., N, dof) trajectories.
        closed: include the segment from waypoint N-1 back to 0.
    Returns:
        (..., N-1, dof), or (..., N, dof) when closed.
    """
    traj = np.asarray(traj)
    if closed:
        traj = np.concatenate([traj, traj[..., :1, :]], axis=-2)
    return np.diff(traj, axis=-2)


def largest_step(traj: np.ndarray, closed: bool) -> np.ndarray:
    """(...,) the largest single-joint change between consecutive waypoints [rad or m]."""
    return np.abs(segments(traj, closed)).max(axis=(-2, -1))


def is_continuous(traj: np.ndarray, max_step: float, closed: bool) -> np.ndarray:
    """(...,) True where no joint moves more than ``max_step`` between consecutive waypoints."""
    return largest_step(traj, closed) <= max_step


def joint_motion(traj: np.ndarray, closed: bool) -> np.ndarray:
    """(...,) total joint motion: the sum over segments of the Euclidean joint-space step."""
    return np.linalg.norm(segments(traj, closed), axis=-1).sum(axis=-1)


@dataclass
class PathResult:
    """The outcome of :func:`plan_path`.

    Attributes:
        joints: (N, dof) the chosen trajectory, or None when no candidate passed.
        pos_err_mm, rot_err_deg: (N,) its errors per waypoint (worst over end effectors).
        accepted: (A, N, dof) every accepted trajectory, the chosen one first.
        accepted_errors: (A, N) position and (A, N) rotation errors of those, as a pair.
        candidates: candidate trajectories tried, all rounds and continuations together.
        rejected_error: candidates with a waypoint missing the tolerances.
        rejected_step: candidates with a step over ``max_step``.
        rejected_both: candidates counted in both of the above.
        raw_continuous: candidates whose raw (unrefined) trajectory is continuous.
        largest_step: of the chosen trajectory [rad or m] (NaN when none).
        timings: seconds: 'sample', 'refine', 'total'.
        tries: one dict per round, in order: 'source' (the integrator as 'midpoint-2',
            'rk4-8', ..., or 'continuation'), 'candidates', 'accepted', and with ``start``
            'start_miss': how far the flow carried the start's own latent from the start
            at the first waypoint, before the shift (the largest joint difference [rad, m];
            NaN for the continuation and for rounds that reuse an earlier round's latent).
        chosen_from: the 'source' of the chosen trajectory ('' when none passed).
    """

    joints: np.ndarray | None
    pos_err_mm: np.ndarray | None
    rot_err_deg: np.ndarray | None
    accepted: np.ndarray
    accepted_errors: tuple
    candidates: int
    rejected_error: int
    rejected_step: int
    rejected_both: int
    raw_continuous: int
    largest_step: float
    timings: dict = field(default_factory=dict)
    tries: list = field(default_factory=list)
    chosen_from: str = ""


def plan_path(solver, spec: PathSpec, config: SolveConfig | None = None, *, candidates: int = 8,
              max_step: float = 0.1, refine: bool = True, seed: int | None = None, rounds: int = 4,
              choose: str = "motion", start=None, scene=None, **settings) -> PathResult:
    """Joint trajectories through every waypoint of ``spec``.

    Args:
        solver: an :class:`tinode.solver.IKSolver`.
        spec: a :class:`tinode.pathspec.PathSpec` (waypoint targets (N, n_ee, 7) and whether the path
            is closed), or the path of a circle/line spec file, read for the solver's end effectors.
        candidates: K latents per round, one candidate trajectory each.
        max_step: the continuity limit per joint between waypoints [rad, m].
        config, settings: a :class:`tinode.config.SolveConfig` and overrides of its fields, as for
            :meth:`tinode.solver.IKSolver.solve`: the tolerances every waypoint must meet, the
            iterations per waypoint, the latent std, the locked joints (held at every waypoint),
            the bounds (a partial pose at every waypoint) and the collision check with its
            margin (what every waypoint must be free of). Its starts and distinctness do not apply.
        refine: refine each waypoint from its raw solution (else keep the raw output).
        seed: seeds the latents.
        rounds: while no candidate has passed, draw K fresh latents, this many times at most;
            the rounds after the first integrate with :data:`LATER_INTEGRATORS` (unless the
            solver was given an integrator).
        choose: which accepted trajectory comes first: 'motion' (least total joint
            motion) or 'error' (least mean over waypoints of position error [mm] plus
            rotation error [deg]); with ``start``, the one whose first waypoint is nearest
            it, ties broken by this.
        start: (dof,) where the robot is [rad, m]: a candidate is accepted only if no
            joint moves more than ``max_step`` from it to the first waypoint. The
            candidates are then the latent the flow's inverse gives ``start`` at the
            first waypoint and latents around it (wider each round), each raw trajectory
            moved by a constant so that it begins at ``start`` (coarse integrators do not
            carry the latent back to the start: midpoint-2 misses it by 0.3 rad at the
            median on the Panda circle, 3.8 rad on TOCABI's), then refined. If none of the
            first round passes, the path is followed from ``start`` itself, each waypoint
            refined from the one before and pulled back towards ``start`` along the
            Jacobian's null space (so a closed path closes). Of the accepted, the one
            whose first waypoint is nearest ``start`` comes first, ties broken by ``choose``. The module's docstring has the figures.
        scene: obstacles, as for :meth:`tinode.solver.IKSolver.solve`.
    """
    if choose not in CHOICES:
        raise TinodeError(f"choose must be one of {', '.join(CHOICES)}, got {choose!r}")
    if candidates < 1 or rounds < 1:
        raise TinodeError(f"candidates and rounds must be at least 1, got {candidates} and {rounds}")
    if not max_step > 0:
        raise TinodeError(f"max step must be positive, got {max_step}")
    t0 = time.perf_counter()
    robot = solver.robot
    if not isinstance(spec, PathSpec):
        spec = load_spec(spec, robot.ee_links)
    if spec.targets.shape[1] != robot.n_ee:
        raise TinodeError(f"the path has {spec.targets.shape[1]} end effector(s), the model {robot.n_ee}")
    cfg = configured(config, settings)
    rng = np.random.default_rng(seed)
    check = solver.check_for(cfg.collision, scene, cfg.margin_mm)
    limits = solver.locked_limits(dict(cfg.locked))
    bounds = as_bounds(cfg.bounds, robot.n_ee)
    if start is not None:
        start = np.asarray(start, dtype=np.float64)
        if start.shape != (robot.dof,) or not np.isfinite(start).all():
            raise TinodeError(f"start must be {robot.dof} finite joint values, got shape {start.shape}")
        if not robot.within_limits(start):
            raise TinodeError("start lies outside the joint limits")
    timings = {"sample": 0.0, "refine": 0.0}
    own = solver.integrator(refine)
    if solver.method or solver.steps:
        ladder = [own]
    else:
        ladder = [own, *[i for i in LATER_INTEGRATORS if i != own]]
    parts, tries, z_start = [], [], None
    for r in range(rounds):
        integrator = ladder[min(r, len(ladder) - 1)]
        fresh = r == 0 or integrator != ladder[min(r - 1, len(ladder) - 1)]
        z = rng.standard_normal((candidates, robot.dof), dtype=np.float32)
        if start is None:
            z *= np.float32(cfg.latent_std)
        else:
            # Random latents almost never start next to a given configuration; latents around
            # the start's own do (the flow is smooth), wider each round, the start's own first
            # whenever the integrator changes.
            if fresh:
                ts = time.perf_counter()
                z_start = solver.sampler.latents(start[None], spec.targets[:1], integrator[1], integrator[0])
                timings["sample"] += time.perf_counter() - ts
            z = z_start + np.float32(START_SPREAD * 2 ** r) * z
            if fresh:
                z[0] = z_start[0]
        parts.append(_candidates(solver, spec, z, integrator, max_step, refine, cfg, timings, limits, start,
                                 bounds, check))
        passed = _tried(tries, integrator_name(integrator), parts[-1], start, fresh)
        if not passed and r == 0 and refine:
            anchors = [start] if start is not None else _roomiest_first(parts[0], limits, FOLLOW_ANCHORS)
            for anchor in anchors:
                parts.append(_follow(solver, spec, anchor, start, max_step, cfg, timings, limits, bounds, check))
                passed = _tried(tries, "continuation", parts[-1], start)
                if passed:
                    break
        if passed:
            break
    traj, pos, rot, exact, smooth, raw_smooth = (np.concatenate([p[k] for p in parts]) for k in
                                                 ("traj", "pos", "rot", "exact", "smooth", "raw_smooth"))
    source = [t["source"] for t in tries for _ in range(t["candidates"])]
    accepted = np.flatnonzero(exact & smooth)
    if choose == "motion":
        score = joint_motion(traj[accepted], spec.closed)
    else:
        score = (pos[accepted] + rot[accepted]).mean(axis=1)
    if start is not None:  # nearest first waypoint first (shifted candidates tie at the start itself)
        order = np.lexsort((score, np.linalg.norm(traj[accepted, 0] - start, axis=1)))
    else:
        order = np.argsort(score, kind="stable")
    accepted = accepted[order]
    timings["total"] = time.perf_counter() - t0
    best = accepted[0] if len(accepted) else None
    return PathResult(
        joints=None if best is None else traj[best],
        pos_err_mm=None if best is None else pos[best],
        rot_err_deg=None if best is None else rot[best],
        accepted=traj[accepted], accepted_errors=(pos[accepted], rot[accepted]),
        candidates=len(traj), rejected_error=int((~exact).sum()), rejected_step=int((~smooth).sum()),
        rejected_both=int((~exact & ~smooth).sum()), raw_continuous=int(raw_smooth.sum()),
        largest_step=float("nan") if best is None else float(largest_step(traj[best], spec.closed)),
        timings=timings, tries=tries, chosen_from="" if best is None else source[best])


def _tried(tries: list, source: str, part: dict, start, fresh: bool = False) -> bool:
    """Record a round or a continuation in ``tries`` (see :class:`PathResult`); True when one of it passed."""
    accepted = int((part["exact"] & part["smooth"]).sum())
    tries.append({"source": source, "candidates": len(part["traj"]), "accepted": accepted,
                  **({} if start is None else {"start_miss": part["start_miss"] if fresh else float("nan")})})
    return accepted > 0


def _candidates(solver, spec, z, integrator, max_step, refine, cfg, timings, limits, start, bounds,
                check=None) -> dict:
    """One round: K latents (K, dof) through every waypoint, refined and judged. Adds to ``timings``.

    With a start, each raw trajectory is first moved by a constant (the same at every
    waypoint, so its steps and closing segment are unchanged) to begin at the start,
    within the limits, when refining: the refinement then leaves the first waypoint
    where the robot is whenever the start reaches it.
    """
    robot = solver.robot
    k, (n_way, dof) = len(z), (spec.waypoints, robot.dof)
    # Waypoint-major rows (w*K + c), so each waypoint's conditioning is computed
    # once for its K candidates; trajectories are then read candidate-major.
    ts = time.perf_counter()
    lower, upper, hold = limits
    raw = solver.flow(spec.targets, np.tile(z, (n_way, 1)), integrator, repeats=k, held=hold)
    timings["sample"] += time.perf_counter() - ts
    raw = raw.reshape(n_way, k, dof).transpose(1, 0, 2)
    if start is not None:  # folded joints take the turn nearest the start at the first waypoint
        raw = np.concatenate([np.broadcast_to(start, (k, 1, dof)), raw], axis=1)
    raw = unwrap(raw, robot.lower, robot.upper, solver.model.space.folded)
    miss = float("nan")
    if start is not None:
        raw = raw[:, 1:]
        miss = float(np.abs(raw[0, 0] - start).max())
        if refine:
            raw = np.clip(raw + (start - raw[:, :1]), lower, upper)
    raw = raw.reshape(-1, dof)
    if refine:
        ts = time.perf_counter()
        res = solver.refine(raw, np.tile(spec.targets, (k, 1, 1)), cfg, (lower, upper), bounds, check=check)
        timings["refine"] += time.perf_counter() - ts
        traj = res.q.reshape(k, n_way, dof)
        pos, rot, ok = (a.reshape(k, n_way) for a in (res.pos_err_mm, res.rot_err_deg, res.ok))
    else:
        traj = raw.reshape(k, n_way, dof)
        pos, rot, ok = solver.errors(traj, spec.targets, cfg.tol_pos_mm, cfg.tol_rot_deg, bounds)
        if check is not None:
            ok = ok & (min_distance(check[0], raw).reshape(k, n_way) > check[1])
    exact, smooth = ok.all(axis=1), is_continuous(traj, max_step, spec.closed)
    if start is not None:
        smooth &= np.abs(traj[:, 0] - start).max(axis=1) <= max_step
    return {"traj": traj, "pos": pos, "rot": rot, "ok": ok, "exact": exact, "smooth": smooth,
            "raw_smooth": is_continuous(raw.reshape(k, n_way, dof), max_step, spec.closed), "start_miss": miss}


def _follow(solver, spec, anchor, start, max_step, cfg, timings, limits, bounds, check=None) -> dict:
    """One candidate by continuation from ``anchor``: waypoint by waypoint, in the format of :func:`_candidates`.

    The first waypoint is refined from ``anchor``, each later one from the previous
    one's solution; each is then moved along the Jacobian's null space towards
    ``anchor``, by at most half of ``max_step`` per joint, and refined again; the
    move is kept when it stays exact, comes nearer and stays within ``max_step`` of
    the waypoint before. Without that pull a redundant robot drifts along its
    self-motion and a closed path does not close (docs/history.md); with it the solution
    follows the one nearest the anchor locally, which comes back round. The walk
    stops at the first waypoint that does not refine to the tolerances (the rest
    repeat it, marked not exact).

    Args:
        anchor: (dof,) where to begin and what to stay near [rad, m]: the start, or a
            first-waypoint solution away from the joint limits (:func:`_roomiest_first`).
        start: (dof,) or None: the first waypoint must then be within ``max_step`` of it.
    """
    robot = solver.robot
    n_way, dof = spec.waypoints, robot.dof
    lower, upper, _ = limits
    free = (upper > lower).astype(np.float64)
    traj = np.repeat(anchor[None], n_way, axis=0)
    pos, rot = np.full(n_way, np.inf), np.full(n_way, np.inf)
    ok = np.zeros(n_way, dtype=bool)
    ts = time.perf_counter()
    q = np.clip(anchor, lower, upper)
    for w in range(n_way):
        target, prev = spec.targets[w:w + 1], q
        res = solver.refine(q[None], target, cfg, (lower, upper), bounds, check=check)
        if not res.ok[0]:
            traj[w:], pos[w], rot[w] = res.q[0], res.pos_err_mm[0], res.rot_err_deg[0]
            break
        q, pos[w], rot[w] = res.q[0], res.pos_err_mm[0], res.rot_err_deg[0]
        J = robot.jacobian(q[None]).reshape(-1, dof) * free
        step = (anchor - q) * free
        null = step - np.linalg.pinv(J) @ (J @ step)
        largest = np.abs(null).max()
        if largest > 1e-9:
            null *= min(1.0, 0.5 * max_step / largest)
            res = solver.refine(np.clip(q + null, lower, upper)[None], target, cfg, (lower, upper), bounds,
                                check=check)
            if (res.ok[0] and np.linalg.norm(res.q[0] - anchor) < np.linalg.norm(q - anchor)
                    and (w == 0 or np.abs(res.q[0] - prev).max() <= max_step)):
                q, pos[w], rot[w] = res.q[0], res.pos_err_mm[0], res.rot_err_deg[0]
        traj[w], ok[w] = q, True
    timings["refine"] += time.perf_counter() - ts
    traj = traj[None]
    exact = ok.all(keepdims=True)
    smooth = is_continuous(traj, max_step, spec.closed)
    if start is not None:
        smooth &= np.abs(traj[:, 0] - start).max(axis=1) <= max_step
    return {"traj": traj, "pos": pos[None], "rot": rot[None], "exact": exact, "smooth": smooth,
            "raw_smooth": np.zeros(1, dtype=bool), "start_miss": float("nan")}


def _roomiest_first(part: dict, limits, k: int) -> np.ndarray:
    """(<= k, dof) a round's exact first waypoints farthest from the joint limits, farthest first.

    A joint's margin is its distance to the nearer limit over its range (locked joints
    left out); a configuration's is its smallest. Near a limit the continuation cannot
    follow where the path would take a joint past it (docs/history.md, "Paths from a start
    configuration").
    """
    lower, upper, _ = limits
    free = upper > lower
    q = part["traj"][part["ok"][:, 0], 0]
    margin = (np.minimum(q - lower, upper - q)[:, free] / (upper - lower)[free]).min(axis=1, initial=np.inf)
    return q[np.argsort(-margin, kind="stable")[:k]]
