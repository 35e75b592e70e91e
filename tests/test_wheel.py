"""A wheel built from the tree (not the editable install) carries the built-in models and solves with them.

The wheel is built from a copy of the package's sources (so the build leaves nothing in the working
tree), installed into a folder of its own, and imported in a fresh interpreter started with ``-S``: the
venv's site-packages then come only from PYTHONPATH, whose ``.pth`` files are not run, so the editable
install's finder (``__editable__.tinode-*.pth``, which maps tinode and its subpackages to this tree) is
never installed and every tinode module must come from the wheel.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile

import pytest

from conftest import REPO

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

# What the build reads: pyproject.toml, its readme, and the folders its package-dir maps to the packages.
_PROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
SOURCES = ["pyproject.toml", _PROJECT["project"]["readme"],
           *sorted(set(_PROJECT["tool"]["setuptools"]["package-dir"].values()))]

CHILD = r"""
import json, sys
import numpy as np
import tinode, tinode.kernels, tinode.robots
from tinode import robots

m = tinode.load_model("panda")
rng = np.random.default_rng(0)
q = m.robot.uniform(3, rng)
targets = m.robot.fk(q).reshape(3, 7)
res = tinode.IKSolver(m).solve(targets, n=1, seed=0)
joints = np.asarray(res.joints).reshape(3, m.robot.dof)
reached = m.robot.fk(joints).reshape(3, 7)
pos_mm = 1000 * np.linalg.norm(reached[:, :3] - targets[:, :3], axis=1)
dot = np.abs(np.sum(reached[:, 3:] * targets[:, 3:], axis=1)) / (
    np.linalg.norm(reached[:, 3:], axis=1) * np.linalg.norm(targets[:, 3:], axis=1))
rot_deg = np.degrees(2 * np.arccos(np.clip(dot, -1, 1)))
print(json.dumps({
    "tinode": tinode.__file__, "kernels": tinode.kernels.__file__, "robots": tinode.robots.__file__,
    "model": str(robots.builtin("panda").model_path), "solver": sys.modules["tinode.solver"].__file__,
    "success": np.asarray(res.success).reshape(-1).tolist(), "pos_mm": pos_mm.tolist(), "rot_deg": rot_deg.tolist(),
    "within": bool(np.all((joints >= m.robot.lower - 1e-9) & (joints <= m.robot.upper + 1e-9))),
}))
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(the wheel, the folder it was installed into)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(path, src / name)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    build = subprocess.run([*pip, "wheel", str(src), "--no-deps", "--no-build-isolation", "--no-index",
                            "-w", str(tmp / "dist")], capture_output=True, text=True, timeout=180)
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-2000:]
    (wheel,) = (tmp / "dist").glob("tinode-*.whl")
    site = tmp / "site"
    install = subprocess.run([*pip, "install", "--no-deps", "--no-index", "--no-compile", "--target", str(site),
                              str(wheel)], capture_output=True, text=True, timeout=180)
    assert install.returncode == 0, install.stdout[-2000:] + install.stderr[-2000:]
    return wheel, site


def test_wheel_holds_every_package_and_the_built_in_models(installed):
    wheel, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for model in ("panda", "tocabi"):
        assert f"tinode/robots/{model}.tinode" in names and f"tinode/robots/{model}.urdf" in names
        # The whole file, not a pointer or a stub: the same bytes as the tree's.
        with zipfile.ZipFile(wheel).open(f"tinode/robots/{model}.tinode") as f:
            assert f.read() == (REPO / "robots" / f"{model}.tinode").read_bytes()
    for module in ("tinode/solver.py", "tinode/kernels/refine.py", "tinode/cli/main.py", "tinode/datasets/__init__.py",
                   "tinode/robots/__init__.py"):
        assert module in names, module
    entry = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "tinode = tinode.cli.main:main" in zipfile.ZipFile(wheel).read(entry).decode()


def test_installed_wheel_loads_the_panda_model_and_solves_exactly(installed, tmp_path):
    _, site = installed
    deps = sysconfig.get_paths()["purelib"]  # numpy, torch, taichi, ... (not tinode: no .pth runs with -S)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(PYTHONPATH=os.pathsep.join([str(site), deps]), TINODE_ARCH="cpu", OMP_NUM_THREADS="1",
               ENABLE_TAICHI_HEADER_PRINT="0")
    proc = subprocess.run([sys.executable, "-S", "-c", CHILD], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    # Every module and the model file came from the installed wheel, none from this tree.
    for key in ("tinode", "kernels", "robots", "model", "solver"):
        assert os.path.realpath(out[key]).startswith(os.path.realpath(site) + os.sep), (key, out[key])
        assert not os.path.realpath(out[key]).startswith(str(REPO.resolve()) + os.sep), (key, out[key])
    assert out["model"].endswith("panda.tinode")
    # Exact by the solver's own flag and by FK of the returned joints: 0.1 mm, 0.1 deg, within the limits.
    assert out["success"] == [True, True, True]
    assert max(out["pos_mm"]) <= 0.1 and max(out["rot_deg"]) <= 0.1 and out["within"]
