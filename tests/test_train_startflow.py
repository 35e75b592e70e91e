"""`tinode train` ends with a distilled start flow in the model file, within its budget, resumably."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from tinode import budget, distill, load_robot
from tinode.cli.main import cli
from tinode.distributed import World
from tinode.modelfile import load_model, read_model_file
from tinode.settings import TrainSettings, resumed_settings
from tinode.solver import IKSolver
from tinode.train import Trainer

from conftest import REPO

torch.set_num_threads(1)
ARM6 = REPO / "examples" / "arm6_offset.urdf"
# The small sizes of tests/test_train.py's runs.
TINY = dict(width=16, depth=2, batch=64, steps=12, warmup=4, val_every="0", checkpoint_every="0", chunk=1000,
            val_targets=50, seed=3)


@pytest.fixture(autouse=True)
def few_pairs(monkeypatch):
    """Draw a few hundred pairs, not thousands: the test is of the plumbing."""
    monkeypatch.setattr(distill, "MIN_PAIRS", 512)
    monkeypatch.setattr(distill, "MAX_PAIRS", 512)


@pytest.fixture(scope="module")
def arm6():
    return load_robot(ARM6)


def _run(robot, path, start_flow=True, resume=None, **kw):
    settings = TrainSettings(**{**TINY, **kw}).validate()
    trainer = Trainer(robot, settings, path, World("cpu"), resume=resume, start_flow=start_flow)
    trainer.run()
    return trainer


def _interrupt_start_flow_at(monkeypatch, step: int):
    """Make the start flow's training send itself SIGINT (a Ctrl-C) right after its step ``step``."""
    original = Trainer.train_step

    def train_step(self, fraction):
        out = original(self, fraction)
        if hasattr(self, "main") and self.step == step:
            os.kill(os.getpid(), signal.SIGINT)
        return out

    monkeypatch.setattr(Trainer, "train_step", train_step)


@pytest.fixture(scope="module")
def straight(arm6, tmp_path_factory):
    """One uninterrupted tiny run with its start flow (the fixture above does not reach a module fixture)."""
    mp = pytest.MonkeyPatch()
    mp.setattr(distill, "MIN_PAIRS", 512)
    mp.setattr(distill, "MAX_PAIRS", 512)
    try:
        path = tmp_path_factory.mktemp("start") / "straight.tinode"
        return _run(arm6, path), path
    finally:
        mp.undo()


def test_a_run_ends_with_a_distilled_start_flow_that_the_solver_uses(straight):
    trainer, path = straight
    data = read_model_file(path)
    assert data["training"]["finished"] is True
    assert data["training"]["start_flow"] == {"enabled": True, "share": distill.START_FLOW_SHARE}
    entry = data["start_flow"]
    st = entry["training"]
    assert st["settings"]["distill"] == path.name and st["settings"]["distill_pairs"] == 512
    assert st["settings"]["width"] == distill.START_WIDTH and st["settings"]["depth"] == distill.START_DEPTH
    assert st["step"] == TINY["steps"] and st["teacher_step"] == data["training"]["step"] == TINY["steps"]
    assert "start_flow" not in data["resume"]  # the finished distillation leaves no checkpoint behind
    model = load_model(path)
    solver = IKSolver(model)
    assert solver.starter is not solver.sampler and solver.starter_distilled
    own = IKSolver(model, start_flow=False)
    assert own.starter is own.sampler
    robot = model.robot
    targets = robot.fk(robot.uniform(20, np.random.default_rng(0))).reshape(20, -1)
    sol = solver.solve(targets, n=1, seed=1)
    assert sol.success.mean() >= 0.9  # refinement makes up for a flow trained for 12 steps
    info = CliRunner().invoke(cli, ["info", str(path)])
    assert info.exit_code == 0, info.output
    assert "starts    a start flow draws refinement starts: width 64 x depth 3" in info.output
    assert "distilled from this model's own flow at the end of its training" in info.output


def test_no_start_flow_leaves_none_and_gives_the_main_flow_the_whole_budget(tmp_path):
    out = tmp_path / "plain.tinode"
    args = ["train", str(ARM6), "--width", "16", "--depth", "2", "--batch", "64", "--steps", "6",
            "--val-targets", "50", "--val-every", "0", "--chunk", "1000", "--no-start-flow", "-o", str(out)]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    assert "start flow" not in result.stderr
    data = read_model_file(out)
    assert "start_flow" not in data and data["training"]["start_flow"] == {"enabled": False, "share": 0.0}
    assert load_model(out).start_flow is None
    info = CliRunner().invoke(cli, ["info", str(out)])
    assert "starts    from the flow above (no start flow)" in info.output


def test_a_time_budget_keeps_its_share_for_the_start_flow(arm6, tmp_path):
    trainer = _run(arm6, tmp_path / "t.tinode", steps=None, time_s=3.0, warmup=1)
    data = read_model_file(tmp_path / "t.tinode")
    main_s = data["training"]["elapsed_s"]
    st = data["start_flow"]["training"]
    share = distill.START_FLOW_SHARE * 3.0
    # The main flow stops at its share of the budget less its end's reserve (a step past it at most),
    # the start flow's pairs and training share the rest.
    end = data["training"]["end"]
    assert end["budget_s"] == pytest.approx((1 - distill.START_FLOW_SHARE) * 3.0) and end["reserve_s"] > 0
    assert end["budget_s"] - end["reserve_s"] <= main_s < end["budget_s"] - end["reserve_s"] + 1.0
    # The start flow keeps time for its own validation too (at most half of its time).
    assert 0.25 * share <= st["settings"]["time_s"] <= share
    assert st["elapsed_s"] >= budget.MIN_MAIN_SHARE * st["settings"]["time_s"]
    assert trainer.history[-1]["lr"] == pytest.approx(TrainSettings.lr * TrainSettings.lr_floor)


def test_an_interrupted_distillation_resumes_to_the_same_start_flow(arm6, straight, tmp_path, monkeypatch):
    first, straight_path = straight
    path = tmp_path / "run.tinode"
    _interrupt_start_flow_at(monkeypatch, 5)
    with pytest.raises(KeyboardInterrupt):
        _run(arm6, path)
    monkeypatch.undo()
    monkeypatch.setattr(distill, "MIN_PAIRS", 512)
    monkeypatch.setattr(distill, "MAX_PAIRS", 512)
    saved = read_model_file(path)
    # The main flow is whole (its weights are the straight run's), its distillation at step 5.
    assert saved["training"]["step"] == TINY["steps"] and saved["training"]["finished"] is False
    assert "start_flow" not in saved and saved["resume"]["start_flow"]["training"]["step"] == 5
    want = read_model_file(straight_path)
    for k, v in want["weights"].items():
        assert torch.equal(saved["weights"][k], v), k
    assert load_model(path).start_flow is None  # a checkpoint solves with the main flow meanwhile
    settings = resumed_settings(saved["training"]["settings"], {}).validate()
    resumed = Trainer(arm6, settings, path, World("cpu"), resume=saved)
    assert resumed.start_flow and resumed._start_resume is not None
    resumed.run()
    done = read_model_file(path)
    assert done["training"]["finished"] is True and done["start_flow"]["training"]["step"] == TINY["steps"]
    # Same pairs (drawn again from the same main flow), steps, schedule and optimizer state: the same
    # start flow as the uninterrupted run's.
    for k, v in want["start_flow"]["weights"].items():
        assert torch.allclose(done["start_flow"]["weights"][k], v, atol=1e-6), k


def test_a_run_interrupted_in_its_main_flow_resumes_then_distills(arm6, tmp_path, monkeypatch):
    original = Trainer.train_step

    def train_step(self, fraction):
        out = original(self, fraction)
        if not hasattr(self, "main") and self.step == 4:
            os.kill(os.getpid(), signal.SIGINT)
        return out

    monkeypatch.setattr(Trainer, "train_step", train_step)
    out = tmp_path / "m.tinode"
    args = ["train", str(ARM6), "--width", "16", "--depth", "2", "--batch", "64", "--steps", "6",
            "--val-targets", "50", "--val-every", "0", "--chunk", "1000", "-o", str(out)]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 130, result.output
    assert "interrupted at step 4" in result.stderr and "start flow" not in read_model_file(out)
    monkeypatch.setattr(Trainer, "train_step", original)
    result = CliRunner().invoke(cli, ["train", str(ARM6), "--resume", str(out), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "resuming at step 4" in result.stderr and "start flow: done: 6 steps" in result.stderr
    data = read_model_file(out)
    assert data["training"]["step"] == 6 and data["start_flow"]["training"]["teacher_step"] == 6
    # Resumed once more with the same budget: nothing left to do, the start flow kept as it is.
    again = CliRunner().invoke(cli, ["train", str(ARM6), "--resume", str(out), "-o", str(out)])
    assert again.exit_code == 0 and "start flow: training" not in again.stderr
    kept = read_model_file(out)["start_flow"]["weights"]
    assert all(torch.equal(kept[k], v) for k, v in data["start_flow"]["weights"].items())


def test_a_distillation_run_makes_no_start_flow_of_its_own(arm6, straight, tmp_path):
    _, teacher = straight
    trainer = _run(arm6, tmp_path / "d.tinode", start_flow=None, distill=str(teacher), distill_pairs=512)
    assert not trainer.start_flow and "start_flow" not in read_model_file(tmp_path / "d.tinode")
    result = CliRunner().invoke(cli, ["train", str(ARM6), "--distill", str(teacher), "--start-flow", "--steps", "2",
                                      "-o", str(tmp_path / "e.tinode")])
    assert result.exit_code != 0 and "a distillation is itself a start flow" in result.output


@pytest.mark.bench
def test_bench_trained_quick_reports_both_starts_beside_trac_ik(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "trained.json"
    proc = subprocess.run([sys.executable, str(REPO / "bench" / "trained.py"), "--quick", "--no-panda", "--json",
                           str(out)], cwd=REPO, capture_output=True, text=True, timeout=600,
                          env=dict(os.environ, TINODE_ARCH="cpu", OMP_NUM_THREADS="1"))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    data = json.loads(out.read_text())
    rows = {r["starts_from"]: r for r in data["rows"]}
    assert {"start flow", "full flow"} <= set(rows)
    assert rows["start flow"]["start_integrator"] == "euler-2" and rows["full flow"]["start_integrator"] == "midpoint-2"
    assert all(rows[k]["exact_rate"] >= 0.9 for k in ("start flow", "full flow"))
    t = data["training"]
    assert t["start_flow_steps"] >= 1 and t["main_s"] <= 8 * (1 - distill.START_FLOW_SHARE) + 2
    assert data["machine"]["load_avg"] is not None and data["load_avg_end"] is not None
