"""The one place tinode imports its heavy and optional packages, on first use.

A module that needs one of these only in some of its functions calls :func:`require` there instead
of importing it at its top, so that `import tinode`, `tinode --help` and the commands that never
touch it do not wait for it, and a missing optional one is a one-line error naming the pip extra:

    viser = require("viser")        # TinodeError: viser is not installed: pip install 'tinode[view]'

The table below is the list: a package not in it is imported at the top of the modules that use it.
Taichi is not here: the kernels (tinode.kernels) import it at their top, and only the commands
that run kernels load them. A branch that holds a tensor imports nothing: it takes torch from
:func:`tinode.kernels.runtime.torch_module` (whoever made the tensor imported torch).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

from .errors import TinodeError

# Package -> the tinode extra that installs it (None: a dependency of tinode itself, heavy to import).
EXTRAS = {
    "torch": None,        # 1-3 s; only flows, training and solving need it
    "h5py": None,         # .h5 inputs and outputs
    "yourdfpy": None,     # parsing URDF text (it imports trimesh)
    "viser": "view",
    "ray": "ray",
    "matplotlib": "plot",
    "trimesh": "mesh",
    "mujoco": "mjcf",
    "xacro": "xacro",
}


def install_hint(name: str) -> str:
    """How to install package ``name``: "pip install 'tinode[view]'" (or plain pip for a dependency)."""
    top = name.split(".")[0]
    extra = EXTRAS.get(top)
    return f"pip install 'tinode[{extra}]' (or pip install {top})" if extra else f"pip install {top}"


def installed(name: str) -> bool:
    """Whether package ``name`` can be imported, found without importing it."""
    top = name.split(".")[0]
    if top in sys.modules:
        return sys.modules[top] is not None      # None: imports of it are blocked (tests do that)
    return importlib.util.find_spec(top) is not None


def require(name: str, what: str | None = None):
    """Module ``name`` (e.g. "viser", "matplotlib.pyplot"), imported on the first call.

    Raises:
        TinodeError: its package is not installed: "viser is not installed: pip install 'tinode[view]'
            (or pip install viser)", after "``what``: " where given (the option or file that needs it).
            An installed package that fails to import raises its own error.
    """
    top = name.split(".")[0]
    if top not in EXTRAS:
        raise ValueError(f"{top} is not one of tinode's lazily imported packages ({', '.join(EXTRAS)})")
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name is None or exc.name.split(".")[0] != top:
            raise         # the package is there; something it imports is missing
        prefix = f"{what}: " if what else ""
        raise TinodeError(f"{prefix}{top} is not installed: {install_hint(top)}") from None
