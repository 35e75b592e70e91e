"""bench/fk.py keeps working: its --quick run writes the rows it promises and its numpy FK agrees."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench import common  # noqa: E402
from bench.fk import QUICK_SIZES, QUICK_YOURDFPY_SUBSET, NumpyFK  # noqa: E402
from tinode import load_robot  # noqa: E402


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "fk.json"
    env = dict(os.environ, TINODE_ARCH="cpu")
    proc = subprocess.run([sys.executable, str(REPO / "bench" / "fk.py"), "--quick", "--json", str(out)],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(out.read_text()), proc.stdout


@pytest.mark.bench
def test_quick_run_has_every_row(quick_run):
    payload, _ = quick_run
    rows = payload["rows"]
    expected = {(impl, dtype, what, n) for n in QUICK_SIZES for impl, dtype, what in [
        ("tinode", "float32", "fk"), ("tinode", "float64", "fk"), ("tinode", "float32", "fk+jacobian"),
        ("tinode", "float64", "fk+jacobian"), ("tinode", "float64", "fk+jacobian out="),
        ("numpy", "float64", "fk"), ("yourdfpy loop", "float64", "fk")]}
    assert {(r["impl"], r["dtype"], r["what"], r["n"]) for r in rows} == expected
    for r in rows:
        assert r["best_ms"] > 0 and r["median_ms"] >= r["best_ms"]
        assert r["configs_per_s"] == pytest.approx(r["n"] / (r["best_ms"] / 1e3))
    ydf = {r["n"]: r for r in rows if r["impl"] == "yourdfpy loop"}
    for n, r in ydf.items():
        assert r["timed_n"] == min(n, QUICK_YOURDFPY_SUBSET)
        assert r["extrapolated"] == (n > QUICK_YOURDFPY_SUBSET)
        assert r["vs_yourdfpy"] == pytest.approx(1.0)
    # Each ratio is the yourdfpy time of the same batch size over the row's time.
    for r in rows:
        assert r["vs_yourdfpy"] == pytest.approx(ydf[r["n"]]["best_ms"] / r["best_ms"])


@pytest.mark.bench
def test_quick_run_numpy_agreed_with_tinode(quick_run):
    payload, _ = quick_run
    assert payload["numpy_agrees"] is True
    pairs = {(c["pair"], c["n"]): c for c in payload["agreement"]}
    for n in QUICK_SIZES:
        check = pairs[("numpy vs tinode float64", n)]
        assert check["max_pos_mm"] <= 1e-6 and check["max_rot_deg"] <= 1e-6
        ydf = pairs[("yourdfpy vs numpy", min(n, QUICK_YOURDFPY_SUBSET))]
        assert ydf["max_pos_mm"] <= 1e-6 and ydf["max_rot_deg"] <= 1e-6
        # float32 is close, yet not float64-close: the comparison does look at the numbers.
        f32 = pairs[("tinode float32 vs float64", n)]
        assert 1e-7 < f32["max_pos_mm"] < 1e-2


@pytest.mark.bench
def test_quick_run_reports_first_calls_and_run_info(quick_run):
    payload, stdout = quick_run
    first = {r["variant"]: r for r in payload["first_calls"]}
    assert len(first) == 4
    for name, r in first.items():
        assert r["cold_ms"] > 0 and r["cached_ms"] > 0
        if name.startswith("fk"):
            assert r["compile_ms"] > r["steady_ms"] > 0
    machine = payload["machine"]
    assert machine["cores"] >= 1 and machine["cpu"] and machine["taichi_arch"] == "cpu"
    assert machine["taichi"] and machine["numpy"]
    assert payload["date"][:4].isdigit() and "bench/fk.py --quick" in payload["command"]
    assert "| implementation | dtype | what |" in stdout


@pytest.mark.parametrize("name", ["planar3", "tocabi"])
def test_numpy_fk_matches_yourdfpy_on_other_robots(name, rng):
    robot = load_robot(name)
    ee = robot.ee_links[0]
    npfk = NumpyFK(robot.urdf_text, robot.base, ee)
    sub = load_robot(name, ee=ee)  # the joints on this end effector's path only
    q = sub.uniform(20, rng)
    cols = [sub.joint_names.index(n) for n in npfk.joint_names]
    T = common.yourdfpy_transforms(common.load_yourdfpy(robot.urdf_text), sub.joint_names, q, ee, robot.base)
    got = npfk(q[:, cols])
    np.testing.assert_allclose(got[:, :3], T[:, :3, 3], atol=1e-12)
    R = T[:, :3, :3]
    w, x, y, z = got[:, 3:].T
    # The quaternion's rotation matrix, written out here rather than taken from tinode.pose.
    Rq = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)
    np.testing.assert_allclose(Rq, R, atol=1e-12)


def test_markdown_table_and_json_writer(tmp_path):
    table = common.markdown_table([{"a": 1.5, "b": None}, {"a": 12345.0, "b": True}], ["a", ("b", "B!")])
    assert table.splitlines() == ["| a | B! |", "| --- | --- |", "| 1.5 | - |", "| 12,345 | yes |"]
    path = tmp_path / "x.json"
    common.write_json(path, {"v": np.float64(2.5), "arr": np.arange(3)})
    assert json.loads(path.read_text()) == {"v": 2.5, "arr": [0, 1, 2]}
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]  # no temporary file left behind


def test_time_call_times_the_first_call_apart_and_shortens_long_ones():
    calls = []

    def fn():
        calls.append(len(calls))
        return len(calls)

    t = common.time_call(fn, repeats=4, warmup=2, long_call_s=float("inf"))
    assert len(calls) == 6 and t.result == 6 and t.repeats == 4
    assert t.first is not None and t.best == min(t.times) <= t.median
    calls.clear()
    t = common.time_call(fn, repeats=4, long_call_s=0.0)  # every first call counts as long
    assert len(calls) == 2 and t.repeats == 1 and t.result == 2
    calls.clear()
    t = common.time_call(fn, repeats=3, warmup=0)
    assert len(calls) == 3 and t.first is None
