"""SolveConfig: the defaults written once, validated, and the one a solve uses."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tinode.config import DEFAULTS, SolveConfig, configured
from tinode.errors import SettingError


def test_bad_values_name_their_field():
    for field, value in [("tol_pos_mm", 0), ("tol_rot_deg", -1), ("max_iters", 0), ("max_iters", 2.5),
                         ("latent_std", float("nan")), ("min_distance", -0.1), ("margin_mm", -1),
                         ("starts_per_solution", 0), ("max_starts", 0), ("collision", "walls"),
                         ("locked", {"j": "x"}), ("bounds", [0, 0, 0, -1, 0, 0])]:
        with pytest.raises(SettingError) as err:
            SolveConfig(**{field: value})
        assert err.value.setting == field


def test_replace_refuses_unknown_names_and_keeps_the_rest():
    config = SolveConfig(tol_pos_mm=0.5, locked={"a": 1})
    changed = config.replace(max_iters=7)
    assert (changed.tol_pos_mm, changed.max_iters, changed.locked) == (0.5, 7, (("a", 1.0),))
    assert config.max_iters == DEFAULTS.max_iters
    with pytest.raises(SettingError) as err:
        config.replace(tol_pos=1)
    assert err.value.setting == "tol_pos" and "tol_pos_mm" in str(err.value)
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.tol_pos_mm = 1.0


def test_settings_round_trip_through_plain_values():
    config = SolveConfig(locked={"a": 0.25}, bounds=np.array([[0, 0, 0, np.inf, np.inf, np.inf]]), collision="none")
    plain = config.settings()
    assert plain["locked"] == [["a", 0.25]] and plain["bounds"][3] == np.inf
    assert SolveConfig(**plain) == config
    assert hash(SolveConfig(**plain)) == hash(config)
    assert configured(None, {"max_iters": 3}) == DEFAULTS.replace(max_iters=3)
    with pytest.raises(SettingError):
        configured({"max_iters": 3}, {})


def test_a_solve_uses_its_config(panda_model):
    from tinode.solver import IKSolver

    robot = panda_model.robot
    q = robot.uniform(20, np.random.default_rng(0))
    targets = robot.fk(q).reshape(20, -1)
    solver = IKSolver(panda_model)
    loose = solver.solve(targets, config=SolveConfig(tol_pos_mm=5.0, tol_rot_deg=5.0, max_iters=1), seed=0)
    # One iteration cannot meet 0.1 mm from a flow start, so the tolerances used are the config's.
    assert loose.exact_rate > 0.5 and (loose.iterations <= 1).all()
    assert (loose.pos_err_mm[loose.success] <= 5.0).all()
    tight = solver.solve(targets, config=SolveConfig(tol_pos_mm=5.0), tol_pos_mm=0.1, seed=0)
    assert (tight.pos_err_mm[tight.success] <= 0.1).all() and tight.exact_rate == 1.0
    locked = solver.solve(targets, locked={robot.joint_names[0]: 0.3}, seed=0)
    np.testing.assert_array_equal(locked.joints[..., 0], 0.3)
