"""Taichi runtime: pick an arch once, initialize once, say which was chosen.

``TINODE_ARCH`` selects it: ``auto`` (default: a GPU when Taichi finds one,
else the CPU), ``cpu``, ``cuda`` or ``vulkan``. Taichi's own start-up print is
swallowed so that CSV written to stdout stays clean; :func:`arch` tells.
"""

from __future__ import annotations

import contextlib
import io
import os

os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")

import taichi as ti  # noqa: E402
from taichi.lang.misc import is_arch_supported  # noqa: E402

_ARCHS = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan}
_chosen = None


class ArchError(RuntimeError):
    """The requested Taichi arch is unknown or unavailable."""


def _try_init(arch) -> bool:
    # Taichi silently falls back to the CPU when a GPU backend fails, so the
    # arch it ended up on is checked after init.
    ti.set_logging_level(ti.ERROR)
    if not is_arch_supported(arch):
        return False
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            ti.init(arch=arch, default_fp=ti.f32, default_ip=ti.i32,
                    offline_cache=True, log_level=ti.ERROR)
    except Exception:  # Taichi raises assorted types when a backend is absent
        return False
    return ti.lang.impl.current_cfg().arch == arch


def ensure_init() -> str:
    """Initialize Taichi on first use and return the arch name in use."""
    global _chosen
    if _chosen is not None:
        return _chosen
    want = os.environ.get("TINODE_ARCH", "auto").strip().lower() or "auto"
    if want != "auto" and want not in _ARCHS:
        raise ArchError(f"TINODE_ARCH={want!r} is not one of auto, cpu, cuda, vulkan")
    candidates = ["cuda", "vulkan", "cpu"] if want == "auto" else [want]
    for name in candidates:
        if _try_init(_ARCHS[name]):
            _chosen = name
            return name
    raise ArchError(f"Taichi could not start on {want} (TINODE_ARCH={want})")


def arch() -> str:
    """The arch Taichi runs on (initializing it if needed): 'cpu', 'cuda' or 'vulkan'."""
    return ensure_init()


def on_gpu() -> bool:
    return ensure_init() != "cpu"
