"""`tinode track`: one process that answers poses line by line, for callers outside Python.

A C++ program or a ROS node starts ``tinode track`` once, writes one pose a line to its stdin
and reads one answer a line from its stdout, flushed as soon as it is solved, so the
start-up (imports, Taichi, the model, the kernels) is paid once instead of per call.

The protocol (docs/usage.md, "tinode track"):

- The first non-blank line chooses the format: ``{`` starts JSON lines, anything else is a
  CSV header naming the pose columns (as ``tinode solve`` reads them) and, optionally, every
  joint of the robot (the current configuration, per row).
- Every later non-blank line is one pose and gets exactly one answer line, in order, in the
  format of the input: CSV ``<joints>,pos_err_mm,rot_err_deg,success[,clearance_mm,free],error``
  (after an answer header written when the input header has been read), or a JSON object.
- A line that cannot be read (field count, a non-number, NaN, a zero quaternion, bad JSON)
  is answered with an error for that pose: a CSV row with empty joints, success 0 and the
  message in ``error`` (never a comma or a double quote in it), or ``{"line": N, "error":
  "...", "success": false}``; the message goes to stderr too, and the stream goes on.
- A pose without a current configuration starts from the previous exact answer; the first
  such pose (or one after a failure with nothing exact before) is solved from the flow.

Nothing but answers reaches stdout: the process's file descriptor 1 is pointed at stderr
while the command runs, and the answers go to a copy of the original.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import sys
import time

import click
import numpy as np

from ..config import SolveConfig
from ..csvfiles import BOOKKEEPING, POSE_FIELDS, pose_columns
from ..errors import TinodeError
from ..modelfile import load_model
from ..scene import load_scene
from ..solver import IKSolver
from .options import (collision_options, collision_settings, device_option, locked_joints, model_option,
                      use_device, use_threads)
from .solveconfig import tolerance_options

# Field separator of the CSV answers; the error column's text never holds one (nor a quote).
_SEP = ","


class BadLine(Exception):
    """A line that cannot be read as a pose: answered with an error line, the stream goes on."""

@click.command("track")
@model_option
@click.option("--max-step", type=click.FloatRange(min=0, min_open=True), default=None,
              help="The largest joint change a tracked answer may make [rad, m]; a larger one is a jump, "
                   "and the flow looks for a nearer solution [default: the solver's, 0.1].")
@tolerance_options("pose")
@click.option("--lock", "locks", multiple=True, metavar="NAME=VALUE",
              help="Hold a joint at this value [rad, m] in every answer (repeatable).")
@collision_options
@click.option("--seed", type=int, default=None, help="Seed for the flow's latents (repeatable answers).")
@click.option("--threads", type=click.IntRange(min=1), default=None,
              help="CPU threads of this process [default: all cores].")
@device_option
def command(model, max_step, tol_pos_mm, tol_rot_deg, max_iters, locks, collision, scene, margin_mm, geometry,
            srdf, seed, threads, device):
    """Answer poses read line by line from stdin, each on stdout as soon as it is solved.

    \b
    CSV: a header first (x,y,z,qw,qx,qy,qz, or LINK.x, ... per end effector; optionally
    every joint column, the current configuration, empty in a row to leave it out); answers
    <joints>,pos_err_mm,rot_err_deg,success[,clearance_mm,free],error under their own header.
    JSON lines (the first starts with '{'): {"pose": [...], "current": [...], "id": ...};
    answers {"joints": [...], "pos_err_mm": ..., "rot_err_deg": ..., "success": ..., "line": N}.

    A pose without a current configuration is tracked from the previous exact answer (the
    first is solved from the flow). A malformed line is answered with an error for that pose
    (CSV: success 0 and the message in `error`; JSON: {"line": N, "error": "...", "success":
    false}), the message goes to stderr too, and the stream goes on. EOF ends with exit 0,
    Ctrl-C with 130. The protocol: docs/usage.md.
    """
    try:
        with _answers_only_on_stdout() as out:
            _run(out, model, max_step, tol_pos_mm, tol_rot_deg, max_iters, locks, collision, scene, margin_mm,
                 geometry, srdf, seed, threads, device)
    except KeyboardInterrupt:
        sys.exit(130)
    except BrokenPipeError:  # the caller closed its end: the stream is over, as at EOF
        sys.exit(0)


@contextlib.contextmanager
def _answers_only_on_stdout():
    """A text stream on the process's stdout for the answers, with fd 1 pointed at stderr
    meanwhile, so that nothing a library prints (Python's print, Taichi's C++ side) can reach
    the caller's parser. sys.stdout stays the object it is (it writes to fd 1, now stderr):
    Taichi wraps every kernel launch in a print-buffer flush when sys.stdout is not
    sys.__stdout__. Where stdout is no file (click's test runner) it is used as is."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        fd = None
    if fd != 1:
        yield sys.stdout
        return
    sys.stdout.flush()
    saved_fd = os.dup(1)
    out = os.fdopen(os.dup(1), "w", encoding="utf-8", newline="\n")
    os.dup2(2, 1)
    try:
        yield out
    finally:
        for stream in (out, sys.stdout):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os.dup2(saved_fd, 1)
        os.close(saved_fd)
        try:
            out.close()
        except OSError:
            pass


def _run(out, model_name, max_step, tol_pos_mm, tol_rot_deg, max_iters, locks, collision, scene, margin_mm,
         geometry, srdf, seed, threads, device):

    started = time.perf_counter()

    use_threads(threads)
    dev = use_device(device)
    ik = load_model(model_name)
    collision_solver, collision_solve = collision_settings(collision, scene, margin_mm, geometry, srdf)
    solver = IKSolver(ik, device=dev.arch, **collision_solver)
    locked = locked_joints(locks, ik.robot)
    # The scene as one object: the solver keeps its compiled collision set (and its tracking
    # buffers) per scene object, so a path would compile a fresh set on every call.
    scene_obj = None if collision_solve["scene"] is None else load_scene(collision_solve["scene"])
    # One config for the whole stream: a call with settings would build and check one per pose.
    config = SolveConfig(tol_pos_mm=tol_pos_mm, tol_rot_deg=tol_rot_deg, max_iters=max_iters, locked=locked,
                         collision=collision_solve["collision"], margin_mm=margin_mm)
    common = {"config": config, "scene": scene_obj, "seed": seed}
    track_options = dict(common, **({} if max_step is None else {"max_step": max_step}))
    mode = solver.collision_check(config.collision, scene_obj)[0]
    checked = mode != "none"
    for note in solver.notes:
        click.echo(f"note: {note}", err=True)
    t0 = time.perf_counter()
    _warm_up(solver, common, track_options)
    now = time.perf_counter()
    click.echo(f"tinode track: {ik.path.name} on {dev} (collision {mode}) ready after {now - started:.2f} s "
               f"(kernels {now - t0:.2f} s); reading poses from stdin", err=True)

    robot = solver.robot
    stream = None
    previous = None          # the configuration a pose without one starts from
    counts = {"poses": 0, "exact": 0, "malformed": 0}
    times = []
    line_no = 0
    readline = sys.stdin.readline
    while True:
        line = readline()
        if not line:
            break
        line_no += 1
        text = line.strip()
        if line_no == 1:
            text = text.lstrip("\ufeff")
        if not text:
            continue
        if stream is None:
            if text.startswith("{"):
                stream = JsonStream(robot, checked)
            else:
                stream = CsvStream(robot, checked, text, line_no)
                _write(out, stream.header)
                continue
        t = time.perf_counter()
        counts["poses"] += 1
        try:
            pose, current, key = stream.parse(text, line_no)
        except BadLine as exc:
            counts["malformed"] += 1
            message = f"line {line_no}: {exc}"
            click.echo(f"error: {message}", err=True)
            _write(out, stream.error(line_no, message, getattr(exc, "key", None)))
            continue
        start = previous if current is None else current
        try:
            if start is None:
                res = solver.solve(pose[None], n=1, **common)
            else:
                res = solver.track(pose[None], start[None], **track_options)
        except TinodeError as exc:
            counts["malformed"] += 1
            message = f"line {line_no}: {exc}"
            click.echo(f"error: {message}", err=True)
            _write(out, stream.error(line_no, message, key))
            continue
        ok = bool(res.success[0, 0])
        q = res.joints[0, 0]
        clearance = None if res.clearance_mm is None else float(res.clearance_mm[0, 0])
        free = None if res.free is None else bool(res.free[0, 0])
        _write(out, stream.answer(line_no, q, float(res.pos_err_mm[0, 0]), float(res.rot_err_deg[0, 0]), ok,
                                  clearance, free, key))
        times.append(time.perf_counter() - t)
        if ok:
            counts["exact"] += 1
            previous = np.array(q)
        elif current is not None:
            previous = current    # the robot stays where it is
    if counts["poses"]:
        median = 1000 * float(np.median(times)) if times else float("nan")
        click.echo(f"tinode track: {counts['poses']} poses, {counts['exact']} exact, {counts['malformed']} "
                   f"malformed; median {median:.3f} ms a pose (read, solve, write)", err=True)


def _write(out, line: str) -> None:
    out.write(line + "\n")
    out.flush()


def _warm_up(solver, common: dict, track_options: dict) -> None:
    """Run each kind of call a stream makes once (a solve from the flow, a tracked step and a
    tracked jump, which the flow replaces) on a reachable pose, so that Taichi compiles (or
    loads) their kernels now and not on the first poses."""
    robot = solver.robot
    q = (robot.lower + robot.upper) / 2
    for name, value in common["config"].locked:
        q[list(robot.joint_names).index(name)] = value
    pose = robot.fk(q).reshape(1, -1)
    first = solver.solve(pose, n=1, **common)
    near = first.joints[0, 0] if first.success[0, 0] else q
    solver.track(pose, near[None], **track_options)
    far = np.clip(near + 1.0, robot.lower, robot.upper)
    solver.track(pose, far[None], **track_options)


def _clean(message: str) -> str:
    """A message for the CSV error column: one field whatever the reader (no separator, quote or newline)."""
    return message.replace(_SEP, ";").replace('"', "'").replace("\r", " ").replace("\n", " ")


class CsvStream:
    """CSV rows under a header: pose columns by name (``tinode solve``'s), every joint column or none."""
    def __init__(self, robot, checked: bool, header_text: str, line_no: int):


        header = [cell.strip() for cell in next(csv.reader([header_text]))]
        where = f"<stdin>:{line_no}"
        dupes = sorted({h for h in header if header.count(h) > 1})
        if dupes:
            raise TinodeError(f"{where}: duplicate column {dupes[0]!r}")
        ee = list(robot.ee_links)
        prefixed = len(ee) > 1 or any(h.startswith(f"{ee[0]}.") for h in header)
        poses = pose_columns(ee, prefixed)
        joints = list(robot.joint_names)
        missing = [n for n in poses if n not in header]
        if missing:
            plain = " (name them per link, not plain x, y, z)" if prefixed and all(
                f in header for f in POSE_FIELDS) else ""
            raise TinodeError(f"{where}: missing pose column {missing[0]!r}{plain} (the pose columns are "
                              f"{', '.join(poses)}; the joint columns, all or none, {', '.join(joints)})")
        given = [j for j in joints if j in header]
        if given and len(given) != len(joints):
            absent = next(j for j in joints if j not in header)
            raise TinodeError(f"{where}: joint column {absent!r} missing: give every joint column "
                              f"({', '.join(joints)}) or none")
        unknown = [h for h in header if h not in poses and h not in joints and h not in BOOKKEEPING]
        if unknown:
            raise TinodeError(f"{where}: unknown column {unknown[0]!r} (the pose columns are {', '.join(poses)}; "
                              f"the joint columns, all or none, {', '.join(joints)})")
        self.names = header
        self.width = len(header)
        self.pose_cols = [header.index(n) for n in poses]
        self.joint_cols = [header.index(j) for j in joints] if given else None
        self.all_cols = self.pose_cols + (self.joint_cols or [])
        self.pose_width = len(self.pose_cols)
        self.n_ee, self.dof = len(ee), len(joints)
        self.checked = checked
        self._np, self._isfinite = np, math.isfinite
        tail = ["pos_err_mm", "rot_err_deg", "success"] + (["clearance_mm", "free"] if checked else []) + ["error"]
        self.header = _SEP.join(joints + tail)
        # An error row: every field empty but success (0) and the error.
        self.blank = [""] * (self.dof + 2)

    def parse(self, text: str, line_no: int):
        """(pose (7 n_ee,), current (dof,) or None, None) of a row; BadLine says what is wrong."""
        fields = text.split(_SEP) if '"' not in text else self._quoted(text)
        if len(fields) != self.width:
            raise BadLine(f"{len(fields)} fields, the header has {self.width}")
        cols = self.pose_cols
        if self.joint_cols is not None:
            given = [bool(fields[c].strip()) for c in self.joint_cols]
            if any(given):
                if not all(given):
                    col = self.joint_cols[given.index(False)]
                    raise BadLine(f"column {self.names[col]!r} is empty: give every joint or none (the "
                                  "previous answer is then the current configuration)")
                cols = self.all_cols
        try:
            arr = self._np.array([float(fields[c]) for c in cols])   # float() takes the cell's spaces
        except ValueError:
            arr = None
        if arr is None or not self._np.isfinite(arr).all():
            for c in cols:
                cell = fields[c].strip()
                try:
                    finite = self._isfinite(float(cell))
                except ValueError:
                    raise BadLine(f"column {self.names[c]!r}: {cell!r} is not a number") from None
                if not finite:
                    raise BadLine(f"column {self.names[c]!r}: {cell!r} is not finite")
        pose = arr[:self.pose_width]
        _check_quaternions(pose, self.n_ee, self._quat_where)
        return pose, (arr[self.pose_width:] if len(cols) > self.pose_width else None), None

    def _quoted(self, text: str) -> list[str]:

        return next(csv.reader([text]))

    def _quat_where(self, e: int) -> str:
        return f"column {self.names[self.pose_cols[7 * e + 3]]!r}: "

    def answer(self, line_no, q, pos, rot, ok, clearance, free, key) -> str:
        cells = [repr(v) for v in q.tolist()] + [repr(pos), repr(rot), "1" if ok else "0"]
        if self.checked:
            cells += [repr(clearance), "1" if free else "0"]
        cells.append("")
        return _SEP.join(cells)

    def error(self, line_no, message, key) -> str:
        return _SEP.join(self.blank + ["0"] + (["", ""] if self.checked else []) + [_clean(message)])


class JsonStream:
    """JSON lines: {"pose": [...], "current": [...], "id": ...}, "current" and "id" optional."""
    KEYS = ("pose", "current", "id")

    def __init__(self, robot, checked: bool):

        self.n_ee, self.dof = robot.n_ee, robot.dof
        self.checked = checked
        self._loads, self._dumps = json.loads, json.dumps

    def parse(self, text: str, line_no: int):
        """(pose (7 n_ee,), current (dof,) or None, id or None) of a line; BadLine says what is wrong."""
        try:
            doc = self._loads(text)
        except ValueError as exc:
            raise BadLine(f"not JSON: {exc}") from None
        if not isinstance(doc, dict):
            raise BadLine(f"expected a JSON object {{\"pose\": [...], \"current\": [...]}}, got "
                          f"{type(doc).__name__}")
        key = doc.get("id")
        unknown = [k for k in doc if k not in self.KEYS]
        if unknown:
            raise _keyed(BadLine(f"unknown key {unknown[0]!r} (the keys are pose, current, id)"), key)
        if "pose" not in doc:
            raise _keyed(BadLine("no \"pose\""), key)
        try:
            pose = _numbers(doc["pose"], "pose", 7 * self.n_ee, nested=7)
            _check_quaternions(pose, self.n_ee, lambda e: "pose: " + (f"end effector {e}: " if self.n_ee > 1 else ""))
            current = doc.get("current")
            if current is not None:
                current = _numbers(current, "current", self.dof)
        except BadLine as exc:
            raise _keyed(exc, key) from None
        return pose, current, key

    def answer(self, line_no, q, pos, rot, ok, clearance, free, key) -> str:
        doc = {"joints": q.tolist(), "pos_err_mm": pos, "rot_err_deg": rot, "success": ok}
        if self.checked:
            doc.update(clearance_mm=clearance, free=free)
        doc["line"] = line_no
        if key is not None:
            doc["id"] = key
        return self._dumps(doc)

    def error(self, line_no, message, key) -> str:
        doc = {"line": line_no, "error": message, "success": False}
        if key is not None:
            doc["id"] = key
        return self._dumps(doc)


def _keyed(exc: BadLine, key) -> BadLine:
    exc.key = key
    return exc


def _numbers(value, what: str, count: int, nested: int | None = None):
    """(count,) float64 of ``count`` finite JSON numbers (a flat list, or lists of ``nested`` each)."""
    if not isinstance(value, list):
        raise BadLine(f"{what}: expected a list of {count} numbers, got {type(value).__name__}")
    if nested and value and all(isinstance(v, list) for v in value):
        value = [x for v in value for x in v]
    if len(value) != count:
        raise BadLine(f"{what}: {len(value)} values, expected {count}")
    for i, v in enumerate(value):
        if type(v) is not float and type(v) is not int:    # not bool, not a string of digits
            raise BadLine(f"{what}[{i}]: {json_repr(v)} is not a number")
    try:
        arr = np.array(value, dtype=np.float64)
    except OverflowError:
        arr = np.array([float(v) if abs(v) < 1e308 else np.inf for v in value])
    finite = np.isfinite(arr)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise BadLine(f"{what}[{i}]: {json_repr(value[i])} is not finite")
    return arr


def json_repr(v) -> str:

    try:
        return json.dumps(v)
    except (TypeError, ValueError):
        return repr(v)


def _check_quaternions(pose, n_ee: int, where) -> None:
    """A zero quaternion is a BadLine (the solver normalizes the others)."""
    values = pose.tolist()
    for e in range(n_ee):
        qw, qx, qy, qz = values[7 * e + 3:7 * e + 7]
        if qw * qw + qx * qx + qy * qy + qz * qz < 1e-18:
            raise BadLine(f"{where(e)}zero quaternion (qw, qx, qy, qz all 0)")
