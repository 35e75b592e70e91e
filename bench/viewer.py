"""The browser viewer: screenshots in headless Chromium, and how fast a 1000-waypoint path opens.

Makes a Panda solve result (20 targets x 5 solutions) and a TOCABI dual-arm
path (the paper's circles, 1000 waypoints), serves each with
:class:`tinode.viewer.Viewer`, and photographs the page with Debian's
``chromium --headless --screenshot`` (software WebGL). Writes
``docs/img/view-solve.png`` and ``docs/img/view-path.png`` (the README's) and
reports the seconds from the result file to a served page, and the payload
of one played frame (the robot's frame poses; nothing else is sent).

    python bench/viewer.py            # the README screenshots and timings
    python bench/viewer.py --quick    # the same, screenshots to a temporary folder

The tests use :func:`screenshot` the same way (tests/test_viewer.py).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import parser, report  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
IMG = REPO / "docs" / "img"


def chromium() -> str | None:
    """The Chromium executable, or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


def free_port() -> int:
    """A TCP port nothing listens on now (the OS picks it)."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def screenshot(url: str, out: Path, size=(1100, 700), budget_ms: int = 8000) -> None:
    """A PNG of the page at ``url`` after ``budget_ms`` of (virtual) page time, in headless Chromium."""
    cmd = [chromium(), "--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
           "--hide-scrollbars", f"--window-size={size[0]},{size[1]}", f"--virtual-time-budget={budget_ms}",
           f"--screenshot={out}", url]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)


def pixels(path: Path):
    """(H, W, 3) uint8 pixels of a PNG (Pillow's reader, which viser brings)."""
    import numpy as np
    from PIL import Image

    with Image.open(path) as image:
        return np.asarray(image.convert("RGB"))


def results(tmp: Path) -> tuple[Path, Path]:
    """A Panda solve result and a TOCABI circles path, written by the CLI."""
    env = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0"}
    solve, path = tmp / "solve.h5", tmp / "path.h5"
    subprocess.run([sys.executable, "-m", "tinode.cli", "solve", str(REPO / "examples" / "panda_poses.csv"), "-n", "5",
                    "--seed", "0", "-o", str(solve)], check=True, capture_output=True, env=env, cwd=REPO)
    spec = REPO / "examples" / "tocabi_circles.toml"
    proc = subprocess.run([sys.executable, "-m", "tinode.cli", "path", "circle", str(spec), "--model", "tocabi",
                           "--seed", "0", "-o", str(path)], capture_output=True, text=True, env=env, cwd=REPO)
    if proc.returncode != 0:
        raise RuntimeError(f"tinode path circle failed: {proc.stderr[-1000:]}")
    return solve, path


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    args = ap.parse_args(argv)
    if chromium() is None:
        print("chromium not found (Debian: apt-get install chromium)", file=sys.stderr)
        return 1
    from tinode import load_model
    from tinode.viewer import Viewer, load_result

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        out = tmp if args.quick else IMG
        out.mkdir(parents=True, exist_ok=True)
        solve, path = results(tmp)
        for name, file, model in (("solve", solve, "panda"), ("path", path, "tocabi")):
            ik = load_model(model)
            start = time.perf_counter()
            viewer = Viewer(load_result(file, ik.joint_names), ik, port=free_port())
            served = time.perf_counter() - start
            if name == "path":
                viewer.waypoint.value = len(viewer.result.joints) // 3
            start = time.perf_counter()
            screenshot(viewer.url, out / f"view-{name}.png", size=(1100, 820), budget_ms=15000)
            shot = time.perf_counter() - start
            nodes = len(viewer.figure.parents)
            rows.append({"view": name, "model": model, "rows": len(viewer.result.joints), "served_s": served,
                         "screenshot_s": shot, "frame_poses": nodes * len(viewer.robots),
                         "png": str((out / f"view-{name}.png").relative_to(out.parent))})
            viewer.server.stop()
    columns = ["view", "model", ("rows", "targets / waypoints"), ("served_s", "file to served page s"),
               ("screenshot_s", "headless screenshot s"), ("frame_poses", "poses sent per played frame"), "png"]
    report("viewer", args, rows, columns, title="The browser viewer")
    return 0


if __name__ == "__main__":
    sys.exit(main())
