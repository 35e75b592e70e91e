"""A start flow: a second, cheaper flow in the model file that draws refinement starts."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from tinode import TinodeError, load_robot
from tinode.cli.main import cli
from tinode.distributed import World
from tinode.modelfile import export_model, load_model, read_model_file
from tinode.settings import TrainSettings
from tinode.solver import IKSolver
from tinode.train import Trainer

from conftest import REPO
from reference import independent_errors

torch.set_num_threads(1)
PANDA_MODEL = REPO / "robots" / "panda.tinode"


def _tiny(robot_name, path, width, **settings):
    settings = TrainSettings(width=width, depth=2, batch=64, steps=6, val_every="0", checkpoint_every="0",
                             val_targets=20, chunk=512, **settings).validate()
    Trainer(load_robot(robot_name), settings, path, World("cpu")).run()
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """(the shipped Panda model with a tiny start flow of its own split, the same without one, the tiny
    planar3 model)."""
    d = tmp_path_factory.mktemp("start")
    shipped = read_model_file(PANDA_MODEL)["training"]["settings"]
    # The shipped model's split: its wrist condition (the rest of its split is the default).
    small = _tiny("panda", d / "small.tinode", 8, wrist_condition=shipped["wrist_condition"])
    with_start = export_model(PANDA_MODEL, d / "with.tinode", start_flow=small)
    data = read_model_file(PANDA_MODEL)
    data.pop("start_flow", None)
    from tinode.modelfile import save_model
    without = save_model(d / "without.tinode", data)
    return with_start, without, _tiny("planar3", d / "p3.tinode", 8)


def _independent_errors(robot, joints, targets):
    return independent_errors(REPO / "robots" / "panda.urdf", robot, joints, targets)


def _spy(sampler, calls, key):
    inner = sampler.sample

    def sample(*args, **kw):
        calls[key] += 1
        return inner(*args, **kw)
    sampler.sample = sample


@pytest.mark.parametrize("use_start", [None, False])
def test_start_flow_and_model_flow_both_give_exact_solutions(files, use_start):
    with_start, _, _ = files
    model = load_model(with_start)
    assert model.start_flow is not None and model.start_flow.configs[0].width == 8
    assert model.start_flow.factors == model.flow.factors
    solver = IKSolver(model, start_flow=use_start)
    calls = {"start": 0, "own": 0}
    if use_start is None:
        assert solver.starter is not solver.sampler
        _spy(solver.starter, calls, "start")
    else:
        assert solver.starter is solver.sampler
    _spy(solver.sampler, calls, "own")
    robot = model.robot
    targets = robot.fk(robot.uniform(30, np.random.default_rng(3))).reshape(30, 7)
    res = solver.solve(targets, n=2, seed=1)
    assert res.targets_solved >= 0.95
    pos, rot = _independent_errors(robot, res.joints, targets)
    assert (pos[res.success] <= 0.1).all() and (rot[res.success] <= 0.1).all()
    # Starts come from the start flow where it is used, and never from it for raw output.
    if use_start is None:
        assert calls["start"] >= 1 and calls["own"] == 0
        solver.solve(targets[:3], n=1, refine=False, seed=1)
        assert calls["own"] == 1 and calls["start"] >= 1
    else:
        assert calls["own"] >= 1


def test_a_start_flow_of_another_split_draws_the_starts_on_its_own(files, tmp_path):
    """The shipped Panda (factors 1 + 3 + 3) with a start flow split 4 + 3 (--reach 0): exact answers."""
    _, without, _ = files
    small = _tiny("panda", tmp_path / "noreach.tinode", 8, reach=0)
    model = load_model(export_model(without, tmp_path / "mixed.tinode", start_flow=small))
    assert [f.joints for f in model.start_flow.factors] == [(0, 1, 2, 3), (4, 5, 6)]
    assert [f.joints for f in model.flow.factors] == [(0,), (1, 2, 3), (4, 5, 6)]
    solver = IKSolver(model)
    calls = {"start": 0, "own": 0}
    _spy(solver.starter, calls, "start")
    _spy(solver.sampler, calls, "own")
    robot = model.robot
    q = robot.uniform(20, np.random.default_rng(6))
    q[:, 2] = 0.3  # reachable with joint 3 locked there
    targets = robot.fk(q).reshape(20, 7)
    res = solver.solve(targets, n=2, seed=2, locked={"panda_joint3": 0.3})
    assert calls["start"] >= 1 and calls["own"] == 0
    pos, rot = _independent_errors(robot, res.joints, targets)
    assert res.success.mean() >= 0.9
    assert (pos[res.success] <= 0.1).all() and (rot[res.success] <= 0.1).all()
    np.testing.assert_allclose(res.joints[..., 2], 0.3)
    out = CliRunner().invoke(cli, ["info", str(model.path)])
    assert out.exit_code == 0 and "its own split: factors 4 + 3" in out.stdout


def test_a_model_without_a_start_flow_still_solves_and_refuses_to_use_one(files):
    _, without, _ = files
    model = load_model(without)
    assert model.start_flow is None
    solver = IKSolver(model)
    assert solver.starter is solver.sampler
    robot = model.robot
    targets = robot.fk(robot.uniform(10, np.random.default_rng(4))).reshape(10, 7)
    res = solver.solve(targets, n=1, seed=0)
    pos, rot = _independent_errors(robot, res.joints, targets)
    assert res.targets_solved == 1.0 and pos.max() <= 0.1 and rot.max() <= 0.1
    with pytest.raises(TinodeError, match="carries no start flow"):
        IKSolver(model, start_flow=True)


def test_cli_export_info_and_solve_with_and_without_the_start_flow(files, tmp_path):
    with_start, without, planar = files
    out = CliRunner().invoke(cli, ["info", str(with_start)])
    assert out.exit_code == 0 and "starts    a start flow draws refinement starts: width 8 x depth 2" in out.stdout
    assert "distilled from" not in out.stdout
    out = CliRunner().invoke(cli, ["info", str(without)])
    assert "starts    from the flow above (no start flow)" in out.stdout

    poses = tmp_path / "poses.csv"
    robot = load_robot("panda")
    T = robot.fk(robot.uniform(3, np.random.default_rng(5))).reshape(3, 7)
    poses.write_text("x,y,z,qw,qx,qy,qz\n" + "".join(",".join(f"{v:.9f}" for v in row) + "\n" for row in T))
    for flag, model in (("--start-flow", with_start), ("--no-start-flow", with_start), ("--no-start-flow", without)):
        result = CliRunner().invoke(cli, ["solve", str(poses), "--model", str(model), flag, "--seed", "0"])
        assert result.exit_code == 0, result.output
        assert result.stdout.count("\n") == 4 and result.stdout.strip().splitlines()[1].endswith(",1")
    result = CliRunner().invoke(cli, ["solve", str(poses), "--model", str(without), "--start-flow"])
    assert result.exit_code == 1 and "carries no start flow" in result.output

    # A start flow must be for the same robot; a failed export writes nothing.
    target = tmp_path / "bad.tinode"
    result = CliRunner().invoke(cli, ["export", str(without), str(target), "--start-flow", str(planar)])
    assert result.exit_code == 1 and "its robot differs" in result.output and not target.exists()
    assert len(result.output.strip().splitlines()) == 1


def test_a_first_round_is_sized_by_the_rate_of_the_flow_that_draws_its_starts(files, tmp_path):
    from tinode.modelfile import save_model
    from tinode.solver import DEFAULT_EXACT_RATE

    with_start, _, _ = files
    # A start flow fresh from `tinode export --start-flow` is unmeasured, whatever the model's own rate.
    model = load_model(with_start)
    assert model.start_metrics == {} and 0 < model.metrics["refined_exact_rate"] != DEFAULT_EXACT_RATE
    assert IKSolver(model).start_rate() == DEFAULT_EXACT_RATE
    # Model-flow starts: the rate measured as a solve draws them, or in a file evaluated before
    # that was measured, the one at the raw figures' conditions.
    data = read_model_file(with_start)
    data["metrics"].pop("start_exact_rate", None)
    old = save_model(tmp_path / "old-metrics.tinode", data)
    assert IKSolver(load_model(old), start_flow=False).start_rate() == data["metrics"]["refined_exact_rate"]
    data["metrics"]["start_exact_rate"] = 0.5
    new = save_model(tmp_path / "new-metrics.tinode", data)
    assert IKSolver(load_model(new), start_flow=False).start_rate() == 0.5

    robot = model.robot
    T = robot.fk(robot.uniform(12, np.random.default_rng(4))).reshape(12, 7)
    starts = {}
    for rate in (0.25, 1.0):
        data = read_model_file(with_start)
        data["start_flow"]["metrics"] = {"refined_exact_rate": rate}
        path = save_model(tmp_path / f"rate{rate}.tinode", data)
        solver = IKSolver(load_model(path))
        assert solver.start_rate() == rate
        sol = solver.solve(T, n=1, seed=0)
        assert sol.success.all()
        starts[rate] = sol.starts
    # At a quarter, the first round alone gives every target four starts or more.
    assert (starts[0.25] >= 4).all() and starts[0.25].sum() > starts[1.0].sum()

    # The rate belongs to its start flow: an export keeps it, a new start flow comes without it.
    kept = export_model(tmp_path / "rate0.25.tinode", tmp_path / "kept.tinode")
    assert load_model(kept).start_metrics == {"refined_exact_rate": 0.25}
    small = tmp_path / "small2.tinode"
    _tiny("panda", small, 8, wrist_condition=read_model_file(PANDA_MODEL)["training"]["settings"]["wrist_condition"])
    replaced = export_model(tmp_path / "rate0.25.tinode", tmp_path / "replaced.tinode", start_flow=small)
    assert load_model(replaced).start_metrics == {}


def test_a_distilled_start_flow_says_what_it_learned_from(files, tmp_path):
    """`tinode train --distill MODEL` makes a start flow of MODEL's own pairs; `tinode info` names them."""
    _, without, _ = files
    shipped = read_model_file(PANDA_MODEL)["training"]["settings"]
    student = _tiny("panda", tmp_path / "student.tinode", 8, wrist_condition=shipped["wrist_condition"],
                    distill=str(without), distill_pairs=600)
    out = CliRunner().invoke(cli, ["info", str(export_model(without, tmp_path / "m.tinode", start_flow=student))])
    assert out.exit_code == 0, out.output
    assert (f"distilled from {without}: trained on 600 of its latents and the joints its flow carries them to; "
            f"a solve's first round draws from it with euler-2, later rounds with midpoint-2") in out.stdout


def test_a_distilled_start_flow_draws_the_first_round_with_euler_2_and_later_rounds_with_midpoint_2(files):
    """Euler-2 follows a distilled flow's paths; the targets its starts miss are retried at midpoint-2.
    A start flow trained on fresh samples, the model's own flow and the caller's choice keep theirs."""
    with_start, _, _ = files
    shipped = load_model(PANDA_MODEL)
    assert shipped.start_training["settings"]["distill"] is not None
    robot = shipped.robot
    # Enough targets that some start of the first round fails and a second round follows.
    targets = robot.fk(robot.uniform(300, np.random.default_rng(6))).reshape(300, 7)
    cases = ((IKSolver(shipped), ["euler-2", "midpoint-2"]),
             (IKSolver(shipped, start_flow=False), ["midpoint-2", "midpoint-2"]),
             (IKSolver(load_model(with_start)), ["midpoint-2", "midpoint-2"]),
             (IKSolver(shipped, method="rk4", steps=4), ["rk4-4", "rk4-4"]))
    for solver, (first, later) in cases:
        used = []
        inner = solver.starter.sample

        def sample(*args, steps, method, **kw):
            used.append(f"{method}-{steps}")
            return inner(*args, steps=steps, method=method, **kw)
        solver.starter.sample = sample
        res = solver.solve(targets, n=1, seed=2)
        assert len(used) >= 2 and used[0] == first and set(used[1:]) == {later}, used
        assert res.success.mean() >= 0.99
        pos, rot = _independent_errors(robot, res.joints, targets)
        assert (pos[res.success] <= 0.1).all() and (rot[res.success] <= 0.1).all()
