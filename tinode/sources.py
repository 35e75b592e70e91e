"""Inputs read in chunks: target poses and joint configurations from .csv, .npz or .h5.

A big job never holds its whole input: a :class:`Source` yields consecutive
chunks of rows and can start at any chunk (a resumed job). CSV columns are
found by name (:mod:`tinode.csvfiles`); array files hold one array, ``poses``
(or ``targets``, as `tinode solve` writes it) of shape (N, n_ee, 7) or
(N, 7 * n_ee), or ``joints`` of shape (..., dof) with the joint names in the
file (`joint_names`: an HDF5 attribute or the JSON ``meta`` entry of an
.npz, as tinode writes them) when their order is not the robot's.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from .csvfiles import iter_tables, joints_from_table, poses_from_table
from .errors import TinodeError
from .jobs import fingerprint
from .optional import require

ARRAY_FORMATS = (".npz", ".h5", ".hdf5")
POSE_ARRAYS = ("poses", "targets")
JOINT_ARRAYS = ("joints",)


@dataclass
class Chunk:
    """Rows ``start`` .. ``start + len(values)`` of a source.

    Attributes:
        index: chunk number (0-based).
        start: first row's index in the whole input.
        values: (rows, ...) float64 array.
        where: row -> text naming its place in the file ('poses.csv:12', 'poses.h5: row 7'), for errors.
    """

    index: int
    start: int
    values: np.ndarray
    where: Callable[[int], str]


class Source:
    """Rows of one input file, read a chunk at a time.

    Args:
        path: .csv, .npz, .h5 or .hdf5 file.
        kind: 'poses' (values (rows, n_ee, 7), unit quaternions) or 'joints' (values (rows, dof)).
        names: the end-effector links (poses) or joint names in the robot's order (joints).
    """

    def __init__(self, path, kind: str, names):
        self.path = str(path)
        self.kind = kind
        self.names = list(names)
        self.suffix = Path(self.path).suffix.lower()
        if not os.path.isfile(self.path):
            raise TinodeError(f"{self.path}: no such file")
        if self.suffix not in (".csv",) + ARRAY_FORMATS:
            raise TinodeError(f"{self.path}: unknown input format {self.suffix or '(none)'!r}; "
                              "use .csv, .npz or .h5")

    def fingerprint(self) -> dict:
        """What identifies this input for a resumed job (:func:`tinode.jobs.fingerprint`)."""
        return fingerprint(self.path)

    def count(self) -> int:
        """Number of rows (for CSV: non-blank lines below the header, counted without parsing)."""
        if self.suffix == ".csv":
            with open(self.path, "rb") as fh:
                lines = sum(1 for line in fh if line.strip(b", \t\r\n"))
            return max(lines - 1, 0)
        with _ArrayReader(self.path, self._array_names()) as reader:
            return reader.rows

    def chunks(self, rows: int, first: int = 0) -> Iterator[Chunk]:
        """Consecutive chunks of ``rows`` rows, starting at chunk number ``first``."""
        if self.suffix == ".csv":
            convert = poses_from_table if self.kind == "poses" else joints_from_table
            for i, table in enumerate(iter_tables(self.path, rows, skip=first * rows), start=first):
                lines = table.lines
                yield Chunk(i, i * rows, convert(table, self.names),
                            lambda r, lines=lines: f"{self.path}:{lines[r]}")
            return
        with _ArrayReader(self.path, self._array_names()) as reader:
            width = self._row_shape(reader)
            order = self._column_order(reader)
            for i in range(first, -(-reader.rows // rows)):
                start = i * rows
                block = reader.read(start, min(start + rows, reader.rows)).reshape(-1, *width)
                values = self._check(block[..., order] if order is not None else block, start)
                yield Chunk(i, start, values, lambda r, start=start: f"{self.path}: {reader.name} row {start + r}")

    def _array_names(self):
        return POSE_ARRAYS if self.kind == "poses" else JOINT_ARRAYS

    def _row_shape(self, reader) -> tuple:
        n = len(self.names)
        shape = reader.shape[1:]
        if self.kind == "poses":
            if shape not in ((n, 7), (7 * n,)):
                raise TinodeError(f"{self.path}: {reader.name} has shape {reader.shape}; the model has {n} end "
                                  f"effector(s): expected (N, {n}, 7) or (N, {7 * n})")
            return (n, 7)
        if not shape or shape[-1] != (len(reader.joint_names) if reader.joint_names else n):
            raise TinodeError(f"{self.path}: {reader.name} has shape {reader.shape}; expected (..., {n}) "
                              f"for the joints {', '.join(self.names)}")
        return (shape[-1],)

    def _column_order(self, reader):
        if self.kind != "joints" or not reader.joint_names or reader.joint_names == self.names:
            return None
        missing = [n for n in self.names if n not in reader.joint_names]
        if missing:
            raise TinodeError(f"{self.path}: joint_names lacks {missing[0]!r} (the joints are {', '.join(self.names)})")
        return [reader.joint_names.index(n) for n in self.names]

    def _check(self, values: np.ndarray, start: int) -> np.ndarray:
        values = np.array(values, dtype=np.float64)
        bad = np.argwhere(~np.isfinite(values.reshape(len(values), -1)))
        if bad.size:
            raise TinodeError(f"{self.path}: row {start + int(bad[0, 0])}: a value is not finite")
        if self.kind == "poses":
            norms = np.linalg.norm(values[..., 3:], axis=-1)
            zero = np.argwhere(norms < 1e-9)
            if zero.size:
                raise TinodeError(f"{self.path}: row {start + int(zero[0, 0])}: zero quaternion")
            values[..., 3:] /= norms[..., None]
        return values


class _ArrayReader:
    """Rows of the first of ``names`` found in an .npz or .h5 file, read by range without loading the rest.

    An .npz member is read sequentially from its zip entry (np.savez stores
    them uncompressed, so a seek is cheap), an HDF5 dataset by slicing.
    """

    def __init__(self, path: str, names):
        self.path, self.names = path, names
        self.joint_names = None

    def __enter__(self):
        if self.path.endswith(".npz"):
            self._open_npz()
        else:
            self._open_h5()
        return self

    def __exit__(self, *exc):
        self._file.close()

    def _missing(self, have):
        raise TinodeError(f"{self.path}: no array named {' or '.join(self.names)} "
                          f"(the file has {', '.join(sorted(have)) or 'none'})")

    def _open_h5(self):
        h5py = require("h5py")
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as exc:
            raise TinodeError(f"{self.path}: cannot read as HDF5: {exc}") from None
        name = next((n for n in self.names if n in self._file), None)
        if name is None:
            have = list(self._file.keys())
            self._file.close()
            self._missing(have)
        self.name, self._data = name, self._file[name]
        self.shape = tuple(self._data.shape)
        names = self._file.attrs.get("joint_names")
        self.joint_names = json.loads(names) if isinstance(names, str) else (list(names) if names is not None else None)

    def _open_npz(self):
        try:
            self._file = zipfile.ZipFile(self.path)
        except (OSError, zipfile.BadZipFile) as exc:
            raise TinodeError(f"{self.path}: cannot read as .npz: {exc}") from None
        members = {m.removesuffix(".npy"): m for m in self._file.namelist()}
        name = next((n for n in self.names if n in members), None)
        if name is None:
            self._file.close()
            self._missing(members)
        if "meta" in members:
            with self._file.open(members["meta"]) as fh:
                meta = np.lib.format.read_array(fh, allow_pickle=False)
            self.joint_names = json.loads(str(meta)).get("joint_names")
        self.name = name
        self._member = self._file.open(members[name])
        version = np.lib.format.read_magic(self._member)
        header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = header(self._member)
        if fortran or dtype.hasobject:
            raise TinodeError(f"{self.path}: {name} must be a C-ordered numeric array")
        self.shape, self._dtype, self._offset = tuple(shape), dtype, self._member.tell()

    @property
    def rows(self) -> int:
        return self.shape[0] if self.shape else 0

    def read(self, start: int, stop: int) -> np.ndarray:
        """Rows [start, stop) as an array."""
        if self.path.endswith(".npz"):
            row_bytes = int(np.prod(self.shape[1:], dtype=np.int64)) * self._dtype.itemsize
            self._member.seek(self._offset + start * row_bytes)
            raw = self._member.read((stop - start) * row_bytes)
            return np.frombuffer(raw, dtype=self._dtype).reshape(stop - start, *self.shape[1:])
        return self._data[start:stop]
