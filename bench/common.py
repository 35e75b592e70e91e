"""Plumbing every benchmark script shares: run description, timing, tables, JSON output.

A script builds rows (dicts), then :func:`report` prints them as a markdown table
and writes them, with the machine, the date and the command line, to
``bench/results/<name>.json`` (``<name>-quick.json`` in ``--quick`` mode) or to
the path given with ``--json``.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Callable, Sequence

RESULTS = Path(__file__).resolve().parent / "results"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _ram_gib() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) / 2**20, 1)
    except OSError:
        pass
    return None


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _gpu_name() -> str | None:
    """The first CUDA device's name when torch sees one (torch is already a dependency)."""
    try:
        import torch
    except ImportError:
        return None
    return torch.cuda.get_device_name(0) if torch.cuda.is_available() else None


def machine() -> dict:
    """Where a benchmark ran: CPU, cores, RAM [GiB], OS, Python, library versions, Taichi arch, GPU.

    ``load_avg`` is the 1-minute load average at the start: on a shared machine
    a number measured under load is slower than the hardware allows.
    """
    from tinode.kernels import runtime

    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "ram_gib": _ram_gib(),
        "os": platform.platform(),
        "python": platform.python_version(),
        "numpy": _version("numpy"),
        "torch": _version("torch"),
        "taichi": _version("taichi"),
        "tinode": _version("tinode"),
        "taichi_arch": runtime.arch(),
        "gpu": _gpu_name(),
        "load_avg": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
    }


def command_line() -> str:
    """The command that started this process, as a shell would take it."""
    return shlex.join(["python", *sys.argv])


def run_info() -> dict:
    """Date (UTC, ISO 8601), command line and machine of this run."""
    return {"date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "command": command_line(), "machine": machine()}


# Calls whose first run takes longer than this are timed once more, not ``repeats`` times.
LONG_CALL_S = 5.0


@dataclass(frozen=True)
class Timing:
    """Wall-clock seconds of repeated calls after warm-up, and the first call apart.

    ``first`` is the first warm-up call (where Taichi compiles or loads its
    kernels; None without warm-up); ``result`` is the last call's return value.
    """

    best: float
    median: float
    times: list
    first: float | None
    result: object

    @property
    def repeats(self) -> int:
        return len(self.times)


def time_call(fn: Callable[[], object], repeats: int = 5, warmup: int = 1,
              long_call_s: float = LONG_CALL_S) -> Timing:
    """Time ``fn()``: ``warmup`` calls (the first one timed), then ``repeats`` timed ones [s].

    After a first call longer than ``long_call_s`` only one timed call follows.
    """
    result, first = None, None
    for i in range(warmup):
        start = time.perf_counter()
        result = fn()
        if i == 0:
            first = time.perf_counter() - start
    if first is not None and first > long_call_s:
        repeats = min(repeats, 1)
    times = []
    for _ in range(max(repeats, 1)):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return Timing(best=min(times), median=statistics.median(times), times=times, first=first, result=result)


def cold_and_cached(script, *args: str, timeout: float = 600) -> dict:
    """What ``script --probe *args`` prints as JSON on its last line, run twice in fresh processes.

    The "cold" run gets an empty Taichi offline cache, the "cached" run the
    cache the cold one filled: a new user's first call and everyone's later ones.
    """
    env = dict(os.environ)
    runs = {}
    with tempfile.TemporaryDirectory(prefix="tinode-ticache-") as cache:
        env["TI_OFFLINE_CACHE_FILE_PATH"] = cache
        for state in ("cold", "cached"):
            proc = subprocess.run([sys.executable, str(Path(script).resolve()), "--probe", *args], env=env,
                                  capture_output=True, text=True, timeout=timeout)
            if proc.returncode != 0:
                raise SystemExit(f"{Path(script).name} --probe failed: {proc.stderr[-2000:]}")
            runs[state] = json.loads(proc.stdout.strip().splitlines()[-1])
    return runs


def _cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if value == 0 or 1e-3 <= abs(value) < 1e6:
            return f"{value:.4g}" if abs(value) < 1000 else f"{value:,.0f}"
        return f"{value:.3e}"
    if isinstance(value, int):
        return f"{value:,}"
    return str(value)


def markdown_table(rows: Sequence[dict], columns: Sequence) -> str:
    """A GitHub markdown table of ``rows``.

    Args:
        rows: one dict per row.
        columns: keys to show, each a key or a (key, header) pair; a missing
            key shows as '-'.
    """
    cols = [(c, c) if isinstance(c, str) else tuple(c) for c in columns]
    lines = ["| " + " | ".join(h for _, h in cols) + " |",
             "|" + "|".join(" --- " for _ in cols) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(_cell(row.get(k)) for k, _ in cols) + " |")
    return "\n".join(lines)


def write_json(path: str | os.PathLike, payload: dict) -> None:
    """Write ``payload`` as indented JSON through a temporary file and a rename."""
    from tinode.atomic import write_text_atomic

    write_text_atomic(path, json.dumps(payload, indent=2, default=_jsonable) + "\n")


def _jsonable(value):
    """numpy scalars and arrays as plain JSON values."""
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def parser(description: str) -> argparse.ArgumentParser:
    """An argument parser with the options every benchmark has: --quick and --json."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--quick", action="store_true", help="a small, fast run (what the tests use)")
    ap.add_argument("--json", type=Path, default=None,
                    help="where to write the results (default bench/results/<name>.json)")
    return ap


def default_json_path(name: str, quick: bool) -> Path:
    """bench/results/<name>.json, or <name>-quick.json for a --quick run."""
    return RESULTS / f"{name}{'-quick' if quick else ''}.json"


def report(name: str, args: argparse.Namespace, rows: list[dict], columns: Sequence,
           title: str | None = None, **extra) -> dict:
    """Print the rows as a markdown table and write everything to JSON.

    Args:
        name: the benchmark's name (the default JSON file stem).
        args: parsed options (uses ``quick`` and ``json``).
        rows, columns: as for :func:`markdown_table`; all row keys go to the JSON.
        title: a line printed above the table.
        extra: more JSON-ready values stored beside the rows.
    Returns:
        the payload written.
    """
    payload = {"benchmark": name, "quick": bool(args.quick), **run_info(), "rows": rows, **extra}
    path = args.json or default_json_path(name, args.quick)
    if args.json is None:
        RESULTS.mkdir(parents=True, exist_ok=True)
    write_json(path, payload)
    m = payload["machine"]
    if title:
        print(f"## {title}\n")
    print(markdown_table(rows, columns))
    print(f"\n{m['cpu']}, {m['cores']} cores, {m['os']}, Taichi {m['taichi']} on {m['taichi_arch']}, "
          f"load {m['load_avg']}; {payload['date']}\n`{payload['command']}`\nJSON: {path}")
    return payload


def print_goals(goals: Sequence[dict]) -> None:
    """One line per goal dict (goal, measured, met): the figure reached and whether it was met."""
    for goal in goals:
        print(f"goal: {goal['goal']}: measured {goal['measured']:.4g} -> {'met' if goal['met'] else 'MISSED'}")


def load_yourdfpy(urdf_text: str):
    """yourdfpy's model of a URDF document with its scene graph, meshes never opened."""
    import io
    import logging

    import yourdfpy

    logging.getLogger("yourdfpy").setLevel(logging.ERROR)
    return yourdfpy.URDF.load(io.BytesIO(urdf_text.encode("utf-8")), build_scene_graph=True,
                              build_collision_scene_graph=False, load_meshes=False,
                              load_collision_meshes=False)


def yourdfpy_transforms(urdf, joint_names: Sequence[str], q, ee: str, base: str):
    """yourdfpy's own FK, one configuration at a time (the reference the benchmarks check with).

    Args:
        urdf: from :func:`load_yourdfpy`.
        joint_names: the names of q's columns; other joints keep their current value (0).
        q: (N, len(joint_names)) joint values [rad, m].
        ee, base: the link whose pose is wanted and the frame it is expressed in.
    Returns:
        (N, 4, 4) homogeneous transforms of ``ee`` in ``base``.
    """
    import numpy as np

    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    out = np.empty((q.shape[0], 4, 4))
    for i, row in enumerate(q):
        urdf.update_cfg(dict(zip(joint_names, row)))
        out[i] = urdf.get_transform(frame_to=ee, frame_from=base)
    return out
