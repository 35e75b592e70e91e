"""What defines a training run: :class:`TrainSettings`, its parsing, and the merge of a resumed run's settings.

Errors name the setting (:class:`tinode.errors.SettingError`); the CLI maps
each to its option.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field

from .choices import ACTIVATIONS, PROBES, TIME_SAMPLINGS, TRACES, WRIST_CONDITIONS
from .integrators import METHODS
from .errors import SettingError, TinodeError
from .factors import WRIST_SHIFT_SHARE, robot_reach, wrists

OBJECTIVES = ("fm", "ml")
DEFAULT_BATCH = {"fm": 4096, "ml": 1024}
# Settings a resumed run may change: its budget and how often it reports and saves.
RESUMABLE = ("steps", "time_s", "val_every", "checkpoint_every")


@dataclass(frozen=True)
class TrainSettings:
    """Everything that defines a training run (stored in the model file).

    objective: 'fm' (flow matching) or 'ml' (maximum likelihood).
    width, depth, activation: the network (see NetworkConfig).
    batch: samples per step per rank; 0 picks DEFAULT_BATCH of the objective.
    lr, lr_floor, warmup: peak learning rate, final rate as a fraction of it,
        linear warm-up steps.
    weight_decay: AdamW decoupled weight decay.
    clip: gradient-norm clipping threshold (0: off).
    ema: decay of the weight average used for validation and inference (0: off).
    steps, time_s: budget in steps and/or wall seconds (None: unlimited; one is needed).
    seed: network initialisation and data stream.
    time_sampling: fm's distribution of t ('uniform' or 'logit-normal').
    ml_steps, ml_method, trace, probe: ml's integrator and divergence estimator.
    chunk: samples drawn (one FK launch, one cache shard) at a time on the fly.
    val_every, checkpoint_every: intervals, '500' (steps) or '2m' (time); '0' = only at the end.
    val_targets, val_seed, val_steps, val_method, val_stds: the validation: raw IK
        error on FK of val_targets uniform configurations drawn from val_seed,
        sampled with val_method / val_steps at each latent std.
    wrist: how the flow is split along the chain: 'auto' (the rule of
        tinode.factors), '0' (one factor over all joints) or a joint count per wrist.
    arms: with several end effectors, a factor per end effector below the shared joints.
    reach: a factor of the joints just above each wrist, conditioned on the target
        seen from the link above them (tinode.factors.split): 'auto' (three joints
        wherever they fit), '0' (none) or a joint count for every wrist.
    fold: fold joints wider than a turn to one turn for the flow (tinode.folding).
    wrist_condition: what a wrist factor sees of its target: 'rotation', 'pose', or
        'auto' (the default: the pose for a wrist whose axes miss a common point, the
        rotation for a spherical one; tinode.factors.split).
    frame_noise: std of the noise on the joints that place framed factors in
        training, in normalized joint units (tinode.chainflow.FlowInputs).
    wrist_shift: std [m] of the random translation of a pose-conditioned wrist's
        frame in training (tinode.chainflow.FlowInputs); None: automatic,
        tinode.factors.WRIST_SHIFT_SHARE of the robot's reach where a wrist sees
        the pose (:meth:`shift_for`). A shift needs a wrist that sees the pose.
    collision_free: train on collision-free configurations only (the robot's collision
        model, self-collision), so raw samples are mostly free.
    wrist_point: the factors above the wrists also see each target's wrist
        point (tinode.factors.wrist_offsets); on by default since the
        equal-time study (docs/training.md): 7 % less raw position error on
        the Panda at two seeds, where the point equals the target (TOCABI) a
        redundant feature.
    distill: a model (built-in name or file) whose flow's samples the run trains on, each
        paired with the latent it came from (tinode.trainingdata.DistilledPairs), instead
        of fresh configurations with independent latents; None: no such model.
    distill_pairs: how many such pairs each rank draws, once, at the start of the run.
    """

    objective: str = "fm"
    width: int = 256
    depth: int = 4
    activation: str = "silu"
    batch: int = 0
    lr: float = 1e-2
    lr_floor: float = 0.02
    warmup: int = 200
    weight_decay: float = 0.0
    clip: float = 1.0
    ema: float = 0.999
    steps: int | None = None
    time_s: float | None = None
    seed: int = 0
    time_sampling: str = "uniform"
    ml_steps: int = 8
    ml_method: str = "rk4"
    trace: str = "hutchinson"
    probe: str = "rademacher"
    chunk: int = 262144
    val_every: str = "2m"
    checkpoint_every: str = "5m"
    val_targets: int = 1000
    val_seed: int = 20261212
    # Euler-32 costs what RK4-8 does (32 network evaluations per factor) and lands far nearer
    # what the tuned raw integrator gives (tinode.integration; Panda 36 mm / 0.35 deg against
    # 50 mm / 3.0 deg), so the validation follows the model, not RK4-8's integration error.
    val_steps: int = 32
    val_method: str = "euler"
    val_stds: tuple[float, ...] = field(default=(1.0, 0.5))
    wrist: str = "auto"
    arms: bool = True
    reach: str = "auto"
    fold: bool = True
    wrist_condition: str = "auto"
    frame_noise: float = 0.0
    wrist_shift: float | None = None
    wrist_point: bool = True
    distill: str | None = None
    distill_pairs: int = 131072
    collision_free: bool = False

    def __post_init__(self):
        if self.objective in DEFAULT_BATCH and self.batch == 0:
            object.__setattr__(self, "batch", DEFAULT_BATCH[self.objective])
        object.__setattr__(self, "val_stds", tuple(float(s) for s in self.val_stds))
        object.__setattr__(self, "reach", str(self.reach))

    def validate(self) -> "TrainSettings":
        """Raise TinodeError naming the option of the first bad setting; return self."""
        choices = {"objective": OBJECTIVES, "wrist_condition": WRIST_CONDITIONS, "activation": ACTIVATIONS,
                   "time_sampling": TIME_SAMPLINGS, "ml_method": tuple(METHODS), "trace": TRACES, "probe": PROBES,
                   "val_method": tuple(METHODS)}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise SettingError(name, f"unknown value {getattr(self, name)!r}; choose one of {', '.join(allowed)}")
        for name in ("width", "depth", "batch", "ml_steps", "chunk", "val_targets", "val_steps", "distill_pairs"):
            if int(getattr(self, name)) < 1:
                raise SettingError(name, f"must be at least 1, got {getattr(self, name)}")
        for name in ("lr",):
            if not self.lr > 0:
                raise SettingError(name, f"must be positive, got {self.lr}")
        for name in ("warmup", "weight_decay", "clip", "seed", "frame_noise", "wrist_shift"):
            if getattr(self, name) is not None and getattr(self, name) < 0:
                raise SettingError(name, f"must not be negative, got {getattr(self, name)}")
        if (self.wrist_shift or 0) > 0 and self.wrist_condition == "rotation":
            raise SettingError("wrist_shift", "moves the frame a wrist sees the target's position from; a wrist "
                                              "that sees the rotation only has none (wrist_condition 'pose' gives "
                                              "it one)")
        if self.distill is not None and self.objective != "fm":
            raise SettingError("distill", "pairs a latent with the joints a model carries it to, which flow "
                                          "matching trains on; objective 'ml' has no latents to pair")
        if not 0 <= self.ema < 1:
            raise SettingError("ema", f"decay must be in [0, 1) (0 turns the average off), got {self.ema}")
        if not 0 <= self.lr_floor <= 1:
            raise SettingError("lr_floor", f"must be in [0, 1] (a fraction of lr), got {self.lr_floor}")
        if self.steps is None and self.time_s is None:
            raise TinodeError("no training budget: set steps and/or time_s")
        if self.steps is not None and self.steps < 1:
            raise SettingError("steps", f"must be at least 1, got {self.steps}")
        if self.time_s is not None and not self.time_s > 0:
            raise SettingError("time_s", f"must be positive, got {self.time_s} s")
        if not self.val_stds or min(self.val_stds) <= 0:
            raise SettingError("val_stds", f"validation latent stds must be positive, got {list(self.val_stds)}")
        if not (self.wrist == "auto" or str(self.wrist).isdigit()):
            raise SettingError("wrist", f"'auto', 0 (one factor) or a joint count, got {self.wrist!r}")
        if not (self.reach == "auto" or str(self.reach).isdigit()):
            raise SettingError("reach", f"'auto', 0 (none) or a joint count, got {self.reach!r}")
        parse_interval(self.val_every, "val_every")
        parse_interval(self.checkpoint_every, "checkpoint_every")
        return self

    @property
    def wrist_size(self) -> int | None:
        """The ``wrist`` argument of :func:`tinode.factors.split` (None: automatic)."""
        return None if self.wrist == "auto" else int(self.wrist)

    def shift_for(self, robot, factors) -> float:
        """The wrist shift [m] a run on ``robot`` with ``factors`` trains with: the given one, else
        automatic where a wrist sees the pose (none where every wrist sees the rotation alone)."""
        rotation_only = all(factors[k].rotation_only for k in wrists(robot.chain, factors))
        if self.wrist_shift is not None:
            if self.wrist_shift > 0 and rotation_only:
                raise SettingError("wrist_shift", f"no wrist of {robot.name} sees the pose (a spherical wrist sees "
                                                  "the rotation alone, wrist_condition 'pose' makes one see it), "
                                                  "so there is no frame to shift")
            return float(self.wrist_shift)
        return 0.0 if rotation_only else round(WRIST_SHIFT_SHARE * robot_reach(robot), 3)

    @property
    def reach_size(self) -> int | None:
        """The ``reach`` argument of :func:`tinode.factors.split` (None: automatic)."""
        return None if self.reach == "auto" else int(self.reach)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["val_stds"] = list(self.val_stds)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TrainSettings":
        known = {f.name for f in dataclasses.fields(cls)}
        given = {k: v for k, v in d.items() if k in known}
        given.setdefault("reach", 0)  # runs stored before --reach existed had none
        return cls(**given)


_DURATION = re.compile(r"(\d+(?:\.\d*)?|\.\d+)\s*(h|m|s)", re.IGNORECASE)


def parse_duration(text: str, setting: str = "time_s") -> float:
    """Seconds in '1h30m', '20m', '90s', '1.5h' or a plain number of seconds (SettingError naming ``setting``)."""
    text = str(text).strip()
    try:
        return float(text)
    except ValueError:
        pass
    pos, total = 0, 0.0
    for m in _DURATION.finditer(text):
        if m.start() != pos:
            break
        total += float(m.group(1)) * {"h": 3600, "m": 60, "s": 1}[m.group(2).lower()]
        pos = m.end()
    if pos != len(text) or not text:
        raise SettingError(setting, f"cannot read duration {text!r}; write e.g. 90s, 20m or 1h30m")
    return total


def parse_interval(text: str, setting: str) -> tuple[str, float]:
    """('steps', n) for a plain integer, ('seconds', s) for a duration; n or s = 0 means never."""
    text = str(text).strip()
    if re.fullmatch(r"\d+", text):
        return "steps", float(int(text))
    return "seconds", parse_duration(text, setting)


def resumed_settings(stored: dict, given: dict) -> TrainSettings:
    """The settings of a resumed run: the stored ones, with ``given`` options applied.

    ``given`` maps TrainSettings fields to values the user set explicitly. The
    budget and the report/save intervals may change; any other field that
    differs from the stored run is refused, since it would not be the same run.
    """
    settings = TrainSettings.from_dict(stored)
    changes = {}
    for key, value in given.items():
        if key in RESUMABLE:
            changes[key] = value
        elif value != getattr(settings, key):
            raise SettingError(key, f"{value!r} differs from the resumed run's {getattr(settings, key)!r}; a "
                                    "resumed run keeps its settings (start a new run to change them)")
    return dataclasses.replace(settings, **changes)


def settings_for_run(given: dict, resume: dict | None = None) -> TrainSettings:
    """Validated settings: ``given`` over the defaults, or over a resumed model dict's settings."""
    if resume is None:
        return TrainSettings(**given).validate()
    stored = resume.get("training", {}).get("settings") if isinstance(resume.get("training"), dict) else None
    if not isinstance(stored, dict):
        raise SettingError("resume", "the model file holds no training settings")
    return resumed_settings(stored, given).validate()
