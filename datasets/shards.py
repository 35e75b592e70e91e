"""(q, pose) training pairs in HDF5 shards: drawn, written atomically, verified on read.

A shard holds ``n`` joint configurations drawn uniformly within the limits and
the end-effector poses FK gives them:

- dataset ``q`` (n, dof) and dataset ``pose`` (n, n_ee, 7) (x, y, z, qw, qx, qy,
  qz), chunked, float32 or float64;
- attributes: format name and version, the robot's fingerprint, name, joint
  names and end effectors, the seed and shard index that drew it, the sample
  count, and the sha256 of both arrays, so a truncated or altered shard is
  refused instead of read.

Shard ``i`` of seed ``s`` is drawn from ``numpy.random.default_rng([s, i])``,
so a shard is reproducible on its own and a data set can be extended or
regenerated shard by shard. Training on the fly draws the same stream, which
makes its ``--cache`` output the shards ``tinode data`` would write.

This module knows no Robot: callers pass the compiled chain, the sampler and
the metadata as plain values (:func:`shard_meta` reads the metadata off any
object with a Robot's four attributes).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import SettingError, TinodeError
from ..atomic import atomic_path
from ..optional import require
from ..kernels import fk as _fk

FORMAT = "tinode-shard"
FORMAT_VERSION = 1
PATTERN = "shard-*.h5"
DTYPES = {"float32": np.float32, "float64": np.float64}

Sampler = Callable[[int, np.random.Generator], np.ndarray]


@dataclass(frozen=True)
class ShardMeta:
    """What identifies the robot a shard belongs to (``Robot.fingerprint`` and friends)."""

    fingerprint: str
    robot: str
    joint_names: tuple[str, ...]
    ee_links: tuple[str, ...]

    def describe(self) -> str:
        return f"robot {self.robot!r} with end effector(s) {', '.join(self.ee_links)}"


def shard_meta(robot) -> ShardMeta:
    """The ShardMeta of a Robot (any object with its ``fingerprint``, ``name``, ``joint_names``, ``ee_links``)."""
    return ShardMeta(fingerprint=robot.fingerprint, robot=robot.name, joint_names=robot.joint_names,
                     ee_links=robot.ee_links)


def shard_name(index: int) -> str:
    """File name of shard ``index`` inside a data directory."""
    return f"shard-{index:05d}.h5"


def draw(sample: Sampler, chain: _fk.Chain, seed: int, index: int, n: int,
         dtype=np.float32) -> tuple[np.ndarray, np.ndarray]:
    """Shard ``index`` of ``seed``: (n, dof) configurations and their (n, n_ee, 7) poses.

    ``sample(n, rng)`` draws configurations (``Robot.uniform``). q is rounded to
    ``dtype`` first and FK runs in float64 on the rounded values, so stored
    poses are those of the stored joints to the last digit of ``dtype``.
    """
    rng = np.random.default_rng([seed, index])
    q = np.asarray(sample(n, rng)).astype(dtype)
    pose, _ = _fk.forward(chain, q.astype(np.float64))
    return q, pose.astype(dtype)


def _checksum(q: np.ndarray, pose: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in (q, pose):
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def write_shard(path: str | Path, q: np.ndarray, pose: np.ndarray, meta: ShardMeta, seed: int,
                index: int) -> Path:
    """Write one shard atomically (a reader never sees a partial file); returns its path."""
    h5py = require("h5py")
    path = Path(path)
    n = q.shape[0]
    if pose.shape[0] != n or q.ndim != 2 or pose.ndim != 3:
        raise ValueError(f"q {q.shape} and pose {pose.shape} do not pair up")
    chunk_rows = max(1, min(n, 65536))
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("q", data=q, chunks=(chunk_rows, q.shape[1]))
            f.create_dataset("pose", data=pose, chunks=(chunk_rows,) + pose.shape[1:])
            attrs = {"format": FORMAT, "format_version": FORMAT_VERSION,
                     "fingerprint": meta.fingerprint, "robot": meta.robot,
                     "joint_names": json.dumps(list(meta.joint_names)),
                     "ee_links": json.dumps(list(meta.ee_links)),
                     "seed": int(seed), "index": int(index), "count": int(n),
                     "sha256": _checksum(q, pose)}
            f.attrs.update(attrs)
    return path


def read_shard(path: str | Path, meta: ShardMeta | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read and verify one shard: ((n, dof) q, (n, n_ee, 7) pose) in the stored dtype.

    Raises:
        TinodeError: unreadable or truncated file, another format version,
            another robot than ``meta`` (when given), or a checksum mismatch.
    """
    h5py = require("h5py")
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            attrs = dict(f.attrs)
            if attrs.get("format") != FORMAT:
                raise TinodeError(f"{path}: not a tinode data shard (no format={FORMAT!r} attribute)")
            version = int(attrs.get("format_version", -1))
            if version != FORMAT_VERSION:
                raise TinodeError(f"{path}: shard format version {version}; this tinode reads version "
                                  f"{FORMAT_VERSION} (regenerate it with `tinode data`)")
            q, pose = f["q"][()], f["pose"][()]
    except TinodeError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise TinodeError(f"{path}: not a readable data shard (truncated or corrupt?): {first}") from None
    if meta is not None and attrs.get("fingerprint") != meta.fingerprint:
        ees = ", ".join(json.loads(attrs.get("ee_links", "[]")))
        raise TinodeError(f"{path}: shard was drawn for robot {attrs.get('robot')!r} with end effector(s) "
                          f"{ees} (fingerprint {str(attrs.get('fingerprint'))[:12]}), not for "
                          f"{meta.describe()} (fingerprint {meta.fingerprint[:12]})")
    if q.shape[0] != attrs.get("count") or pose.shape[0] != q.shape[0]:
        raise TinodeError(f"{path}: shard holds {q.shape[0]} rows, its header says {attrs.get('count')}")
    if _checksum(q, pose) != attrs.get("sha256"):
        raise TinodeError(f"{path}: shard checksum mismatch: the file is corrupt; regenerate it")
    return q, pose


def shard_paths(directory: str | Path) -> list[Path]:
    """The shard files of a data directory, in index order.

    Raises:
        TinodeError: the directory is missing, unreadable or holds no shards.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise TinodeError(f"{directory}: no such data directory")
    try:
        paths = sorted(directory.glob(PATTERN))
    except OSError as exc:
        raise TinodeError(f"{directory}: cannot list the data directory: {exc}") from None
    if not paths:
        raise TinodeError(f"{directory}: no data shards ({PATTERN}) in the directory; write some with "
                          "`tinode data`")
    return paths


def read_dataset(directory: str | Path, meta: ShardMeta) -> tuple[np.ndarray, np.ndarray]:
    """Every shard of ``directory``, verified and concatenated: ((N, dof) q, (N, n_ee, 7) pose)."""
    parts = [read_shard(p, meta) for p in shard_paths(directory)]
    return np.concatenate([q for q, _ in parts]), np.concatenate([p for _, p in parts])


def write_dataset(directory: str | Path, sample: Sampler, chain: _fk.Chain, meta: ShardMeta, samples: int,
                  shard_size: int = 262144, seed: int = 0, dtype: str = "float32",
                  progress: Callable[[int, int], None] | None = None) -> list[Path]:
    """Draw ``samples`` pairs into shards of ``shard_size`` rows (the last may be shorter).

    Args:
        directory: created if missing; shards are named :func:`shard_name`.
        sample, chain, meta: the robot, as plain values (``Robot.uniform``,
            ``Robot.chain``, fingerprint and names).
        samples, shard_size: total pairs and pairs per shard (>= 1 each).
        seed: shard i draws from ``default_rng([seed, i])``.
        dtype: 'float32' or 'float64' storage.
        progress: called as progress(samples_done, samples) after each shard.
    Returns:
        the paths written, in index order.
    """
    for setting, value in (("samples", samples), ("shard_size", shard_size)):
        if value < 1:
            raise SettingError(setting, f"must be at least 1, got {value}")
    if dtype not in DTYPES:
        raise SettingError("dtype", f"must be one of {', '.join(DTYPES)}, got {dtype!r}")
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TinodeError(f"{directory}: cannot create the data directory: {exc}") from None
    written, done = [], 0
    for index in range((samples + shard_size - 1) // shard_size):
        n = min(shard_size, samples - done)
        q, pose = draw(sample, chain, seed, index, n, DTYPES[dtype])
        written.append(write_shard(directory / shard_name(index), q, pose, meta, seed, index))
        done += n
        if progress is not None:
            progress(done, samples)
    return written
