"""`tinode.train_model`, the Python call behind `tinode train`: it trains, returns the model, refuses
what it does not know by name, resumes, and ends a time budget's run within the budget."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch
from click.testing import CliRunner

import tinode
from tinode import budget, load_robot
from tinode.cli.main import cli
from tinode.errors import SettingError
from tinode.modelfile import read_model_file
from tinode.train import Trainer

from conftest import REPO

torch.set_num_threads(1)
ARM6 = REPO / "examples" / "arm6_offset.urdf"
TINY = dict(width=16, depth=2, batch=64, warmup=4, val_every="0", checkpoint_every="0", chunk=1000, val_targets=50,
            seed=3, threads=1)


def test_a_tiny_model_trains_from_a_urdf_and_solves_exactly(tmp_path):
    out = tmp_path / "arm6.tinode"
    model = tinode.train_model(str(ARM6), out, steps=30, start_flow=False, **TINY)
    assert isinstance(model, tinode.IKModel) and model.path == out and out.is_file()
    assert model.robot.name == "arm6_offset" and model.robot.dof == 6
    assert model.training["step"] == 30 and model.training["finished"] is True
    assert model.training["settings"]["width"] == 16 and model.start_flow is None
    robot = model.robot
    targets = robot.fk(robot.uniform(20, np.random.default_rng(0))).reshape(20, 7)
    res = tinode.IKSolver(model).solve(targets, n=1, seed=0)
    # A flow of 30 steps gives poor starts; the refinement makes them exact all the same.
    assert res.exact_rate >= 0.9, res.exact_rate


@pytest.mark.parametrize("settings, setting, text", [
    (dict(widht=8), "widht", "is not a training setting; the settings are objective, width, depth"),
    (dict(time=20), "time", "is not a training setting"),
    (dict(width=0), "width", "must be at least 1, got 0"),
    (dict(time_s="abc"), "time_s", "cannot read duration 'abc'"),
    (dict(threads=0), "threads", "must be at least 1, got 0"),
    (dict(data="shards", cache="more"), "cache", "cannot be combined with data"),
])
def test_a_bad_setting_is_refused_by_its_name(tmp_path, settings, setting, text):
    out = tmp_path / "m.tinode"
    with pytest.raises(SettingError) as info:
        tinode.train_model("planar3", out, **{"steps": 1, **settings})
    assert info.value.setting == setting and text in info.value.message, str(info.value)
    assert "\n" not in str(info.value) and "--" not in str(info.value)
    assert not out.exists()


def test_resuming_the_written_file_continues_its_step_count(tmp_path, capsys):
    planar = load_robot("planar3")
    out = tmp_path / "p.tinode"
    first = tinode.train_model(planar, out, steps=6, start_flow=False, **TINY)
    assert first.training["step"] == 6 and first.resumable
    capsys.readouterr()
    again = tinode.train_model(planar, out, resume=out, steps=10, threads=1)
    assert "resuming at step 6" in capsys.readouterr().err
    t = again.training
    assert t["step"] == 10 and t["samples"] == 10 * TINY["batch"] and t["settings"]["steps"] == 10
    assert t["settings"]["width"] == TINY["width"]
    with pytest.raises(SettingError, match="^width: 32 differs from the resumed run's 16"):
        tinode.train_model(planar, out, resume=out, width=32)


def test_a_time_budget_run_resumed_with_its_budget_ends_where_it_did(tmp_path):
    planar = load_robot("planar3")
    out = tmp_path / "t.tinode"
    first = tinode.train_model(planar, out, time_s=2, start_flow=False, **TINY)
    again = tinode.train_model(planar, out, resume=out, threads=1)
    # The reserve priced for the budget is kept, not priced again: no step more, the same end.
    assert again.training["end"] == first.training["end"] and first.training["end"]["reserve_s"] > 0
    assert again.training["step"] == first.training["step"] and again.training["history"] == first.training["history"]


def test_a_robot_object_takes_no_loading_arguments(tmp_path):
    with pytest.raises(SettingError, match="^ee: is for a robot given by name or file"):
        tinode.train_model(load_robot("planar3"), tmp_path / "m.tinode", steps=1, ee="tool")


def test_the_command_is_the_python_call(tmp_path, monkeypatch):
    """`tinode train` checks its options and hands them to train_model in the library's words."""
    import tinode.train

    calls = []
    monkeypatch.setattr(tinode.train, "train_model", lambda *args, **kw: calls.append((args, kw)))
    out = tmp_path / "m.tinode"
    result = CliRunner().invoke(cli, ["train", "planar3", "-o", str(out), "--time", "90s", "--width", "8",
                                      "--no-start-flow", "--threads", "1", "--ee", "tool"])
    assert result.exit_code == 0, result.output
    (args, kw), = calls
    assert args == ("planar3", str(out))
    assert kw["time_s"] == "90s" and kw["width"] == 8 and kw["start_flow"] is False and kw["threads"] == 1
    assert kw["ee"] == ["tool"] and kw["steps"] is None and kw["resume"] is None


# Seconds a time budget's run may take past the budget: the step past each deadline (the main flow's,
# the start flow's), the last writes of the file (the start flow's and the finished model's) and
# reading it back, none of which the budget prices. The start-up before the clock starts (loading the
# robot, Taichi's kernels, building the networks and the validation set) is measured and left out.
ALLOWANCE = 1.5


def test_a_time_budget_holds_the_whole_run(tmp_path, monkeypatch):
    """Validation on the default 1000 targets and tuning on all of them take longer than this budget
    alone: the run prices them, tunes on what fits, and distills its start flow, all within it."""
    clocks = []
    original = Trainer.run

    def run(self):
        clocks.append(self._t0)
        return original(self)

    monkeypatch.setattr(Trainer, "run", run)
    budget_s = 8.0
    t0 = time.monotonic()
    model = tinode.train_model("planar3", tmp_path / "t.tinode", time_s=budget_s, width=64, batch=512,
                               threads=1)
    wall = time.monotonic() - t0
    start_up = clocks[0] - t0
    assert wall - start_up <= budget_s + ALLOWANCE, (wall, start_up)
    end = model.training["end"]
    assert end["budget_s"] == pytest.approx(0.8 * budget_s) and 0 < end["reserve_s"] <= 0.5 * end["budget_s"]
    assert model.training["elapsed_s"] >= end["budget_s"] - end["reserve_s"]
    assert budget.MIN_TUNE_TARGETS <= model.metrics["raw_integrator"]["targets"] <= 1000
    assert model.start_flow is not None and read_model_file(model.path)["training"]["finished"] is True
