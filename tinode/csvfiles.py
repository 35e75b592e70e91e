"""CSV in and out: joints and poses by column name, errors that name file, line and column.

Readers map columns by name, so column order never matters. Writers go
through a temporary file, so a failed run leaves no half-written output.
"""

from __future__ import annotations

import csv
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import TinodeError
from .atomic import atomic_path

POSE_FIELDS = ("x", "y", "z", "qw", "qx", "qy", "qz")
# Columns tinode writes beside joints and poses; readers skip them so one
# command's output feeds another (solve -> fk, fk -> solve).
BOOKKEEPING = frozenset({"target", "solution", "waypoint", "path", "pos_err_mm", "rot_err_deg", "success",
                         "clearance_mm", "free"})


@dataclass
class Table:
    """A CSV file read as text: header, cells, and the file line of each row."""

    path: str
    header: list[str]
    rows: list[list[str]]
    lines: list[int]

    def index(self, name: str) -> int:
        return self.header.index(name)

    def floats(self, names) -> np.ndarray:
        """(rows, len(names)) float64 from the named columns; non-numbers and NaN/inf are errors."""
        cols = [self.index(n) for n in names]
        out = np.empty((len(self.rows), len(cols)))
        for r, (row, line) in enumerate(zip(self.rows, self.lines)):
            for c, (col, name) in enumerate(zip(cols, names)):
                cell = row[col].strip()
                try:
                    value = float(cell)
                except ValueError:
                    raise TinodeError(f"{self.path}:{line}: column {name!r}: {cell!r} is not a number") from None
                if not np.isfinite(value):
                    raise TinodeError(f"{self.path}:{line}: column {name!r}: {cell!r} is not finite")
                out[r, c] = value
        return out


def read_table(path: str | Path) -> Table:
    """Read a CSV file with a header row; blank lines are skipped, ragged rows are errors."""
    return next(iter_tables(path, rows=None))


def iter_tables(path: str | Path, rows: int | None, skip: int = 0):
    """Read a CSV file as consecutive tables of at most ``rows`` data rows (None: all in one).

    The first ``skip`` data rows are passed over unparsed (a resumed job's
    finished chunks). Errors are those of :func:`read_table`; a ragged row is
    reported when its table is reached.
    """
    path = str(path)
    try:
        fh = open(path, newline="", encoding="utf-8-sig")
    except FileNotFoundError:
        raise TinodeError(f"{path}: no such file") from None
    except OSError as exc:
        raise TinodeError(f"{path}: cannot read: {exc}") from None
    with fh:
        reader = csv.reader(fh)
        header, block, lines, seen = None, [], [], 0
        try:
            for row in reader:
                if not any(cell.strip() for cell in row):
                    continue
                if header is None:
                    header = [cell.strip() for cell in row]
                    dupes = sorted({h for h in header if header.count(h) > 1})
                    if dupes:
                        raise TinodeError(f"{path}:{reader.line_num}: duplicate column {dupes[0]!r}")
                    continue
                seen += 1
                if seen <= skip:
                    continue
                if len(row) != len(header):
                    raise TinodeError(f"{path}:{reader.line_num}: {len(row)} fields, the header has {len(header)}")
                block.append(row)
                lines.append(reader.line_num)
                if rows is not None and len(block) == rows:
                    yield Table(path, header, block, lines)
                    block, lines = [], []
        except UnicodeDecodeError as exc:
            raise TinodeError(f"{path}: cannot read: {exc}") from None
    if header is None:
        raise TinodeError(f"{path}: empty file (expected a header row)")
    if seen == 0:
        raise TinodeError(f"{path}: no data rows below the header")
    if block or rows is None:
        yield Table(path, header, block, lines)


def _check_columns(table: Table, wanted: list[str], what: str) -> None:
    missing = [n for n in wanted if n not in table.header]
    extra = [h for h in table.header if h not in wanted and h not in BOOKKEEPING]
    if missing:
        # An unknown column beside a missing one is most likely the same name misspelt.
        typo = f"; the file has unknown column {extra[0]!r} instead" if extra else ""
        raise TinodeError(f"{table.path}:1: missing column {missing[0]!r}{typo} ({what}: {', '.join(wanted)})")
    if extra:
        raise TinodeError(f"{table.path}:1: unknown column {extra[0]!r} ({what}: {', '.join(wanted)})")


def read_joints(path: str | Path, joint_names) -> tuple[np.ndarray, list[int]]:
    """Joint configurations from a CSV whose header names the joints.

    Returns:
        (N, dof) float64 in ``joint_names`` order, and the file line of each row.
    """
    table = read_table(path)
    return joints_from_table(table, joint_names), table.lines


def joints_from_table(table: Table, joint_names) -> np.ndarray:
    """(rows, dof) float64 joint values of a table, columns by name in ``joint_names`` order."""
    names = list(joint_names)
    _check_columns(table, names, "the joints are")
    return table.floats(names)


def pose_columns(ee_links, prefixed: bool) -> list[str]:
    """Column names of one target row: x..qz, or LINK.x..LINK.qz per end effector."""
    if not prefixed:
        return list(POSE_FIELDS)
    return [f"{link}.{f}" for link in ee_links for f in POSE_FIELDS]


def read_poses(path: str | Path, ee_links) -> tuple[np.ndarray, list[int]]:
    """Target poses from a CSV, columns by name (x, y, z, qw, qx, qy, qz; LINK.-prefixed
    for several end effectors, optional for one). Quaternions are normalized.

    Returns:
        (N, n_ee, 7) float64 poses, and the file line of each row.
    """
    table = read_table(path)
    return poses_from_table(table, ee_links), table.lines


def poses_from_table(table: Table, ee_links) -> np.ndarray:
    """(rows, n_ee, 7) float64 poses of a table (see :func:`read_poses`), quaternions normalized."""
    ee_links = list(ee_links)
    prefixed = len(ee_links) > 1 or any(h.startswith(f"{ee_links[0]}.") for h in table.header)
    names = pose_columns(ee_links, prefixed)
    if prefixed and len(ee_links) > 1 and all(f in table.header for f in POSE_FIELDS):
        raise TinodeError(f"{table.path}:1: the model has {len(ee_links)} end effectors; name the "
                          f"columns per link ({names[0]}, ...), not plain x, y, z")
    _check_columns(table, names, "pose columns are")
    values = table.floats(names).reshape(len(table.rows), len(ee_links), 7)
    norms = np.linalg.norm(values[..., 3:], axis=-1)
    bad = np.argwhere(norms < 1e-9)
    if bad.size:
        r, e = bad[0]
        raise TinodeError(f"{table.path}:{table.lines[r]}: column {names[7 * e + 3]!r}: "
                          "zero quaternion (qw, qx, qy, qz all 0)")
    values[..., 3:] /= norms[..., None]
    return values


def format_rows(header, columns) -> str:
    """CSV text: ``columns`` is a list of 1-D arrays (one per header name).

    Floats are written with repr, the shortest text that reads back as the same
    float64; integer and bool columns as integers.
    """
    cols = []
    for c in columns:
        c = np.asarray(c)
        if c.dtype.kind in "biu":
            cols.append([str(int(v)) for v in c.tolist()])
        else:
            cols.append([repr(float(v)) for v in c.tolist()])
    lines = [",".join(header)]
    lines.extend(",".join(row) for row in zip(*cols))
    return "\n".join(lines) + "\n"


def write_csv(path: str | Path | None, header, columns) -> None:
    """Write CSV to ``path`` atomically, or to stdout when ``path`` is None or '-'."""
    text = format_rows(header, columns)
    if path is None or str(path) == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
