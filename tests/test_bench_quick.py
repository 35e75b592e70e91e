"""bench/solve.py, bench/path.py and bench/report.py keep working: their --quick runs report exact rates
that an independent FK, recomputed here from the joints they saved, confirms; and the report names every
table's machine, date and command."""

from __future__ import annotations

import importlib.util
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
from bench.fk import NumpyFK  # noqa: E402
from tinode import load_robot, robots  # noqa: E402

ENV = dict(os.environ, TINODE_ARCH="cpu", OMP_NUM_THREADS="1", MPLBACKEND="Agg")


def _model(name: str, tmp_path_factory) -> str:
    """The built-in model when one ships, else a tiny one trained here (200 steps, width 64)."""
    if robots.builtin(name).model_path is not None:
        return name
    out = tmp_path_factory.mktemp("models") / f"{name}-tiny.tinode"
    proc = subprocess.run([sys.executable, "-m", "tinode.cli", "train", name, "--steps", "200", "--width", "64",
                           "--threads", "1", "--val-every", "0", "-o", str(out)],
                          cwd=REPO, env=ENV, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return str(out)


def _run(script: str, *args, timeout: int = 120) -> str:
    proc = subprocess.run([sys.executable, str(REPO / "bench" / script), "--quick", *map(str, args)],
                          cwd=REPO, env=ENV, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return proc.stdout


@pytest.fixture(scope="module")
def solve_run(tmp_path_factory):
    model = _model("panda", tmp_path_factory)
    out = tmp_path_factory.mktemp("solve")
    stdout = _run("solve.py", "--model", model, "--json", out / "solve.json", "--joints", out / "solve.npz")
    return json.loads((out / "solve.json").read_text()), np.load(out / "solve.npz"), stdout, out / "solve.json"


@pytest.fixture(scope="module")
def path_run(tmp_path_factory):
    panda, tocabi = _model("panda", tmp_path_factory), _model("tocabi", tmp_path_factory)
    out = tmp_path_factory.mktemp("path")
    stdout = _run("path.py", "--model", panda, "--tocabi-model", tocabi, "--json", out / "path.json",
                  "--joints", out / "path.npz")
    return json.loads((out / "path.json").read_text()), np.load(out / "path.npz"), stdout, out / "path.json"


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of (N, 4) unit quaternions w, x, y, z, written out here."""
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def independent_exact(robot, targets: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """(m,) exact flags by bench.fk.NumpyFK (not yourdfpy's FK, not tinode's kernel), the rotation angle
    from the trace, and the limits as the URDF states them: 0.1 mm, 0.1 deg, within limits."""
    urdf = common.load_yourdfpy(robot.urdf_text)
    limits = {j.name: (j.limit.lower, j.limit.upper) for j in urdf.robot.joints if j.type == "revolute"}
    lo = np.array([limits[n][0] for n in robot.joint_names])
    hi = np.array([limits[n][1] for n in robot.joint_names])
    targets = targets.reshape(len(targets), robot.n_ee, 7)
    finite = np.isfinite(joints).all(axis=1)
    q = np.where(finite[:, None], joints, 0.0)
    ok = finite & np.all((q >= lo - 1e-9) & (q <= hi + 1e-9), axis=1)
    for e, ee in enumerate(robot.ee_links):
        fk = NumpyFK(robot.urdf_text, robot.base, ee)
        reached = fk(q[:, [robot.joint_names.index(n) for n in fk.joint_names]])
        pos_mm = 1000 * np.linalg.norm(reached[:, :3] - targets[:, e, :3], axis=1)
        Rt = _quat_matrix(targets[:, e, 3:] / np.linalg.norm(targets[:, e, 3:], axis=1, keepdims=True))
        cos = np.clip((np.einsum("nij,nij->n", Rt, _quat_matrix(reached[:, 3:])) - 1) / 2, -1, 1)
        ok &= (pos_mm <= 0.1) & (np.degrees(np.arccos(cos)) <= 0.1)
    return ok


@pytest.mark.bench
def test_solve_quick_rates_are_the_independent_rates(solve_run):
    payload, saved, stdout, _ = solve_run
    panda = load_robot("panda")
    targets = saved["targets"]
    assert targets.shape == (payload["rows"][0]["targets"], 7)
    records = {r["id"]: r for key in ("rows", "raw", "diversity", "budget") for r in payload[key] if "id" in r}
    solvers = {r["solver"] for r in payload["rows"]}
    assert {"tinode", "trac-ik", "klampt", "pytorch-kinematics", "pinocchio"} - {s["solver"] for s in
                                                                                  payload["skipped"]} <= solvers
    assert len(records) >= 8
    for row_id, r in records.items():
        joints = saved[f"{row_id}/joints"]
        t_idx = saved[f"{row_id}/target_index"]
        exact = independent_exact(panda, targets[t_idx], joints)
        if "checked" in r:
            assert len(joints) == r["checked"]
        assert r["exact_rate"] == exact.mean(), row_id
        np.testing.assert_array_equal(saved[f"{row_id}/exact"], exact)
    by = payload["rows"]
    n1 = next(r for r in by if r["solver"] == "tinode" and r["per_target"] == 1)
    many = next(r for r in by if r["solver"] == "tinode" and r["per_target"] > 1)
    # The many-solutions row is checked on a random subset of its answers, drawn across targets.
    assert many["checked"] < many["solutions"] and len(np.unique(saved[f"{many['id']}/target_index"])) > 1
    assert 0 <= many["own_rate"] <= 1 and many["diversity"] > 0
    assert n1["checked"] == n1["solutions"] == n1["targets"]
    # Raw network output is far from exact with any model trained for minutes, refined output is not.
    assert all(r["exact_rate"] < 0.5 and r["pos_mm_median"] > 0.1 for r in payload["raw"])
    assert n1["exact_rate"] > 0.5
    for r in by:
        assert r["exact_per_s"] == pytest.approx(r["exact_rate"] * r["solutions"] / r["wall_s"])
    assert "| solver | setting |" in stdout and "model: " in stdout
    sizes = [r for r in payload["sizes"] if r["solver"] == "tinode"]
    assert [r["targets"] for r in sizes] == [1, 10]
    for r in sizes:
        assert r["exact_rate"] >= 0.9 and r["checked"] == r["targets"]
        # One timed call with --quick: its phases add up to no more than its wall time.
        assert r["sample_ms"] > 0 and r["refine_ms"] > 0 and r["other_ms"] >= 0
        assert r["sample_ms"] + r["refine_ms"] + r["other_ms"] <= r["median_ms"]
    assert payload["model"]["path"] and payload["machine"]["cpu"] and "bench/solve.py --quick" in payload["command"]


@pytest.mark.bench
def test_path_quick_checks_are_the_independent_checks(path_run):
    payload, saved, stdout, _ = path_run
    checked = [r for r in payload["rows"] if r["checked_exact_rate"] is not None]
    assert {r["robot"] for r in checked} >= {"panda"}
    if importlib.util.find_spec("pytracik") is not None:
        assert any(r["id"] == "trac-ik-panda" for r in checked)
    for r in checked:
        robot = load_robot(r["robot"])
        traj, targets = saved[f"{r['id']}/joints"], saved[f"{r['id']}/targets"]
        assert traj.shape == (r["waypoints"], robot.dof) and targets.shape == (r["waypoints"], 7 * robot.n_ee)
        exact = independent_exact(robot, targets, traj)
        assert r["checked_exact_rate"] == exact.mean(), r["id"]
        # The step rule recomputed: the circle closes, so the last waypoint steps back to the first.
        step = np.abs(np.diff(np.vstack([traj, traj[:1]]), axis=0)).max()
        assert r["checked_largest_step"] == pytest.approx(step, abs=1e-12)
        assert r["checked_accepted"] == bool(exact.all() and step <= payload["max_step"])
        if r["method"] == "tinode plan_path":
            # plan_path accepted it, so both checks must agree, and its own step figure too.
            assert r["checked_accepted"] and r["largest_step"] == pytest.approx(step, abs=1e-12)
    for r in payload["rows"]:
        if r["method"] == "tinode plan_path":
            # Every candidate is accepted or rejected for a reason (both reasons counted once).
            assert r["accepted"] + r["rejected_error"] + r["rejected_step"] - r["rejected_both"] == r["candidates"]
            assert 0 <= r["raw_continuous_frac"] <= 1 and r["time_s"] > 0
            assert r["found"] == (r["checked_exact_rate"] is not None)
    assert "| robot | method |" in stdout and "goal: " in stdout


@pytest.mark.bench
def test_report_names_every_tables_machine_date_and_command(solve_run, path_run, tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    payloads = []
    for payload, _, _, json_path in (solve_run, path_run):
        (results / json_path.name).write_text(json_path.read_text())
        payloads.append(payload)
    out = tmp_path / "docs" / "RESULTS.md"
    proc = subprocess.run([sys.executable, str(REPO / "bench" / "report.py"), "--results", str(results),
                           "-o", str(out)], cwd=REPO, env=ENV, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = out.read_text()
    sections = text.split("\n## ")
    for payload in payloads:
        section = next(s for s in sections if f"`{payload['benchmark']}.json`" in s.splitlines()[0])
        tables = section.count("\n### ")
        assert tables >= 2
        # Each table carries its run's provenance line.
        for needle in (payload["date"], f"`{payload['command']}`", payload["machine"]["cpu"]):
            assert section.count(needle) >= tables, needle
    assert "quoted, not measured here" in text and "4.39 mm" in text and "IKFlow" in text
    png = tmp_path / "docs" / "img" / "solve_budget.png"
    if importlib.util.find_spec("matplotlib") is None:
        assert not png.exists() and "no plots" in proc.stderr and "](img/" not in text
    else:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert "](img/solve_budget.png)" in text


def test_report_renders_result_files_from_before_starts_like_new_ones(tmp_path):
    """bench/results/ keeps files that say "seeds" for start configurations; they render as new files do."""
    from bench import report

    def payload(old: bool) -> dict:
        s, spt, conv = (("seeds", "seeds_per_target", "taichi_conv_us_per_seed") if old
                        else ("starts", "starts_per_target", "taichi_conv_us_per_start"))
        words = "seeds/solution 1.0, max seeds 2" if old else "starts/solution 1.0, max starts 2"
        return {"benchmark": "controls", "machine": {"cpu": "cpu"}, "date": "today", "command": "python x.py",
                "seed": 3, "rows": [{"control": "plain", "seed": 3, s: 12, spt: 1.5, "setting": words}],
                "convergence": [{"robot": "panda", s: "near 3 deg", "<=1": 0.5, conv: 2.0}]}

    texts = []
    for name, old in (("old", True), ("new", False)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "controls.json").write_text(json.dumps(payload(old)))
        kept = report.load_results(tmp_path / name)
        assert kept[0][1] == payload(False)  # RNG seeds ("seed") keep their name
        texts.append(report.render(kept, tmp_path / name / "RESULTS.md"))
    assert texts[0] == texts[1] and "| seeds |" not in texts[0] and "max starts 2" in texts[0]

    def keys(value):
        if isinstance(value, dict):
            return set(value) | set().union(*map(keys, value.values()))
        return set().union(*map(keys, value)) if isinstance(value, list) else set()

    for _, stored in report.load_results(common.RESULTS):
        assert not keys(stored) & set(report.OLD_KEYS), stored["benchmark"]
