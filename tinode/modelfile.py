"""The ``.tinode`` model file: one self-describing, code-free torch archive.

The file is a ``torch.save``'d dict of tensors and JSON-like values only, so
``torch.load(path, weights_only=True)`` reads it and nothing in it can run:

    {"format": "tinode-model", "version": 2,
     "flow":     {"factors": [{"joints": [names], "ee": link or None}, ...],
                  "networks": [NetworkConfig.to_dict() per factor], "fold": bool},
     "weights":  the ChainFlow's inference state_dict (the EMA weights when training kept one),
     "robot":    Robot.describe() plus its "fingerprint",
     "training": {"settings", "history", "step", "elapsed_s", "samples", ...},
     "metrics":  evaluation summary (the last validation),
     "resume":   {"weights", "optimizer", ...},  # optional; `tinode export` drops it
     "start_flow": {"flow", "weights", "training", "source",  # optional: a cheaper flow of the
                    "metrics"},  # same robot, any split, for refinement starts (`tinode export
                   # --start-flow`); its metrics, optional too, from `tinode eval --save`
     "checksum": sha256 of everything else (tensor bytes included)}

:func:`load_model` turns a file (or a built-in robot's shipped model) into an
:class:`IKModel`. Version 1 files (one network over all joints, no folding,
``"network"`` in place of ``"flow"``) still load, as a single-factor flow.
"""

from __future__ import annotations

import hashlib
import os
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from . import robots
from .atomic import atomic_path
from .chainflow import ChainFlow
from .collision import collision_from_description
from .errors import TinodeError
from .factors import Factor, describe, from_description
from .folding import FlowSpace
from .integrators import METHODS, lookup
from .network import NetworkConfig
from .robot import robot_from_description, robot_from_urdf

FORMAT = "tinode-model"
VERSION = 2
READABLE = (1, 2)
_REQUIRED = {1: ("network", "weights", "robot", "training", "metrics"),
             2: ("flow", "weights", "robot", "training", "metrics")}


def _check_plain(obj, where: str = "model") -> None:
    """Refuse anything ``torch.load(weights_only=True)`` would not read back (a bug, not user input)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if type(k) not in (str, int):
                raise TypeError(f"{where}: key {k!r} is a {type(k).__name__}")
            _check_plain(v, f"{where}[{k!r}]")
    elif isinstance(obj, (list, tuple)) and type(obj) in (list, tuple):
        for i, v in enumerate(obj):
            _check_plain(v, f"{where}[{i}]")
    elif not (obj is None or type(obj) in (str, int, float, bool) or type(obj) is torch.Tensor
              or type(obj) is torch.nn.Parameter):
        raise TypeError(f"{where} is a {type(obj).__module__}.{type(obj).__name__}, which a weights-only "
                        "load refuses")


def _digest(obj, h=None) -> str:
    """sha256 of a plain structure (tensor bytes included), independent of dict order.

    torch archives do not verify their records' CRCs on load, so a flipped
    byte inside a tensor would otherwise load as silently altered weights.
    """
    top = h is None
    h = hashlib.sha256() if top else h
    if isinstance(obj, dict):
        h.update(b"{")
        for k in sorted(obj, key=lambda k: (type(k).__name__, str(k))):
            h.update(repr(k).encode() + b":")
            _digest(obj[k], h)
        h.update(b"}")
    elif isinstance(obj, (list, tuple)):
        h.update(b"[")
        for v in obj:
            _digest(v, h)
        h.update(b"]")
    elif isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    else:
        h.update(repr(obj).encode())
    return h.hexdigest() if top else ""


def save_model(path: str | os.PathLike, model: dict) -> Path:
    """Write a model dict (see the module docstring) atomically, with a checksum; returns the path.

    Raises:
        TypeError: the dict holds something other than tensors and JSON-like values.
    """
    model = {k: v for k, v in model.items() if k != "checksum"}
    _check_plain(model)
    model["checksum"] = _digest(model)
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save(model, tmp)
    return path


def read_model_file(path: str | os.PathLike) -> dict:
    """The checked model dict of a ``.tinode`` file, read with ``weights_only=True``.

    Raises:
        TinodeError: missing, truncated or corrupt file, a file that is not a
            tinode model, one that needs pickled code, or another version.
    """
    path = Path(path)
    if not path.is_file():
        raise TinodeError(f"{path}: no such model file")
    with open(path, "rb") as f:
        head = f.read(512)
    if not head.startswith(b"PK\x03\x04"):
        # torch.save writes a zip archive; anything else is refused before torch reads it.
        what = ("it is XML, a URDF? `tinode train` makes a model of one" if head.lstrip().startswith(b"<")
                else "not the zip archive a model file is")
        raise TinodeError(f"{path}: not a readable tinode model ({what})")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError, AttributeError,
            ImportError, TypeError, KeyError, IndexError) as exc:
        text = str(exc).strip()
        first = text.splitlines()[0] if text else type(exc).__name__
        if isinstance(exc, pickle.UnpicklingError) and "Weights only load failed" in text:
            first = "it holds pickled objects, which tinode never loads"
        raise TinodeError(f"{path}: not a readable tinode model ({first[:160]})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise TinodeError(f"{path}: not a tinode model file (no format={FORMAT!r} entry)")
    if data.get("version") not in READABLE:
        raise TinodeError(f"{path}: tinode model version {data.get('version')!r}; this tinode reads "
                          f"versions {', '.join(map(str, READABLE))}")
    missing = [k for k in _REQUIRED[data["version"]] if k not in data]
    if missing:
        raise TinodeError(f"{path}: tinode model file lacks {', '.join(missing)}")
    checksum = data.pop("checksum", None)
    if checksum != _digest(data):
        raise TinodeError(f"{path}: model file checksum mismatch: the file is corrupt")
    return data


def export_model(source: str | os.PathLike, output: str | os.PathLike,
                 start_flow: str | os.PathLike | None = None) -> Path:
    """Copy a model file without its ``resume`` part (the inference-only file that ships).

    ``start_flow``: another model file of the same robot (typically a smaller network; its split
    may differ, since it samples on its own) whose flow is carried along to draw refinement
    starts (:class:`IKModel` ``start_flow``).
    """
    data = read_model_file(source)
    data.pop("resume", None)
    if start_flow is not None:
        data["start_flow"] = start_flow_entry(data, start_flow)
    return save_model(output, data)


def start_flow_entry(data: dict, path: str | os.PathLike) -> dict:
    """The ``start_flow`` entry of a model dict: the flow of model file ``path``, checked to fit ``data``'s."""
    other = read_model_file(path)
    if other.get("version") != VERSION:
        raise TinodeError(f"{path}: a start flow must be a version {VERSION} model file")
    if other["robot"].get("fingerprint") != data["robot"].get("fingerprint"):
        raise TinodeError(f"{path}: its robot differs from the model's; a start flow must be trained for the same "
                          f"robot, base and end effectors")
    t = other["training"]
    return {"flow": other["flow"], "weights": other["weights"], "source": Path(path).name,
            "training": {key: t.get(key) for key in ("settings", "step", "elapsed_s", "samples", "n_parameters",
                                                     "reused")}}


@dataclass(frozen=True)
class IKModel:
    """A trained model: the robot it is for and the factorized CNF, ready for inference.

    Attributes:
        robot: the Robot rebuilt from the stored URDF text, base and end effectors.
        flow: the ChainFlow (one Dynamics per factor) in eval mode, float32, on the CPU.
        space: the FlowSpace its networks live in (joints folded where wider than a turn).
        path: the file it was read from.
        training: settings, history, step count and time of the run.
        metrics: the evaluation summary stored with it.
        version: the file's format version (1: one network, before factors and folding).
        resumable: whether the file still holds the state to continue training.
        start_flow, start_space: a second, cheaper ChainFlow of the same robot (its own
            split and folding) that draws refinement starts, and its FlowSpace (None where the file carries none;
            `tinode export --start-flow`); start_training: its training summary;
            collision: the robot's CollisionModel the file stores (None: none stored, or the
            robot has no collision geometry); collision_stored: whether the file has the entry
            (a file without it has one built from its URDF when a solve needs it).
            start_metrics: what `tinode eval --save` measured of it (its per-start exact rate
            under ``start_exact_rate``, ``refined_exact_rate`` in older files; empty until then).
    """

    robot: object
    flow: object
    space: object
    path: Path
    training: dict
    metrics: dict
    version: int = VERSION
    resumable: bool = False
    start_flow: object = None
    start_space: object = None
    start_training: dict | None = None
    start_metrics: dict = field(default_factory=dict)
    collision: object = None
    collision_stored: bool = False

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.robot.joint_names

    @property
    def ee_links(self) -> tuple[str, ...]:
        return self.robot.ee_links

    @property
    def factors(self) -> tuple:
        return self.flow.factors

    @property
    def n_parameters(self) -> int:
        return self.flow.n_parameters()


def robot_from_model(data: dict, where: str):
    """Rebuild and check the Robot stored in a model dict (joint names, limits, fingerprint).

    From the stored compiled chain when the file has one (no URDF parse, so no
    yourdfpy import: a command starts faster); else from the stored URDF, checked
    against the stored joint names and limits.
    """
    stored = data["robot"]
    if isinstance(stored, dict) and "chain" in stored:
        robot = robot_from_description(stored, where)
        if stored.get("fingerprint") != robot.fingerprint:
            raise TinodeError(f"{where}: stored robot fingerprint does not match its URDF")
        return robot
    try:
        robot = robot_from_urdf(stored["urdf"], ee=list(stored["ee_links"]), base=stored["base"],
                                name=stored["name"], where=f"{where} (stored URDF)")
        names, lower, upper = tuple(stored["joint_names"]), np.asarray(stored["lower"]), np.asarray(stored["upper"])
    except (KeyError, TypeError) as exc:
        raise TinodeError(f"{where}: the model's robot entry is incomplete ({exc})") from None
    if robot.joint_names != names:
        raise TinodeError(f"{where}: stored joint names {list(names)} differ from the stored URDF's "
                          f"{list(robot.joint_names)}")
    if lower.shape != robot.lower.shape or not (np.allclose(lower, robot.lower, rtol=0, atol=1e-12)
                                                and np.allclose(upper, robot.upper, rtol=0, atol=1e-12)):
        raise TinodeError(f"{where}: stored joint limits differ from the stored URDF's")
    if "fingerprint" in stored and stored["fingerprint"] != robot.fingerprint:
        raise TinodeError(f"{where}: stored robot fingerprint does not match its URDF")
    return robot


def flow_description(flow, robot, fold: bool) -> dict:
    """The model file's "flow" entry of a ChainFlow."""
    return {"factors": describe(robot, flow.factors), "networks": [c.to_dict() for c in flow.configs],
            "fold": bool(fold)}


def build_flow(data: dict, robot, where: str):
    """(ChainFlow, FlowSpace) of a model dict, version 1 or 2 (float32, CPU, eval mode)."""
    try:
        if data["version"] == 1:
            factors = (Factor(tuple(range(robot.dof))),)
            networks, fold = [data["network"]], False
            weights = {f"nets.0.{k}": v for k, v in data["weights"].items()}
        else:
            entry = data["flow"]
            factors = from_description(robot, entry["factors"], where)
            networks, fold, weights = entry["networks"], bool(entry["fold"]), data["weights"]
        configs = [NetworkConfig(**n) for n in networks]
        for f, c in zip(factors, configs):
            if c.dof != f.dof or c.cond_dim != f.cond_dim(robot.n_ee):
                raise ValueError(f"network shape (dof {c.dof}, condition {c.cond_dim}) does not fit its factor "
                                 f"({f.dof} joints, condition {f.cond_dim(robot.n_ee)})")
        flow = ChainFlow(factors, configs)
        flow.load_state_dict(weights)
    except (TypeError, ValueError, KeyError, RuntimeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise TinodeError(f"{where}: the model's network does not load ({first[:160]})") from None
    return flow.to(dtype=torch.float32).eval(), FlowSpace.of(robot, fold)


def _model_file(name_or_path: str | os.PathLike) -> Path:
    spec = robots.builtin(str(name_or_path))
    if spec is not None:
        if spec.model_path is None:
            raise TinodeError(f"built-in robot {spec.name!r} has no trained model shipped yet; train one "
                              f"with `tinode train {spec.name} --time 1h -o {spec.name}.tinode` and pass its path")
        return spec.model_path
    path = Path(name_or_path)
    if not path.exists():
        raise TinodeError(f"{path}: no such model file, and not a built-in robot "
                          f"({', '.join(robots.names())})")
    return path


def measured_start_rate(metrics: dict) -> float | None:
    """The per-start exact rate `tinode eval --save` stored in a flow's metrics (a model's, or its
    start flow's ``start_metrics``), None where it measured none."""
    # Older files hold only `refined_exact_rate` (a model's rate at the raw figures' conditions,
    # a start flow's solve-drawn rate under that name): the closest each file has.
    rate = metrics.get("start_exact_rate", metrics.get("refined_exact_rate"))
    return None if rate is None else float(rate)


def load_model(name_or_path: str | os.PathLike) -> IKModel:
    """A trained model from a built-in robot name (its shipped model) or a ``.tinode`` path.

    Nothing in the file is executed (``torch.load(weights_only=True)``); the
    robot is rebuilt from the stored URDF and checked against the stored joint
    names and limits.

    Raises:
        TinodeError: no such file, no shipped model, or a file that is not a
            valid tinode model.
    """
    path = _model_file(name_or_path)
    data = read_model_file(path)
    robot = robot_from_model(data, str(path))
    flow, space = build_flow(data, robot, str(path))
    _check_integrator(data["metrics"].get("raw_integrator"), len(flow.factors), str(path))
    collision = None
    if data.get("collision"):
        collision = collision_from_description(data["collision"], str(path))
    start = data.get("start_flow")
    start_flow = start_space = None
    if start is not None:
        start_flow, start_space = build_flow({"version": VERSION, **start}, robot, f"{path} (start flow)")
    return IKModel(robot=robot, flow=flow, space=space, path=path, training=dict(data["training"]),
                   metrics=dict(data["metrics"]), version=int(data["version"]),
                   resumable=isinstance(data.get("resume"), dict), start_flow=start_flow, start_space=start_space,
                   start_training=None if start is None else dict(start["training"]),
                   start_metrics={} if start is None else dict(start.get("metrics") or {}),
                   collision=collision, collision_stored="collision" in data)


def _check_integrator(stored, n_factors: int, where: str) -> None:
    """Refuse a stored raw integrator (`tinode tune`) that does not fit the model's factors."""
    if stored is None:
        return
    try:
        methods, steps = [lookup(m) for m in stored["method"]], [int(v) for v in stored["steps"]]
        ok = len(methods) == len(steps) == n_factors and all(v >= 1 for v in steps)
    except (KeyError, TypeError, ValueError):
        ok = False
    if not ok:
        raise TinodeError(f"{where}: metrics.raw_integrator must give a method ({', '.join(METHODS)}) and a step "
                          f"count >= 1 for each of the {n_factors} factors; run `tinode tune` on the model again")
