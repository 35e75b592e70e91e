"""The tutorial in examples/: every numbered script runs from the repository root, prints the
lines its docstring describes, and what it prints holds (rates, steps, freedom from collision)."""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO, UPSTREAM

EXAMPLES = REPO / "examples"
SCRIPTS = sorted(p.name for p in EXAMPLES.glob("[0-9][0-9]_*.py"))
# Seconds a script may take: generous, so a busy machine is slow rather than failing.
TIMEOUT = 600


def run_example(path: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0", "TINODE_ARCH": os.environ.get("TINODE_ARCH", "cpu")}
    return subprocess.run([sys.executable, str(path)], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=TIMEOUT)


def printed(stdout: str) -> dict:
    """The ``name: value`` lines of a script's output, as a dict of strings."""
    return dict(line.split(": ", 1) for line in stdout.splitlines() if ": " in line)


def number(text: str) -> float:
    return float(re.match(r"-?[\d.]+(e-?\d+)?", text).group(0))


@pytest.fixture(scope="module")
def outputs():
    """Each script run once, on first use: (return code, output values, stdout, stderr)."""
    cache = {}

    def get(name):
        if name not in cache:
            done = run_example(EXAMPLES / name)
            cache[name] = (done.returncode, printed(done.stdout), done.stdout, done.stderr)
        return cache[name]
    return get


def test_the_tutorial_is_there():
    assert [s[:2] for s in SCRIPTS] == ["01", "02", "03", "04", "05", "06"]


@pytest.mark.parametrize("name", SCRIPTS)
def test_each_script_is_listed_and_describes_its_output(name):
    assert f"({name})" in (EXAMPLES / "README.md").read_text(), f"{name} is not in examples/README.md's table"
    source = (EXAMPLES / name).read_text()
    doc = ast.get_docstring(ast.parse(source))
    assert doc and "Output" in doc, f"{name}: no 'Output' in its docstring"
    assert len(source.splitlines()) <= 60, f"{name} is no longer short"
    # Public API only: the internals may change without notice (tinode.PUBLIC_MODULES).
    import tinode
    for module in re.findall(r"^\s*(?:from|import) (tinode[\w.]*)", source, re.M):
        assert module in tinode.PUBLIC_MODULES or module == "tinode.config", f"{name} imports {module}"


def _ran(outputs, name):
    code, values, stdout, stderr = outputs(name)
    assert code == 0, f"{name} failed:\n{stderr[-3000:]}"
    # Every line it prints is one its docstring describes.
    doc = ast.get_docstring(ast.parse((EXAMPLES / name).read_text()))
    for key in values:
        assert f"{key}: " in doc, f"{name} prints {key!r}, which its docstring does not describe"
    return values


def test_01_solve(outputs):
    v = _ran(outputs, "01_solve.py")
    assert int(v["targets"]) == 50 and int(v["solutions per target"]) == 4
    assert number(v["exact rate"]) >= 0.99
    assert number(v["max pos err mm"]) <= 0.1 and number(v["max rot err deg"]) <= 0.1
    assert number(v["fk check mm"]) <= 0.1 and number(v["fk check deg"]) <= 0.1


def test_02_path(outputs):
    v = _ran(outputs, "02_path.py")
    assert int(v["waypoints"]) == 1000 and v["closed"] == "True"
    assert 1 <= int(v["accepted"]) <= int(v["candidates"])
    assert number(v["largest step rad"]) <= number(v["step limit rad"])
    assert number(v["max pos err mm"]) <= 0.1 and number(v["max rot err deg"]) <= 0.1


def test_03_controls(outputs):
    v = _ran(outputs, "03_controls.py")
    for control in ("near", "locked", "bounds", "min_distance"):
        assert number(v[f"{control} exact rate"]) >= 0.99, control
    # The reference is 0.05 rad per joint from a configuration that reaches each target.
    assert number(v["near distance rad"]) <= 0.05 * 7 ** 0.5 + 1e-3
    assert number(v["plain distance rad"]) > 5 * number(v["near distance rad"])
    assert number(v["locked max deviation rad"]) <= 1e-9
    assert number(v["bounds max pos err mm"]) <= 0.1
    assert number(v["bounds max rotation off deg"]) > 1.0      # the rotation was free
    assert number(v["min_distance min gap rad"]) >= 0.5 - 1e-9


def test_04_track(outputs):
    v = _ran(outputs, "04_track.py")
    assert int(v["steps"]) == 100 and int(v["exact steps"]) == 100
    assert number(v["max joint change rad"]) <= 0.1        # track's max_step: no jump


def test_05_collisions(outputs):
    if not (UPSTREAM / "panda_arm.urdf").is_file():
        pytest.skip(f"upstream URDF {UPSTREAM / 'panda_arm.urdf'} not present "
                    "(../shared is only on development machines)")
    v = _ran(outputs, "05_collisions.py")
    assert v["collision"] == "scene"
    assert number(v["exact rate"]) >= 0.97
    free, total = map(int, v["free"].split("/"))
    assert total == 80 and free >= 0.97 * total
    assert number(v["min clearance mm"]) > 0
    unchecked_free, _ = map(int, v["free without the check"].split("/"))
    assert unchecked_free < free                           # the check is what made them free


def test_05_says_so_when_the_upstream_urdf_is_missing(tmp_path):
    # Two folders down, as examples/ is in the repository, with no shared/ beside them.
    where = tmp_path / "repo" / "examples"
    where.mkdir(parents=True)
    shutil.copy(EXAMPLES / "05_collisions.py", where)
    done = run_example(where / "05_collisions.py")
    assert done.returncode == 1 and done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "missing" in lines[0] and "panda_arm.urdf" in lines[0]


def test_06_train_your_robot(outputs):
    v = _ran(outputs, "06_train_your_robot.py")
    assert int(v["trained steps"]) >= 1
    assert number(v["raw median pos err mm"]) > 0
    assert number(v["exact rate"]) >= 0.9
