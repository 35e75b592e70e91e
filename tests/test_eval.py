"""`tinode eval` and tinode.evaluate: the NODE IK protocol's figures, checked against an independent FK."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from conftest import REPO, assert_one_line_error, run_cli
from reference import pose_matrices, yourdfpy_fk
from tinode.evaluate import evaluate, markdown, normalized
from tinode.modelfile import load_model


@pytest.fixture(scope="module")
def report(panda_model):
    return evaluate(panda_model, targets=12, samples=6, seed=3)


def test_raw_errors_are_those_of_an_independent_fk(report, panda_model, tmp_path):
    robot = panda_model.robot
    urdf = tmp_path / "panda.urdf"
    urdf.write_text(robot.urdf_text)
    raw, targets = report["_raw"], report["_targets"]
    assert raw.shape == (12, 6, robot.dof) and targets.shape == (12, 1, 7)
    assert robot.within_limits(raw.reshape(-1, robot.dof)).all()
    reached = yourdfpy_fk(urdf, robot.joint_names, robot.ee_links, robot.base, raw.reshape(-1, robot.dof))
    want = pose_matrices(np.repeat(targets, 6, axis=0))
    pos_mm = 1000 * np.linalg.norm(reached[:, 0, :3, 3] - want[:, 0, :3, 3], axis=1)
    cos = (np.einsum("nij,nij->n", want[:, 0, :3, :3], reached[:, 0, :3, :3]) - 1) / 2
    rot_deg = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    np.testing.assert_allclose(report["_pos_mm"].ravel(), pos_mm, atol=1e-6)
    np.testing.assert_allclose(report["_rot_deg"].ravel(), rot_deg, atol=1e-4)

    summary = report["raw"]
    assert summary["position_mm"]["median"] == pytest.approx(np.median(pos_mm), abs=1e-6)
    assert summary["rotation_deg"]["p90"] == pytest.approx(np.percentile(rot_deg, 90), abs=1e-4)
    assert summary["rotation_half_angle_deg"]["mean"] == pytest.approx(rot_deg.mean() / 2, abs=1e-4)
    assert summary["within_10mm_10deg"] == pytest.approx(((pos_mm <= 10) & (rot_deg <= 10)).mean())
    # One end effector: its own figures are the worst-arm ones.
    assert summary["per_ee"]["panda_hand"]["position_mm"]["median"] == pytest.approx(np.median(pos_mm), abs=1e-6)


def test_two_arms_are_reported_each_and_the_worse(tocabi_model):
    from tinode.pose import pose_errors

    robot = tocabi_model.robot
    r = evaluate(tocabi_model, targets=6, samples=4, seed=1)
    raw, targets = r["_raw"].reshape(-1, robot.dof), np.repeat(r["_targets"], 4, axis=0)
    pos, rot = pose_errors(targets, robot.fk(raw))  # (24, 2): per arm
    per = r["raw"]["per_ee"]
    for e, link in enumerate(("L_Wrist2_Link", "R_Wrist2_Link")):
        assert per[link]["position_mm"]["median"] == pytest.approx(np.median(pos[:, e]), abs=1e-9)
        assert per[link]["rotation_deg"]["mean"] == pytest.approx(rot[:, e].mean(), abs=1e-9)
    assert r["raw"]["position_mm"]["median"] == pytest.approx(np.median(pos.max(axis=1)), abs=1e-9)


def test_flow_starts_beat_uniform_starts(report):
    # A trained model's starts refine far more often than uniform ones (95 % against 49 % at 1000 x 250)
    # and are less spread out than uniform draws.
    cnf, uniform = report["refined"]["flow_starts"], report["refined"]["uniform_starts"]
    assert cnf["starts"] == uniform["starts"] == 72
    assert cnf["exact_rate"] > uniform["exact_rate"] + 0.2
    assert cnf["exact_within_10_iters"] <= cnf["exact_rate"]
    assert cnf["mean_iterations"] < uniform["mean_iterations"]
    assert 0 < report["diversity_rad"]["raw"] < report["diversity_rad"]["uniform"]
    assert report["parameters"] == sum(p.numel() for p in load_model("panda").flow.parameters())


@pytest.mark.parametrize("max_iters", [30, 2])
def test_exact_rate_by_start_error_and_failures_on_limits_are_recounted(report, panda_model, max_iters):
    # The figures that tell a flow's far tail from the refinement's misses, recomputed from the starts;
    # two iterations leave most starts inexact, some of them on a limit.
    if max_iters != 30:
        report = evaluate(panda_model, targets=12, samples=6, seed=3, max_iters=max_iters)
    cnf, robot = report["refined"]["flow_starts"], panda_model.robot
    pos, exact, refined = report["_pos_mm"].ravel(), report["_exact"].ravel(), report["_refined"].reshape(-1, robot.dof)
    assert exact.mean() == pytest.approx(cnf["exact_rate"])
    bins = cnf["exact_by_start_error_mm"]
    assert [b["from"] for b in bins] == [0, 10, 50, 100, 200] and bins[-1]["to"] is None
    assert sum(b["count"] for b in bins) == pos.size == 72
    for b in bins:
        inside = (pos >= b["from"]) & (pos < (b["to"] if b["to"] is not None else np.inf))
        assert b["count"] == inside.sum()
        assert b["rate"] == (pytest.approx(exact[inside].mean()) if inside.any() else None)
    on_limit = ((refined <= robot.lower + 1e-9) | (refined >= robot.upper - 1e-9)).any(axis=1)
    if exact.all():
        assert cnf["inexact_on_a_limit"] is None
    else:
        assert cnf["inexact_on_a_limit"] == pytest.approx(on_limit[~exact].mean())
    if max_iters == 2:
        assert not exact.all() and 0 < on_limit[~exact].mean() < 1
    assert "by the start's raw position error" in markdown(report)


def test_cli_table_json_and_save(tmp_path):
    model = tmp_path / "panda.tinode"
    shutil.copyfile(REPO / "robots" / "panda.tinode", model)
    out = tmp_path / "eval.json"
    code, stdout, stderr = run_cli("eval", "--model", model, "--targets", 10, "--samples", 5, "--seed", 1,
                                   "--json", out, "--save")
    assert code == 0, stderr
    data = json.loads(out.read_text())
    assert data["protocol"]["targets"] == 10 and data["protocol"]["samples"] == 5
    assert not any(key.startswith("_") for key in data)
    median = data["raw"]["position_mm"]["median"]
    assert "| raw position mm (mean / median / p90 / p98) |" in stdout and f"{median:.2f}" in stdout
    assert "half angle as NODE IK prints" in stdout
    # --save puts the summary into the model file, where the solver and `tinode info` find it.
    saved = load_model(model)
    assert saved.metrics["eval"]["raw"] == data["raw"]
    assert saved.metrics["refined_exact_rate"] == data["refined"]["flow_starts"]["exact_rate"]
    # The shipped model's start flow was measured as a solve's first round draws from it (distilled:
    # Euler-2), and that rate, kept with the start flow, is the one its solver sizes a first round by;
    # the model's own flow, trained on fresh samples, draws with midpoint-2.
    start = data["refined"]["start_flow_starts"]
    assert start["starts"] == 10 * 5 and start["latent_std"] == 1.0 and start["integrator"] == "euler-2"
    assert data["protocol"]["solve_first_round_integrator"] == ["euler", 2]
    assert data["protocol"]["solve_integrator"] == ["midpoint", 2]
    assert f"| refined start-flow starts exact (5 per target, euler-2, latent std 1" in stdout
    assert saved.start_metrics["start_exact_rate"] == start["exact_rate"]
    from tinode.solver import IKSolver
    assert IKSolver(saved).start_rate() == start["exact_rate"]
    own = data["refined"]["flow_solve_starts"]
    assert own["starts"] == 10 * 5 and own["integrator"] == "midpoint-2" and own["latent_std"] == 1.0
    assert "| refined CNF starts exact (5 per target, midpoint-2, latent std 1" in stdout
    assert saved.metrics["start_exact_rate"] == own["exact_rate"]
    assert IKSolver(saved, start_flow=False).start_rate() == own["exact_rate"]
    code, stdout, _ = run_cli("info", model)
    assert code == 0 and "eval      10 x 5" in stdout and f"raw median {median:.1f} mm" in stdout
    assert f"its starts refine exactly {100 * start['exact_rate']:.1f} % of the time" in stdout


def test_reports_written_before_starts_were_starts_read_the_same(report, tmp_path):
    """Old reports (the shipped models' metrics, bench/results/eval-*.json) say cnf_seeds/uniform_seeds and "seeds"."""
    new = {k: v for k, v in report.items() if not k.startswith("_")}
    new["refined"] = {name: {k: v for k, v in part.items() if not k.startswith("_")}
                      for name, part in new["refined"].items()}
    old = json.loads(json.dumps(new))
    old["refined"] = {old_name: {("seeds" if k == "starts" else k): v for k, v in new["refined"][name].items()}
                      for old_name, name in (("cnf_seeds", "flow_starts"), ("uniform_seeds", "uniform_starts"))}
    old["refined"].update({k: v for k, v in new["refined"].items() if k not in ("flow_starts", "uniform_starts")})
    assert normalized(old) == json.loads(json.dumps(new)) and normalized(new) == new
    assert "cnf_seeds" in old["refined"]  # the old report itself is left as it was
    assert markdown(old) == markdown(new)
    stored = sorted((REPO / "bench" / "results").glob("eval-*.json"))
    assert stored, "the stored eval reports are in bench/results/"
    for path in stored:
        refined = normalized(json.loads(path.read_text()))["refined"]
        assert {"flow_starts", "uniform_starts"} <= set(refined) <= {"flow_starts", "uniform_starts",
                                                                     "flow_solve_starts", "start_flow_starts"}, path
        assert refined["flow_starts"]["starts"] == refined["uniform_starts"]["starts"] > 0, path
    # A model file saved by an older `tinode eval --save` (like the shipped ones) shows the same eval line.
    from tinode.modelfile import read_model_file, save_model

    lines = []
    for name, saved in (("old", old), ("new", new)):
        data = read_model_file(REPO / "robots" / "panda.tinode")
        data["metrics"] = {**data.get("metrics", {}), "eval": saved}
        save_model(tmp_path / f"{name}.tinode", data)
        code, stdout, stderr = run_cli("info", tmp_path / f"{name}.tinode")
        assert code == 0, stderr
        lines.append([line for line in stdout.splitlines() if line.startswith("eval ")])
    assert lines[0] == lines[1] and len(lines[0]) == 1 and "refined starts exact" in lines[0][0]


def test_bad_model_is_one_line_error(tmp_path):
    bad = tmp_path / "nope.tinode"
    bad.write_bytes(b"not a model")
    code, _, stderr = run_cli("eval", "--model", bad, "--targets", 2, "--samples", 2)
    assert_one_line_error(code, stderr, str(bad))
    code, _, stderr = run_cli("eval", "--targets", 0)
    assert code == 2 and "--targets" in stderr
