"""Result files by extension: .csv (one row per solution), .npz and .h5 (arrays).

Every writer goes through a temporary file and a rename, so an interrupted or
failed command never leaves a half-written result.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .errors import TinodeError
from .fileio import atomic_path
from .tables import write_csv

FORMATS = (".csv", ".npz", ".h5", ".hdf5")


def check_output_path(path) -> None:
    """Refuse an output extension we cannot write, before any work is done."""
    if path is None or str(path) == "-":
        return
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise TinodeError(f"{path}: unknown output format {suffix or '(none)'!r}; use .csv, .npz or .h5")


def write_output(path, columns: dict, arrays: dict, attrs: dict) -> None:
    """Write a result.

    Args:
        path: file name (.csv, .npz, .h5/.hdf5) or None / '-' for CSV on stdout.
        columns: name -> 1-D array, the CSV table in column order.
        arrays: name -> N-D array, stored as they are in .npz and .h5.
        attrs: JSON-ready metadata (joint names, model, settings): .h5 attributes,
            a JSON string entry 'meta' in .npz; not written to CSV.
    """
    check_output_path(path)
    suffix = "" if path is None or str(path) == "-" else Path(path).suffix.lower()
    if suffix in ("", ".csv"):
        write_csv(path, list(columns), list(columns.values()))
    elif suffix == ".npz":
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, meta=np.array(json.dumps(attrs)), **arrays)
    else:
        import h5py
        with atomic_path(path) as tmp:
            with h5py.File(tmp, "w") as f:
                for name, value in arrays.items():
                    f.create_dataset(name, data=value)
                for name, value in attrs.items():
                    f.attrs[name] = value if isinstance(value, (int, float, str)) else json.dumps(value)
