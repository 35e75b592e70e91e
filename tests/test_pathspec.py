"""Path specs: waypoint geometry, the continuity rule, and one-line errors for bad specs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tinode import TinodeError
from tinode.trajectory import is_continuous, joint_motion, largest_step
from tinode.pathspec import load_spec

PANDA_CIRCLE = """waypoints = 1000
[[circle]]
center = [0.5545, 0.0, 0.4745]
radius = 0.15
normal = [1.0, 0.0, 0.0]
start = [0.0, 0.0, 1.0]
orientation = [0.0, 1.0, 0.0, 0.0]
"""


def _spec(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_circle_waypoints(tmp_path):
    spec = load_spec(_spec(tmp_path, PANDA_CIRCLE), ["panda_hand"])
    assert spec.closed and spec.targets.shape == (1000, 1, 7)
    p = spec.targets[:, 0, :3]
    np.testing.assert_allclose(np.linalg.norm(p - [0.5545, 0, 0.4745], axis=1), 0.15, atol=1e-12)
    np.testing.assert_allclose(p[:, 0], 0.5545, atol=1e-12)            # in the y-z plane
    np.testing.assert_allclose(p[0], [0.5545, 0, 0.4745 + 0.15], atol=1e-12)  # starts along 'start'
    # v = normal x u = x × z = -y: a quarter turn later the point is at -y.
    np.testing.assert_allclose(p[250], [0.5545, -0.15, 0.4745], atol=1e-12)
    np.testing.assert_allclose(spec.targets[:, 0, 3:], [[0, 1, 0, 0]] * 1000)
    # The same circle at another count: every tenth waypoint of the full one.
    coarse = load_spec(_spec(tmp_path, PANDA_CIRCLE), ["panda_hand"], waypoints=100)
    assert coarse.targets.shape == (100, 1, 7) and coarse.closed
    np.testing.assert_allclose(coarse.targets, spec.targets[::10], atol=1e-12)


def test_start_is_projected_onto_the_plane(tmp_path):
    text = PANDA_CIRCLE.replace("start = [0.0, 0.0, 1.0]", "start = [5.0, 0.0, 2.0]")
    p = load_spec(_spec(tmp_path, text), ["panda_hand"]).targets[0, 0, :3]
    np.testing.assert_allclose(p, [0.5545, 0, 0.4745 + 0.15], atol=1e-12)


def test_line_includes_both_ends_and_is_open(tmp_path):
    text = """waypoints = 5
[[line]]
start = [0.4, -0.2, 0.5]
end = [0.4, 0.2, 0.5]
orientation = [0, 2, 0, 0]
"""
    spec = load_spec(_spec(tmp_path, text), ["hand"])
    assert not spec.closed
    np.testing.assert_allclose(spec.targets[:, 0, 1], [-0.2, -0.1, 0, 0.1, 0.2], atol=1e-15)
    np.testing.assert_allclose(spec.targets[0, 0, 3:], [0, 1, 0, 0])  # normalized


def test_dual_arm_json_and_ee_keys(tmp_path):
    doc = {"waypoints": 8, "circle": [
        {"ee": "R", "center": [0.7, -0.3, 0.5], "radius": 0.15, "normal": [0, -1, 0], "start": [-1, 0, 0],
         "orientation": [0.5, 0.5, 0.5, -0.5]},
        {"ee": "L", "center": [0.7, 0.3, 0.5], "radius": 0.15, "normal": [0, -1, 0], "start": [1, 0, 0],
         "orientation": [-0.5, 0.5, 0.5, 0.5]}]}
    spec = load_spec(_spec(tmp_path, json.dumps(doc), "dual.json"), ["L", "R"])
    np.testing.assert_allclose(spec.targets[0, :, :3], [[0.85, 0.3, 0.5], [0.55, -0.3, 0.5]], atol=1e-12)


@pytest.mark.parametrize("edit,needles", [
    (lambda t: t.replace("radius = 0.15\n", ""), ["circle[0]", "'radius'"]),
    (lambda t: t.replace("radius = 0.15", "radius = 0"), ["'radius' must be > 0"]),
    (lambda t: t.replace("radius = 0.15", "radius = -1.0"), ["'radius' must be > 0"]),
    (lambda t: t.replace("[0.0, 1.0, 0.0, 0.0]", "[0, 0, 0, 0]"), ["'orientation'", "zero quaternion"]),
    (lambda t: t.replace("[0.0, 1.0, 0.0, 0.0]", "[nan, 1, 0, 0]"), ["'orientation'", "non-finite"]),
    (lambda t: t.replace("waypoints = 1000", "waypoints = 1"), ["'waypoints' must be at least 2"]),
    (lambda t: t.replace("waypoints = 1000\n", ""), ["missing key 'waypoints'"]),
    (lambda t: t + "\n[[circle]]\n" + t.split("[[circle]]\n")[1], ["2 shape(s)", "1 end effector"]),
    (lambda t: t.replace("[[circle]]", "[[spiral]]"), ["unknown shape or key 'spiral'"]),
    (lambda t: t.replace("radius = 0.15", "radius = 0.15\ncolour = 3"), ["unknown key 'colour'"]),
    (lambda t: t.replace("normal = [1.0, 0.0, 0.0]", "normal = [0.0, 0.0, 1.0]"), ["parallel"]),
    (lambda t: t.replace("waypoints = 1000", "waypoints = = 3"), ["not valid TOML"]),
])
def test_bad_specs_name_the_key(tmp_path, edit, needles):
    path = _spec(tmp_path, edit(PANDA_CIRCLE))
    with pytest.raises(TinodeError) as info:
        load_spec(path, ["panda_hand"])
    message = str(info.value)
    assert "\n" not in message and "spec.toml" in message
    for needle in needles:
        assert needle in message


def _ramp(n, jump_at=None, jump=0.0, per_step=0.01):
    traj = np.zeros((n, 3))
    traj[:, 1] = per_step * np.arange(n)
    if jump_at is not None:
        traj[jump_at:, 2] += jump
    return traj


def test_continuity_threshold():
    assert not is_continuous(_ramp(50, 20, 0.11), 0.1, closed=False)
    assert is_continuous(_ramp(50, 20, 0.09), 0.1, closed=False)
    assert largest_step(_ramp(50, 20, 0.11), closed=False) == pytest.approx(0.11)


def test_closing_segment_checked_on_closed_paths_only():
    # An open ramp ending 0.49 rad from its start: fine open, a jump when closed.
    traj = _ramp(50)
    assert is_continuous(traj, 0.1, closed=False)
    assert not is_continuous(traj, 0.1, closed=True)
    loop = np.stack([0.05 * np.cos(np.linspace(0, 2 * np.pi, 60, endpoint=False)),
                     0.05 * np.sin(np.linspace(0, 2 * np.pi, 60, endpoint=False))], axis=1)
    assert is_continuous(loop, 0.1, closed=True)


def test_joint_motion_counts_every_segment():
    traj = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0]])
    assert joint_motion(traj, closed=False) == pytest.approx(5.0)
    assert joint_motion(traj, closed=True) == pytest.approx(10.0)
    batch = np.stack([traj, 2 * traj])
    np.testing.assert_allclose(joint_motion(batch, closed=False), [5.0, 10.0])
