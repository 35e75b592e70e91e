"""The integrators: every registered method against analytic solutions at its order, and the raw
integrator per factor: the search, sampling with one integrator per factor, storing and using it.
(The Taichi kernels against the torch reference, every method: tests/test_sampler.py.)"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from tinode import TinodeError, load_robot
from tinode.chainflow import ChainSampler
from tinode.cli.main import cli
from tinode.folding import FlowSpace
from tinode.integration import CANDIDATES, SLACK, cost, draw, name, per_factor, search, tune
from tinode.integrators import METHODS, Method, lookup, odeint
from tinode.modelfile import load_model, read_model_file, save_model
from tinode.solver import IKSolver

from test_factors import tiny_flow

torch.set_num_threads(1)

# The rotation field's angular speed [rad per unit time]: a third of a turn over t in [0, 1].
SPIN = 2.0


def _turned(z: torch.Tensor, angle: float) -> torch.Tensor:
    """(N, 2) points turned by ``angle`` [rad] about the origin."""
    c, s = math.cos(angle), math.sin(angle)
    return torch.stack([c * z[:, 0] - s * z[:, 1], s * z[:, 0] + c * z[:, 1]], 1)


# dz/dt = f(t, z) and its solution z(t1) from z(t0): decay, a rotation (a 2-d system), and a
# rate that varies in time, which only a method whose stages sit at the right times c_j follows.
ANALYTIC = {
    "decay": (lambda t, z: -0.8 * z, lambda t0, t1, z: z * math.exp(-0.8 * (t1 - t0))),
    "rotation": (lambda t, z: SPIN * torch.stack([-z[:, 1], z[:, 0]], 1),
                 lambda t0, t1, z: _turned(z, SPIN * (t1 - t0))),
    "time-varying": (lambda t, z: 2 * t * z, lambda t0, t1, z: z * math.exp(t1 ** 2 - t0 ** 2)),
}


@pytest.mark.parametrize("field", ANALYTIC)
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("t0,t1", [(0.0, 1.0), (1.0, -0.5)])
def test_every_method_converges_at_its_order_to_analytic_solutions(method, field, t0, t1):
    f, exact = ANALYTIC[field]
    z0 = torch.randn(5, 2, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    want = exact(t0, t1, z0)
    err = {n: float((odeint(f, z0, t0, t1, n, method) - want).abs().max()) for n in (16, 32, 64)}
    # Halving the step divides the error by 2^order (to within the next term's share at these steps).
    ratios = [err[16] / err[32], err[32] / err[64]]
    assert all(0.75 < r / 2 ** lookup(method).order < 1.35 for r in ratios), (ratios, err)


def test_the_registry_refuses_unknown_names_and_tableaus_the_kernels_cannot_run():
    with pytest.raises(ValueError) as info:
        lookup("heun")
    assert str(info.value) == "unknown method 'heun'; choose one of euler, midpoint, rk4"
    with pytest.raises(ValueError, match="unknown method"):
        odeint(lambda t, z: z, torch.ones(1), method="rk45")
    with pytest.raises(ValueError, match="steps"):
        odeint(lambda t, z: z, torch.ones(1), steps=0)
    # Kutta's third-order method: its last stage uses k_0 as well as k_1.
    with pytest.raises(ValueError, match=r"k_\(j-1\) alone"):
        Method("kutta3", 3, c=(0.0, 0.5, 1.0), a=((), (0.5,), (-1.0, 2.0)), b=(1 / 6, 2 / 3, 1 / 6))
    with pytest.raises(ValueError, match="kernels run"):
        Method("shifted", 2, c=(0.0, 0.5), a=((), (0.4,)), b=(0.0, 1.0))
    for rk in METHODS.values():
        assert rk.rows == tuple(zip(rk.c, rk.b)) and rk.stages == len(rk.b)
        assert sum(rk.b) == pytest.approx(1.0)



def test_per_factor_values_names_and_costs():
    assert per_factor(8, 3) == (8, 8, 8) and per_factor("rk4", 2) == ("rk4", "rk4")
    assert per_factor([16, np.int64(64)], 2) == (16, 64)
    with pytest.raises(ValueError, match="3 integrator values for 2 factors"):
        per_factor((8, 8, 8), 2)
    assert name(("rk4", 8)) == "rk4-8"
    assert name((("euler", "euler"), (32, 64))) == "euler-32/euler-64"
    assert name(("midpoint", [4, 8])) == "midpoint-4/midpoint-8"
    assert cost(("rk4", 8), 2) == 64 and cost((("euler", "midpoint"), (32, 16)), 2) == 64


def _separable(calls):
    """An analytic error model: factor 1 sets the position error, best with the most network evaluations;
    factor 2 the rotation error, best at 64 evaluations (more make it worse, as the Panda's factors do)."""
    def measure(integrator):
        calls.append(integrator)
        (m0, m1), (s0, s1) = integrator
        e0, e1 = cost((m0, s0), 1), cost((m1, s1), 1)
        return 10.0 + 40.0 / e0, 0.2 + abs(math.log2(e1 / 64.0))
    return measure


def test_search_keeps_the_cheapest_integrator_near_the_best_of_every_combination():
    calls = []
    measure = _separable(calls)
    integrator, record = search(measure, 2)
    # One measurement untuned, one where it starts, one per candidate and factor, one of the choice.
    assert len(calls) == 3 + 2 * len(CANDIDATES)
    assert calls[0] == (("euler", "euler"), (32, 32)) and calls[1] == (("rk4", "rk4"), (8, 8))
    start = measure(calls[0])

    def score(err):
        return err[0] / start[0] + err[1] / start[1]

    combos = [((a[0], b[0]), (a[1], b[1])) for a, b in itertools.product(CANDIDATES, repeat=2)]
    best = min(score(measure(c)) for c in combos)
    chosen = measure(integrator)
    assert score(chosen) <= best * (1 + 2 * SLACK)
    # The rotation factor stops at its optimum, 64 evaluations, not at the most the ladder has.
    assert cost((integrator[0][1], integrator[1][1]), 1) == 64
    # The position factor: the cheapest candidate within the slack of its best, not the most expensive.
    e0 = cost((integrator[0][0], integrator[1][0]), 1)
    assert e0 < 128 and 10 + 40 / e0 <= (10 + 40 / 128) * 1.1
    assert record["chosen"]["integrator"] == name(integrator)
    assert record["chosen"]["position_mm"] == pytest.approx(chosen[0])
    assert [f["chosen"] for f in record["factors"]] == [f"{m}-{s}" for m, s in zip(*integrator)]
    assert len(record["factors"][1]["tried"]) == len(CANDIDATES)


def test_sampling_with_an_integrator_per_factor(rng):
    robot = load_robot("panda")
    flow = tiny_flow(robot)
    space = FlowSpace.of(robot)
    targets = robot.fk(robot.uniform(6, rng))
    z = rng.standard_normal((12, robot.dof)).astype(np.float32)
    up, wrist = list(flow.factors[0].joints), list(flow.factors[1].joints)
    torch_sampler = ChainSampler(robot, space, flow, backend="torch")
    same = torch_sampler.sample(targets, z, 3, "rk4", repeats=2)
    np.testing.assert_array_equal(torch_sampler.sample(targets, z, (3, 3), ("rk4", "rk4"), repeats=2), same)
    mixed = torch_sampler.sample(targets, z, (3, 9), ("rk4", "euler"), repeats=2)
    # The upstream factor integrates as before; the wrist by its own integrator, from the same upstream frames.
    np.testing.assert_array_equal(mixed[:, up], same[:, up])
    assert np.abs(mixed[:, wrist] - same[:, wrist]).max() > 1e-4
    for backend in ("taichi-fused", "taichi-split"):
        out = ChainSampler(robot, space, flow, backend=backend).sample(targets, z, (3, 9), ("rk4", "euler"), repeats=2)
        np.testing.assert_allclose(out, mixed, atol=2e-4)
    with pytest.raises(ValueError, match="for 2 factors"):
        torch_sampler.sample(targets, z, (3, 3, 3), "rk4", repeats=2)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny Panda model (the default split, three factors) after 8 steps: the end of training measured
    its integrator."""
    from tinode.distributed import World
    from tinode.settings import TrainSettings
    from tinode.train import Trainer

    path = tmp_path_factory.mktemp("model") / "panda-tiny.tinode"
    settings = TrainSettings(width=16, depth=2, batch=64, steps=8, val_every="0", checkpoint_every="0",
                             val_targets=30, chunk=512).validate()
    Trainer(load_robot("panda"), settings, path, World("cpu")).run()
    return path


def test_training_stores_the_integrator_and_the_solver_uses_it(trained):
    stored = read_model_file(trained)["metrics"]["raw_integrator"]
    assert len(stored["method"]) == len(stored["steps"]) == 3 and stored["targets"] == 30
    assert all(f"{m}-{s}" in [f"{a}-{b}" for a, b in CANDIDATES] for m, s in zip(stored["method"], stored["steps"]))
    model = load_model(trained)
    solver = IKSolver(model)
    assert solver.integrator(refine=False) == (tuple(stored["method"]), tuple(stored["steps"]))
    # The caller's choice wins; refined jobs keep their own integrators.
    assert IKSolver(model, method="rk4", steps=4).integrator(refine=False) == ("rk4", 4)
    assert solver.integrator(refine=True) == ("midpoint", 2)
    # A raw solve samples with it: the same joints as the sampler's with that integrator.
    targets = model.robot.fk(model.robot.uniform(3, np.random.default_rng(0)))
    res = solver.solve(targets.reshape(3, -1), n=2, refine=False, seed=4)
    assert res.joints.shape == (3, 2, 7) and model.robot.within_limits(res.joints.reshape(-1, 7)).all()


def test_tune_command_saves_info_shows_and_a_bad_entry_is_refused(trained, tmp_path):
    path = tmp_path / "m.tinode"
    path.write_bytes(trained.read_bytes())
    data = read_model_file(path)
    del data["metrics"]["raw_integrator"]
    save_model(path, data)
    out = CliRunner().invoke(cli, ["info", str(path)])
    assert out.exit_code == 0 and "integrator rk4-8 (not measured" in out.stdout
    assert IKSolver(load_model(path)).integrator(refine=False) == ("rk4", 8)

    result = CliRunner().invoke(cli, ["tune", str(path), "--targets", "20", "--seed", "3"])
    assert result.exit_code == 0, result.output
    stored = read_model_file(path)["metrics"]["raw_integrator"]
    assert stored["targets"] == 20 and stored["seed"] == 3 and stored["chosen"]["integrator"] in result.stdout
    out = CliRunner().invoke(cli, ["info", str(path)])
    assert f"integrator {stored['chosen']['integrator']} per factor" in out.stdout

    data["metrics"]["raw_integrator"] = {**stored, "steps": [8]}
    save_model(path, data)
    with pytest.raises(TinodeError, match="metrics.raw_integrator"):
        load_model(path)
    poses = tmp_path / "one.csv"
    poses.write_text("x,y,z,qw,qx,qy,qz\n0.3,0,0.5,1,0,0,0\n")
    result = CliRunner().invoke(cli, ["solve", str(poses), "--model", str(path), "--no-refine"])
    assert result.exit_code == 1 and "metrics.raw_integrator" in result.output
    assert len(result.output.strip().splitlines()) == 1

    missing = CliRunner().invoke(cli, ["tune", str(tmp_path / "none.tinode")])
    assert missing.exit_code == 2 and "does not exist" in missing.output


def test_tuning_the_shipped_panda_cuts_its_raw_rotation_error(panda_model):
    # The finding that made the integrator per factor (tinode.integration): RK4-8 leaves most of the
    # wrist factor's rotation error in the integration. 200 targets keep this test short.
    poses, z = draw(panda_model.robot, 200, seed=11)
    sampler = ChainSampler(panda_model.robot, panda_model.space, panda_model.flow)
    integrator, record = tune(sampler, poses, z)
    start, chosen = record["untuned"], record["chosen"]
    n = len(panda_model.factors)
    assert start["integrator"] == "/".join(["rk4-8"] * n)
    assert record["start"]["integrator"] == "/".join(["euler-32"] * n)
    assert chosen["rotation_deg"] < 0.5 * start["rotation_deg"], record
    assert chosen["position_mm"] < start["position_mm"], record
    assert cost(integrator, n) < 128 * n  # not the dearest candidate (euler-128, rk4-32) everywhere
