"""What a solve accepts and how hard it searches: :class:`SolveConfig`, its defaults written once.

    config = SolveConfig(tol_pos_mm=0.5, locked={"panda_joint1": 0.0})
    solver.solve(targets, n=4, config=config)
    solver.solve(targets, n=4, tol_pos_mm=0.5)      # the same: settings override the config
"""

from __future__ import annotations

import dataclasses
import math
import operator
from dataclasses import dataclass

from .errors import SettingError

# What a solve's ``collision`` may check: the robot against itself, the scene as well, nothing.
COLLISION_MODES = ("self", "scene", "none")


@dataclass(frozen=True)
class SolveConfig:
    """Tolerances, iterations, starts and controls of a solve (:meth:`tinode.solver.IKSolver.solve`,
    ``track`` and :func:`tinode.trajectory.plan_path` take one).

    Attributes:
        tol_pos_mm, tol_rot_deg: the success rule: position error [mm] and rotation error (full
            geodesic angle) [deg], worst over end effectors.
        max_iters: refinement iterations per start.
        latent_std: standard deviation s of the latents z ~ N(0, s²I): smaller is more accurate
            raw, larger more diverse.
        starts_per_solution: latents per wanted solution in a solve's first round; None: sized
            from the exact rate measured for the model (``IKSolver.start_rate``).
        max_starts: latents per target over all rounds at most; None: max(32, 4 n), twice that
            with ``min_distance``, three times with ``locked``, three times with a collision check
            (a hard target near the limits may need a few dozen starts, an unreachable one should
            not cost hundreds).
        min_distance: a target's solutions are pairwise at least this far apart (Euclidean
            joint-space distance [rad, m]).
        locked: (joint name, value [rad, m]) pairs (a dict is taken too): those joints keep exactly
            that value in every start and solution.
        bounds: a partial pose, TRAC-IK's convention: 6 values (x, y, z [m], rotation vector x, y,
            z [rad]) for every end effector, or 6 per end effector, the deviation seen from the
            target's frame that counts as none; ``inf`` frees an axis. Position only:
            (0, 0, 0, inf, inf, inf).
        collision: 'self', 'scene' (the scene and self-collision) or 'none'; None: 'scene' with a
            scene, else 'self' where the robot has collision geometry.
        margin_mm: the distance below which a checked pair counts as in collision [mm].

    Raises:
        SettingError: a value out of its range, naming the field.
    """

    tol_pos_mm: float = 0.1
    tol_rot_deg: float = 0.1
    max_iters: int = 30
    latent_std: float = 1.0
    starts_per_solution: float | None = None
    max_starts: int | None = None
    min_distance: float = 0.0
    locked: tuple = ()
    bounds: tuple | None = None
    collision: str | None = None
    margin_mm: float = 0.0

    def __post_init__(self):
        for name in ("tol_pos_mm", "tol_rot_deg", "latent_std"):
            if not _number(getattr(self, name)) > 0:
                raise SettingError(name, f"must be positive, got {getattr(self, name)}")
        for name in ("min_distance", "margin_mm"):
            if not _number(getattr(self, name)) >= 0:
                raise SettingError(name, f"must not be negative, got {getattr(self, name)}")
        object.__setattr__(self, "max_iters", _whole("max_iters", self.max_iters))
        if self.starts_per_solution is not None and not _number(self.starts_per_solution) > 0:
            raise SettingError("starts_per_solution", f"must be positive, got {self.starts_per_solution}")
        if self.max_starts is not None:
            object.__setattr__(self, "max_starts", _whole("max_starts", self.max_starts))
        if self.collision is not None and self.collision not in COLLISION_MODES:
            raise SettingError("collision", f"{self.collision!r} is not one of {', '.join(COLLISION_MODES)}")
        items = self.locked.items() if isinstance(self.locked, dict) else self.locked
        try:
            locked = tuple((str(name), float(value)) for name, value in items)
        except (TypeError, ValueError):
            raise SettingError("locked", f"must map joint names to values, got {self.locked!r}") from None
        object.__setattr__(self, "locked", locked)
        if self.bounds is not None:
            object.__setattr__(self, "bounds", _bounds(self.bounds))

    def settings(self) -> dict:
        """The fields as plain values (JSON: lists for tuples), which ``replace`` and the
        ``settings`` of a solve take back."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def replace(self, **settings) -> SolveConfig:
        """This config with ``settings`` changed, validated like a new one.

        Raises:
            TinodeError: a name that is not a field (the fields are listed), or a bad value.
        """
        fields = [f.name for f in dataclasses.fields(self)]
        unknown = sorted(set(settings) - set(fields))
        if unknown:
            raise SettingError(unknown[0], f"is not a solve setting; the settings are {', '.join(fields)}")
        return dataclasses.replace(self, **settings) if settings else self


def configured(config: SolveConfig | None, settings: dict) -> SolveConfig:
    """``config`` (default :data:`DEFAULTS`) with the keyword ``settings`` of a call applied."""
    if config is not None and not isinstance(config, SolveConfig):
        raise SettingError("config", f"must be a SolveConfig, got {type(config).__name__}")
    config = DEFAULTS if config is None else config
    return config.replace(**settings) if settings else config


def _plain(value):
    return [_plain(v) for v in value] if isinstance(value, tuple) else value


def _number(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _whole(name: str, value) -> int:
    try:
        whole = operator.index(value)
    except TypeError:
        whole = 0
    if whole < 1:
        raise SettingError(name, f"must be a whole number of at least 1, got {value!r}")
    return whole


def _bounds(bounds) -> tuple:
    """Bounds flattened to a tuple of floats, each non-negative (``inf`` allowed); the shape is the
    robot's to judge (:func:`tinode.solver.as_bounds`)."""
    try:
        values = [float(v) for row in bounds for v in (row if hasattr(row, "__len__") else [row])]
    except (TypeError, ValueError):
        raise SettingError("bounds", f"must be numbers, got {bounds!r}") from None
    if any(math.isnan(v) or v < 0 for v in values):
        raise SettingError("bounds", "must not be negative or NaN (inf frees an axis)")
    return tuple(values)


# The defaults, the one place they are written (SolveConfig's fields).
DEFAULTS = SolveConfig()
