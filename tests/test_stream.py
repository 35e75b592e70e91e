"""`tinode track`: poses in line by line through a pipe, each answer out before the next pose goes in.

The process is driven as a C++ or ROS node would: one `tinode track` kept open, a pose
written, its answer read, then the next. A missing flush would hang the read (the test
fails on its timeout). Every answer is checked by yourdfpy's FK of the returned joints,
not by the success the stream reports, and each step along the path must be small.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest

from conftest import REPO
from reference import independent_errors

PANDA_JOINTS = [f"panda_joint{k}" for k in range(1, 8)]
POSE_HEADER = "x,y,z,qw,qx,qy,qz"
# Start-up (imports, Taichi, the model, the kernels' warm-up) on a loaded 2-core machine.
FIRST_ANSWER_S = 240
ANSWER_S = 60


def _joint_circle(n: int) -> np.ndarray:
    """(n, 7) a smooth loop in joint space about a Panda configuration away from the limits:
    consecutive configurations 2 pi 0.3 / n rad apart at most, so their poses trace a closed curve."""
    q0 = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])
    u = np.array([0.3, 0.2, 0.1, 0.2, 0.2, 0.1, 0.1])
    v = np.array([0.1, -0.2, 0.2, 0.1, -0.1, 0.2, 0.2])
    theta = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return q0 + np.cos(theta)[:, None] * u + np.sin(theta)[:, None] * v


@pytest.fixture(scope="module")
def path():
    import tinode

    robot = tinode.load_robot("panda")
    q = _joint_circle(200)[:40]                      # 40 poses, 0.01 rad apart at most
    return robot, q, robot.fk(q)[:, 0]


class Stream:
    """A `tinode track` process: write one line, read one answer line (with a timeout)."""

    def __init__(self, *args, env=None):
        self.proc = subprocess.Popen([sys.executable, "-m", "tinode.cli", "track", *args], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1,
                                     cwd=REPO, env=env or {**os.environ, "TINODE_ARCH": "cpu"})
        self.lines: queue.Queue = queue.Queue()
        self.stderr: list[str] = []
        threading.Thread(target=self._pump, args=(self.proc.stdout, self.lines), daemon=True).start()
        self.drain = threading.Thread(target=self._drain, daemon=True)
        self.drain.start()
        self.first = True

    @staticmethod
    def _pump(stream, lines):
        for line in stream:
            lines.put(line)
        lines.put(None)

    def _drain(self):
        for line in self.proc.stderr:
            self.stderr.append(line)

    def send(self, text: str) -> None:
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()

    def read(self) -> str:
        try:
            line = self.lines.get(timeout=FIRST_ANSWER_S if self.first else ANSWER_S)
        except queue.Empty:
            self.proc.kill()
            pytest.fail(f"no answer within the timeout (not flushed?); stderr: {''.join(self.stderr)[-2000:]}")
        self.first = False
        assert line is not None, f"the stream ended early; stderr: {''.join(self.stderr)[-2000:]}"
        return line.rstrip("\n")

    def ask(self, text: str) -> str:
        self.send(text)
        return self.read()

    def close(self) -> tuple[int, list]:
        """Close stdin (EOF): the exit code and whatever stdout still said."""
        self.proc.stdin.close()
        code = self.proc.wait(timeout=ANSWER_S)
        self.drain.join(timeout=ANSWER_S)
        rest = []
        while (line := self.lines.get(timeout=ANSWER_S)) is not None:
            rest.append(line)
        return code, rest

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def _csv(values) -> str:
    return ",".join(repr(float(v)) for v in values)


def _check_path(robot, joints: np.ndarray, poses: np.ndarray) -> None:
    """Every answer exact by yourdfpy's FK and within the limits; every step at most 0.05 rad."""
    pos, rot = independent_errors(REPO / "robots" / "panda.urdf", robot, joints[:, None], poses)
    assert (pos <= 0.1).all() and (rot <= 0.1).all(), (pos.max(), rot.max())
    assert robot.within_limits(joints).all()
    assert np.abs(np.diff(joints, axis=0)).max() <= 0.05


def test_csv_stream_answers_each_pose_before_the_next_and_survives_malformed_lines(path):
    robot, q, poses = path
    # A user's environment, without ENABLE_TAICHI_HEADER_PRINT: nothing Taichi prints may reach stdout.
    env = {k: v for k, v in os.environ.items() if k != "ENABLE_TAICHI_HEADER_PRINT"}
    stream = Stream("--seed", "0", env={**env, "TINODE_ARCH": "cpu"})
    try:
        stream.send(",".join(PANDA_JOINTS) + "," + POSE_HEADER)
        header = stream.read().split(",")
        assert header == [*PANDA_JOINTS, "pos_err_mm", "rot_err_deg", "success", "error"]
        bad = {12: "1,2,3",                                               # too few fields
               20: "," * 7 + "0.5,0.1,abc,1,0,0,0",                      # not a number
               25: "," * 7 + "nan,0.1,0.5,1,0,0,0",                      # NaN
               30: "," * 7 + "0.5,0.1,0.5,0,0,0,0"}                      # zero quaternion
        joints, answered, errors = [], [], {}
        for i, pose in enumerate(poses):
            if i in bad:
                row = stream.ask(bad[i]).split(",")
                assert len(row) == len(header), row                   # one field per column, whatever the message
                assert row[:9] == [""] * 9 and row[9] == "0" and row[10].startswith("line "), row
                errors[i] = row[10]
            # The first row and one in the middle carry the current configuration; the rest
            # leave the joint cells empty and are tracked from the previous answer.
            current = _csv(q[i]) if i in (0, 17) else "," * 6
            row = stream.ask(current + "," + _csv(pose)).split(",")
            assert len(row) == len(header) and row[-1] == "" and row[9] == "1", row
            joints.append([float(v) for v in row[:7]])
            answered.append(i)
        code, rest = stream.close()
    finally:
        stream.kill()
    assert code == 0 and rest == []
    joints = np.array(joints)
    _check_path(robot, joints, poses[answered])
    # From the given configuration the answer stays there (it is already exact).
    assert np.abs(joints[0] - q[0]).max() < 1e-6
    assert "not a number" in errors[20] and "not finite" in errors[25] and "zero quaternion" in errors[30]
    assert "fields" in errors[12]
    stderr = "".join(stream.stderr)
    assert "Traceback" not in stderr
    for message in errors.values():                              # each error on stderr too
        assert f"error: {message.replace(';', ',')}" in stderr


def test_json_lines_track_from_the_flow_echo_ids_and_ctrl_c_exits_130(path):
    robot, q, poses = path
    stream = Stream()
    try:
        answers, bad = [], {}
        for i, pose in enumerate(poses[:25]):
            if i == 5:
                bad["json"] = json.loads(stream.ask('{"pose": [0.5, 0.1'))
            if i == 10:
                bad["count"] = json.loads(stream.ask(json.dumps({"pose": pose[:6].tolist(), "id": "short"})))
            if i == 15:
                bad["quat"] = json.loads(stream.ask(json.dumps({"pose": [0.5, 0.1, 0.5, 0, 0, 0, 0]})))
            # The first pose has no current configuration: the flow solves it, later ones are tracked.
            answer = json.loads(stream.ask(json.dumps({"pose": pose.tolist(), "id": i})))
            assert answer["success"] is True and answer["id"] == i and "error" not in answer, answer
            answers.append(answer["joints"])
        stream.proc.send_signal(signal.SIGINT)
        code = stream.proc.wait(timeout=ANSWER_S)
    finally:
        stream.kill()
    assert code == 130
    assert "Traceback" not in "".join(stream.stderr)
    _check_path(robot, np.array(answers), poses[:25])
    assert bad["json"]["success"] is False and "not JSON" in bad["json"]["error"]
    assert bad["count"]["id"] == "short" and "6 values, expected 7" in bad["count"]["error"]
    assert "zero quaternion" in bad["quat"]["error"]
    assert all(b["line"] > 0 for b in bad.values())


def _robot():
    import tinode

    return tinode.load_robot("panda")


def test_the_csv_header_is_checked_once_and_rows_one_by_one():
    from tinode.cli.track import BadLine, CsvStream
    from tinode.errors import TinodeError

    robot = _robot()
    with pytest.raises(TinodeError, match="missing pose column 'qz'"):
        CsvStream(robot, False, "x,y,z,qw,qx,qy", 1)
    with pytest.raises(TinodeError, match="joint column 'panda_joint7' missing"):
        CsvStream(robot, False, POSE_HEADER + "," + ",".join(PANDA_JOINTS[:6]), 1)
    with pytest.raises(TinodeError, match="unknown column 'w'"):
        CsvStream(robot, False, POSE_HEADER + ",w", 1)
    with pytest.raises(TinodeError, match="duplicate column 'x'"):
        CsvStream(robot, False, POSE_HEADER + ",x", 1)
    # Columns in any order, the quaternion normalized later by the solver; empty joints: no current.
    stream = CsvStream(robot, True, "qx,qy,qz,qw,x,y,z," + ",".join(PANDA_JOINTS), 3)
    pose, current, _ = stream.parse("0,1,0,0,0.5,0.1,0.4" + "," * 7, 4)
    assert pose.tolist() == [0.5, 0.1, 0.4, 0, 0, 1, 0] and current is None
    pose, current, _ = stream.parse("0,1,0,0,0.5,0.1,0.4," + ",".join(["0.1"] * 7), 5)
    assert current.tolist() == [0.1] * 7
    with pytest.raises(BadLine, match="column 'panda_joint2' is empty"):
        stream.parse("0,1,0,0,0.5,0.1,0.4,0.1" + "," * 6, 6)
    with pytest.raises(BadLine, match="column 'panda_joint1': 'inf' is not finite"):
        stream.parse("0,1,0,0,0.5,0.1,0.4,inf" + ",0" * 6, 6)
    assert stream.header.endswith("pos_err_mm,rot_err_deg,success,clearance_mm,free,error")
    # An error row has one field per column and its message no separator or quote.
    row = stream.error(6, 'line 6: a, "b"', None)
    assert row.split(",")[-1] == "line 6: a; 'b'" and len(row.split(",")) == len(stream.header.split(","))


def test_json_lines_are_checked_one_by_one():
    from tinode.cli.track import BadLine, JsonStream

    stream = JsonStream(_robot(), False)
    pose, current, key = stream.parse('{"pose": [[0.5, 0.1, 0.4, 1, 0, 0, 0]], "current": null, "id": [1]}', 1)
    assert pose.tolist() == [0.5, 0.1, 0.4, 1, 0, 0, 0] and current is None and key == [1]
    for text, message in [('[1, 2]', "expected a JSON object"), ('{"pose": [1]', "not JSON"),
                          ('{"current": []}', 'no "pose"'), ('{"pose": [0.5, 0.1, 0.4, true, 0, 0, 0]}', "not a number"),
                          ('{"pose": [0.5, 0.1, 0.4, NaN, 0, 0, 0]}', "not finite"),
                          ('{"pose": [0.5, 0.1, 0.4, 1, 0, 0, 0], "current": [0, 0]}', "current: 2 values"),
                          ('{"pose": [0.5, 0.1, 0.4, 1, 0, 0, 0], "seed": 1}', "unknown key 'seed'")]:
        with pytest.raises(BadLine, match=message):
            stream.parse(text, 2)
    answer = json.loads(stream.answer(3, np.zeros(7), 0.01, 0.02, True, None, None, "a"))
    assert answer == {"joints": [0.0] * 7, "pos_err_mm": 0.01, "rot_err_deg": 0.02, "success": True, "line": 3,
                      "id": "a"}


@pytest.mark.bench
def test_bench_stream_quick_runs(tmp_path):
    """bench/stream.py keeps working (its --quick mode, cut to one format and 20 poses)."""
    out = tmp_path / "stream.json"
    proc = subprocess.run([sys.executable, str(REPO / "bench" / "stream.py"), "--quick", "--poses", "20",
                           "--formats", "json", "--json", str(out)], capture_output=True, text=True, timeout=600,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads(out.read_text())
    assert data["quick"] is True and data["machine"] and data["command"]
    formats = [r["format"] for r in data["rows"]]
    assert formats == ["json", "in-process IKSolver.track"]
    assert all(r["failures"] == 0 and r["median_ms"] > 0 and r["largest_step_rad"] <= 0.05 for r in data["rows"])
    assert len(data["goals"]) == 1
