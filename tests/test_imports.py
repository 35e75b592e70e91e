"""What a start-up loads, and the public API.

`import tinode` and `tinode --help` load none of the heavy packages (each a fresh process: this
one has them all); a command's own --help loads what the command needs but none of the optional
extras; the command table of cli/main.py matches the commands; the public names and modules are
the ones tinode/__init__.py lists, each documented.
"""

import importlib
import inspect
import json
import os
import subprocess
import sys
import textwrap

import pytest

import tinode
from conftest import REPO
from tinode.cli import main as cli_main

HEAVY = ("torch", "taichi", "viser", "ray", "matplotlib", "trimesh", "mujoco", "h5py", "yourdfpy", "xacro")
EXTRAS = ("viser", "ray", "matplotlib", "trimesh", "mujoco", "xacro")


def _loaded_by(code: str) -> dict:
    """Run ``code`` in a fresh interpreter; its JSON line on stdout (``report()`` prints sys.modules)."""
    script = textwrap.dedent("""
        import json, os, sys

        def report(**extra):
            print(json.dumps({"modules": sorted(sys.modules), **extra}), file=sys.__stdout__, flush=True)
    """) + textwrap.dedent(code)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0"})
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def _heavy(modules) -> list[str]:
    return sorted({m.split(".")[0] for m in modules} & set(HEAVY))


def test_import_tinode_loads_nothing_heavy():
    out = _loaded_by("import tinode\nreport()")
    assert _heavy(out["modules"]) == []


def test_help_loads_nothing_heavy():
    # Through the console entry point, its quick exit replaced by the report.
    out = _loaded_by("""
        import io, contextlib
        from tinode.cli import main
        main._quick_exit = lambda code: (report(code=code, help=text.getvalue()), os._exit(0))
        text = io.StringIO()
        with contextlib.redirect_stdout(text):
            main.main(["--help"])
    """)
    assert out["code"] == 0
    assert _heavy(out["modules"]) == []
    assert not [m for m in out["modules"] if m == "numpy" or m.startswith("tinode.") and m not in (
        "tinode.cli", "tinode.cli.main", "tinode.errors")]
    for verb in cli_main.VERBS:
        assert f"  {verb} " in out["help"]


def test_a_commands_help_is_whole_and_loads_no_extra():
    # One process, each command's --help in turn: what each adds to sys.modules.
    out = _loaded_by("""
        import io, contextlib
        from tinode.cli import main
        added, helps = {}, {}
        for verb in main.VERBS:
            before = set(sys.modules)
            text = io.StringIO()
            with contextlib.redirect_stdout(text):
                try:
                    main.cli.main([verb, "--help"], prog_name="tinode")
                except SystemExit as exc:
                    assert exc.code == 0, (verb, exc.code)
            added[verb] = sorted(set(sys.modules) - before)
            helps[verb] = text.getvalue()
        report(added=added, helps=helps)
    """)
    for verb, modules in out["added"].items():
        assert not set(m.split(".")[0] for m in modules) & set(EXTRAS), (verb, _heavy(modules))
        assert out["helps"][verb].startswith(f"Usage: tinode {verb} [OPTIONS]"), verb
        assert "-h, --help" in out["helps"][verb], verb
    assert "--chunk" in out["helps"]["solve"] and "--device" in out["helps"]["solve"]


@pytest.mark.parametrize("verb", sorted(cli_main.VERBS))
def test_the_command_table_matches_the_commands(verb):
    module, line = cli_main.VERBS[verb]
    command = importlib.import_module(f"tinode.cli.{module}").command
    assert command.name == verb
    assert " ".join(command.help.split()).startswith(line), (verb, line)
    assert len(line) <= 64, "the line must fit `tinode --help`'s column"


def test_public_names_exist_and_are_documented():
    assert set(tinode.__all__) <= set(dir(tinode))
    for name in tinode.__all__:
        obj = getattr(tinode, name)
        assert (obj.__doc__ or "").strip(), name
    with pytest.raises(AttributeError):
        tinode.not_a_name   # noqa: B018


@pytest.mark.parametrize("name", tinode.PUBLIC_MODULES)
def test_public_modules_are_documented(name):
    module = importlib.import_module(name)
    assert (module.__doc__ or "").strip(), name
    for attr, obj in vars(module).items():
        if attr.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
            continue
        if inspect.isfunction(obj) or inspect.isclass(obj):
            doc = (obj.__doc__ or "").strip()
            assert doc and not doc.startswith(f"{obj.__name__}("), f"{name}.{attr} has no docstring"


def test_public_modules_are_named_in_the_architecture_guide():
    text = (REPO / "docs" / "architecture.md").read_text(encoding="utf-8")
    for name in tinode.PUBLIC_MODULES[1:]:
        assert f"`{name}`" in text, name
