"""The shipped models: they load, solve, and still reach the accuracy docs/models.md records."""

from __future__ import annotations

import re

import numpy as np
import pytest

from conftest import REPO
from tinode.solver import IKSolver

MODELS_DOC = REPO / "docs" / "models.md"


def recorded_raw_median(name: str, what: str, unit: str) -> float:
    """The raw median error docs/models.md records for a built-in model.

    The page states it in one sentence per model and measure:
    'Recorded raw median position error of NAME: X mm' and '... rotation error of NAME: X deg'.
    """
    match = re.search(rf"Recorded raw median {what} error of {name}: ([0-9.]+) {unit}", MODELS_DOC.read_text())
    assert match, f"docs/models.md has no recorded {what} figure for {name}"
    return float(match.group(1))


@pytest.mark.parametrize("fixture", ["panda_model", "tocabi_model"])
def test_builtin_model_solves_and_keeps_its_accuracy(fixture, request):
    model = request.getfixturevalue(fixture)
    robot = model.robot
    rng = np.random.default_rng(50)
    targets = robot.fk(robot.uniform(50, rng))
    solver = IKSolver(model)
    res = solver.solve(targets.reshape(50, -1), n=1, seed=0)
    assert res.success.any(axis=1).mean() >= 0.99

    # Raw accuracy on the eval protocol's settings (the model's raw integrator, latent std 0.5), 50 targets x 20.
    raw = solver.solve(targets.reshape(50, -1), n=20, latent_std=0.5, refine=False, seed=1)
    assert float(np.median(raw.pos_err_mm)) < 1.5 * recorded_raw_median(robot.name, "position", "mm")
    # The factorized flow's point: rotation is learned (random joints give about 130 deg).
    assert float(np.median(raw.rot_err_deg)) < 1.5 * recorded_raw_median(robot.name, "rotation", "deg") + 1.0
    assert model.robot.name == {"panda_model": "panda", "tocabi_model": "tocabi"}[fixture]
