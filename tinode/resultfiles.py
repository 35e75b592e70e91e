"""Result files by extension: .csv (one row per solution), .npz and .h5 (arrays), written a chunk at a time.

A result is a sequence of chunks whose arrays concatenate along their first
axis: CSV rows are appended, HDF5 datasets grow, .npz members are streamed
into the zip, so no writer holds more than one chunk. Every file writer goes
through a temporary file and a rename, so an interrupted or failed command
never leaves a half-written result.
"""

from __future__ import annotations

import json
import sys
import zipfile
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from .atomic import atomic_path
from .csvfiles import format_rows
from .errors import TinodeError
from .optional import require

FORMATS = (".csv", ".npz", ".h5", ".hdf5")

# (arrays of one chunk, its first row in the whole result) -> CSV columns, name -> 1-D array.
Columns = Callable[[dict, int], dict]


def check_output_path(path) -> None:
    """Refuse an output extension we cannot write, before any work is done."""
    if path is None or str(path) == "-":
        return
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise TinodeError(f"{path}: unknown output format {suffix or '(none)'!r}; use .csv, .npz or .h5")


def write_output(path, columns: dict, arrays: dict, attrs: dict) -> None:
    """Write a result held in memory.

    Args:
        path: file name (.csv, .npz, .h5/.hdf5) or None / '-' for CSV on stdout.
        columns: name -> 1-D array, the CSV table in column order.
        arrays: name -> N-D array, stored as they are in .npz and .h5.
        attrs: JSON-ready metadata (joint names, model, settings): .h5 attributes,
            a JSON string entry 'meta' in .npz; not written to CSV.
    """
    write_chunks(path, lambda: iter([arrays]), attrs, lambda _arrays, _start: columns)


def write_chunks(path, chunks: Callable[[], Iterable[dict]], attrs: dict, columns: Columns) -> None:
    """Write a result from its chunks, one chunk in memory at a time.

    Args:
        path: as for :func:`write_output`.
        chunks: returns an iterator over the chunks' arrays (name -> array of at
            least one dimension, the same names and trailing shapes in every chunk). CSV and HDF5 call it
            once, so it may produce the chunks as they are computed; .npz calls it
            once per array and then needs the chunks stored.
        attrs: as for :func:`write_output`.
        columns: the CSV columns of a chunk, given its arrays and the index of its
            first row (counted along the arrays' first axis) in the whole result.
    """
    check_output_path(path)
    suffix = "" if path is None or str(path) == "-" else Path(path).suffix.lower()
    if suffix == "":
        _write_csv(sys.stdout, chunks(), columns)
        sys.stdout.flush()
        return
    with atomic_path(path) as tmp:
        if suffix == ".csv":
            with open(tmp, "w", encoding="utf-8", newline="") as fh:
                _write_csv(fh, chunks(), columns)
        elif suffix == ".npz":
            _write_npz(tmp, chunks, attrs)
        else:
            _write_h5(tmp, chunks(), attrs)


def _write_csv(fh, chunks, columns: Columns) -> None:
    start, header = 0, None
    for arrays in chunks:
        cols = columns(arrays, start)
        text = format_rows(list(cols), list(cols.values()))
        if header is None:
            header = text[:text.index("\n") + 1]
            fh.write(header)
        fh.write(text[len(header):])
        start += _rows(arrays)


def _write_h5(tmp, chunks, attrs: dict) -> None:
    h5py = require("h5py")
    with h5py.File(tmp, "w") as f:
        for name, value in attrs.items():
            f.attrs[name] = value if isinstance(value, (int, float, str)) else json.dumps(value)
        for arrays in chunks:
            for name, value in arrays.items():
                value = np.asarray(value)
                if name not in f:
                    f.create_dataset(name, data=value, maxshape=(None, *value.shape[1:]), chunks=True)
                    continue
                data = f[name]
                at = data.shape[0]
                data.resize(at + value.shape[0], axis=0)
                data[at:] = value


def _write_npz(tmp, chunks, attrs: dict) -> None:
    # The same layout np.savez writes (stored .npy members), one member at a time:
    # a first pass over the chunks finds each array's total length for its header.
    shapes, dtypes = {}, {}
    for arrays in chunks():
        for name, value in arrays.items():
            value = np.asarray(value)
            if name in shapes:
                shapes[name] = (shapes[name][0] + value.shape[0], *shapes[name][1:])
            else:
                shapes[name], dtypes[name] = value.shape, value.dtype
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        with zf.open("meta.npy", "w", force_zip64=True) as fh:
            np.lib.format.write_array(fh, np.array(json.dumps(attrs)), allow_pickle=False)
        for name, shape in shapes.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                header = {"descr": np.lib.format.dtype_to_descr(dtypes[name]), "fortran_order": False,
                          "shape": shape}
                np.lib.format.write_array_header_2_0(fh, header)
                for arrays in chunks():
                    fh.write(np.ascontiguousarray(arrays[name], dtype=dtypes[name]).tobytes())


def _rows(arrays: dict) -> int:
    return int(np.shape(next(iter(arrays.values())))[0])
