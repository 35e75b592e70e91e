"""Shared fixtures: built-in robots, the upstream URDFs in ../shared (skipped when absent)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("TINODE_ARCH", "cpu")

REPO = Path(__file__).resolve().parent.parent
# The references the benchmarks and the tests share live in bench/.
sys.path.insert(0, str(REPO))
UPSTREAM = REPO.parent / "shared" / "robots" / "upstream"


def upstream(name: str) -> Path:
    """Path of an upstream URDF, or a skip when ../shared is not checked out beside the repo."""
    path = UPSTREAM / name
    if not path.is_file():
        pytest.skip(f"upstream URDF {path} not present (../shared is only on development machines)")
    return path


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def run_cli(*args):
    """Run ``tinode ARGS`` in-process; returns (exit code, stdout, stderr)."""
    from click.testing import CliRunner

    from tinode.cli.main import cli

    result = CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=True)
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception  # a traceback a user would see is a test failure
    return result.exit_code, result.stdout, result.stderr


def assert_one_line_error(code, stderr, *needles):
    """A failed command: non-zero exit, one line on stderr starting 'error:', naming each needle."""
    assert code != 0
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: "), stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


@pytest.fixture(scope="session")
def panda_model():
    """The built-in Panda model (robots/panda.tinode)."""
    import tinode
    return tinode.load_model("panda")


@pytest.fixture(scope="session")
def panda_geometry(panda_model):
    """(path, CollisionModel) of the upstream Panda URDF's primitive collision geometry on the built-in model."""
    from tinode.collision import build_collision_model

    path = upstream("panda_arm.urdf")
    return path, build_collision_model(panda_model.robot, path.read_text(), where=str(path))


@pytest.fixture(scope="session")
def tocabi_model():
    """The built-in TOCABI dual-arm model (robots/tocabi.tinode)."""
    import tinode
    return tinode.load_model("tocabi")
