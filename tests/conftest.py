"""Shared fixtures: built-in robots, the upstream URDFs in ../shared (skipped when absent)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("TINODE_ARCH", "cpu")

REPO = Path(__file__).resolve().parent.parent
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
