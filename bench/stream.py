"""The stream: `tinode track` through a pipe, each pose written only after the previous answer came back.

Rows (Panda, the built-in model unless ``--model``; nothing else should run):

- ``csv``, ``json``: a fresh ``tinode track`` process per format, fed the paper's circle
  (examples/panda_circle.toml, 1000 waypoints; ``--quick``: the first 100) as a client in
  a control loop feeds it: one pose written, its answer read, then the next. ``startup_s``
  is the process's start to the first answer (imports, Taichi, the model, the kernels'
  warm-up, and the first pose, which the flow solves: no current configuration is given);
  then the round trip of every later pose (write, solve, answer read) in ms: median, p90,
  p99, max. Every answer is judged by FK of the returned joints (0.1 mm, 0.1 deg full
  angle), not by the success the stream reports; ``largest_step_rad`` is the largest joint
  change between consecutive answers.
- ``in-process``: ``IKSolver.track`` on the same waypoints in this process, one call a
  pose from the previous answer: what the pipe, the parsing and the formatting add to.

Goal (issue 34): at most 1 ms per pose after start-up.

    python bench/stream.py [--quick] [--poses N] [--formats csv json] [--threads T] [--model NAME|FILE]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import common  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
GOAL_MS = 1.0


def _exact(robot, joints, targets) -> np.ndarray:
    from tinode.pose import pose_errors

    pos, rot = pose_errors(targets.reshape(-1, robot.n_ee, 7), robot.fk(joints))
    return (pos.max(-1) <= 0.1) & (rot.max(-1) <= 0.1) & robot.within_limits(joints)


def _lines(fmt: str, robot, targets) -> tuple[str | None, list[str]]:
    """(header or None, one line per pose) of a format."""
    from tinode.csvfiles import pose_columns

    if fmt == "csv":
        header = ",".join(pose_columns(robot.ee_links, robot.n_ee > 1))
        return header, [",".join(repr(v) for v in t.tolist()) for t in targets]
    return None, [json.dumps({"pose": t.tolist()}) for t in targets]


def _joints(fmt: str, answer: str, dof: int) -> list[float]:
    if fmt == "csv":
        return [float(v) for v in answer.split(",")[:dof]]
    return json.loads(answer)["joints"]


def _stream(fmt: str, model: str, robot, targets, threads: int | None = None) -> dict:
    header, lines = _lines(fmt, robot, targets)
    env = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0"}
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "tinode.cli", "track", "--model", model, "--seed", "0",
                             *(() if threads is None else ("--threads", str(threads)))],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO, env=env)
    send, read = proc.stdin, proc.stdout

    def ask(line: str) -> str:
        send.write(line.encode() + b"\n")
        send.flush()
        answer = read.readline()
        if not answer:
            raise SystemExit(f"tinode track ended early: {proc.stderr.read().decode()[-2000:]}")
        return answer.decode().rstrip("\n")

    if header is not None:
        send.write(header.encode() + b"\n")
        send.flush()
        answer_header = read.readline().decode().rstrip("\n")
        assert answer_header.split(",")[:robot.dof] == list(robot.joint_names), answer_header
    joints = [_joints(fmt, ask(lines[0]), robot.dof)]
    startup = time.perf_counter() - t0
    times = []
    for line in lines[1:]:
        t = time.perf_counter()
        answer = ask(line)
        times.append(time.perf_counter() - t)
        joints.append(_joints(fmt, answer, robot.dof))
    send.close()
    code = proc.wait(timeout=120)
    stderr = proc.stderr.read().decode()
    if code != 0:
        raise SystemExit(f"tinode track exited {code}: {stderr[-2000:]}")
    ready = next((float(w.split()[0]) for w in stderr.split("ready after ")[1:2]), None)
    joints = np.array(joints)
    ok = _exact(robot, joints, targets)
    ms = 1000 * np.array(times)
    return {"format": fmt, "threads": threads, "poses": len(targets), "startup_s": startup, "ready_s": ready,
            "median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()), "failures": int((~ok).sum()),
            "largest_step_rad": float(np.abs(np.diff(joints, axis=0)).max())}


def _in_process(model, targets) -> dict:
    from tinode.solver import IKSolver

    solver = IKSolver(model)
    robot = solver.robot
    q = solver.solve(targets[:1], n=1, seed=0).joints[0, 0]
    solver.track(targets[1:2], q[None])            # the tracking launch compiled before the clock
    joints, times = [q], []
    for w in range(1, len(targets)):
        t = time.perf_counter()
        res = solver.track(targets[w:w + 1], q[None])
        times.append(time.perf_counter() - t)
        q = res.joints[0, 0]
        joints.append(q)
    joints = np.array(joints)
    ok = _exact(robot, joints, targets)
    ms = 1000 * np.array(times)
    return {"format": "in-process IKSolver.track", "poses": len(targets), "median_ms": float(np.median(ms)),
            "p90_ms": float(np.percentile(ms, 90)), "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
            "failures": int((~ok).sum()), "largest_step_rad": float(np.abs(np.diff(joints, axis=0)).max())}


def main() -> None:
    import tinode
    from tinode.pathspec import load_spec

    ap = common.parser(__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=None, help="poses of the circle per stream [default: 1000, --quick 100]")
    ap.add_argument("--formats", nargs="*", default=["csv", "json"], choices=["csv", "json"])
    ap.add_argument("--threads", type=int, default=None, help="`tinode track --threads` [default: its own, all cores]")
    ap.add_argument("--model", default="panda", help="a built-in name or a .tinode file (its robot must fit the circle)")
    args = ap.parse_args()
    model = tinode.load_model(args.model)
    spec = load_spec(REPO / "examples" / "panda_circle.toml", model.ee_links)
    targets = spec.targets.reshape(spec.waypoints, -1)
    targets = targets[:args.poses or (100 if args.quick else len(targets))]
    rows = [_stream(fmt, str(args.model), model.robot, targets, args.threads) for fmt in args.formats]
    rows.append(_in_process(model, targets))
    goals = [{"goal": f"stream ({r['format']}) at most {GOAL_MS} ms per pose after start-up", "measured": r["median_ms"],
              "met": r["median_ms"] <= GOAL_MS and r["failures"] == 0} for r in rows if "startup_s" in r]
    common.report("stream", args, rows,
                  [("format", "through"), "threads", "poses", ("startup_s", "start-up s"), ("median_ms", "median ms"),
                   ("p90_ms", "p90 ms"), ("p99_ms", "p99 ms"), ("max_ms", "max ms"), "failures",
                   ("largest_step_rad", "largest step rad")],
                  title=f"tinode track through a pipe: the Panda circle, {len(targets)} poses, one at a time",
                  goals=goals, model=str(model.path))
    common.print_goals(goals)


if __name__ == "__main__":
    main()
