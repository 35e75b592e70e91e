"""HDF5 data shards: contents against FK, reproducibility, and refusal of bad shards."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from tinode import TinodeError, load_robot
from tinode.cli.main import cli
from tinode.datasets.shards import (FORMAT_VERSION, draw, read_dataset, read_shard, shard_meta, shard_name,
                                    write_dataset, write_shard)
from tinode.trainingdata import FreshSamples
from tinode.chainflow import FlowInputs
from tinode.factors import split
from tinode.folding import FlowSpace
from tinode.distributed import World


@pytest.fixture(scope="module")
def planar():
    return load_robot("planar3")


def _write(robot, directory, samples=1000, shard_size=300, seed=5, dtype="float32"):
    return write_dataset(directory, robot.uniform, robot.chain, shard_meta(robot), samples, shard_size, seed, dtype)


def test_shards_hold_uniform_configurations_and_their_fk(planar, tmp_path):
    seen = []
    paths = write_dataset(tmp_path, planar.uniform, planar.chain, shard_meta(planar), 1000, 300, 5,
                          progress=lambda done, total: seen.append((done, total)))
    assert [p.name for p in paths] == [shard_name(i) for i in range(4)]
    assert seen == [(300, 1000), (600, 1000), (900, 1000), (1000, 1000)]
    q, pose = read_dataset(tmp_path, shard_meta(planar))
    assert q.shape == (1000, 3) and pose.shape == (1000, 1, 7) and q.dtype == np.float32
    assert planar.within_limits(q).all()
    # Uniform within the limits: each joint's mean and spread match U(lower, upper).
    mid, half = (planar.upper + planar.lower) / 2, (planar.upper - planar.lower) / 2
    u = (q - mid) / half
    assert np.all(np.abs(u.mean(0)) < 0.1) and np.all(np.abs(u.std(0) - 1 / np.sqrt(3)) < 0.05)
    # Poses are FK (float64) of the stored joints, rounded to float32.
    np.testing.assert_allclose(pose, planar.fk(q.astype(np.float64)), atol=1e-6)
    with h5py.File(paths[1], "r") as f:
        assert f.attrs["fingerprint"] == planar.fingerprint
        assert f.attrs["seed"] == 5 and f.attrs["index"] == 1 and f.attrs["count"] == 300
        assert f.attrs["format_version"] == FORMAT_VERSION
        assert f["q"].chunks is not None


def test_shards_are_reproducible_one_by_one(planar, tmp_path):
    _write(planar, tmp_path / "a", seed=5)
    _write(planar, tmp_path / "b", seed=5)
    _write(planar, tmp_path / "c", seed=6)
    a = read_shard(tmp_path / "a" / shard_name(2))
    b = read_shard(tmp_path / "b" / shard_name(2))
    c = read_shard(tmp_path / "c" / shard_name(2))
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.allclose(a[0], c[0])
    q, _ = draw(planar.uniform, planar.chain, 5, 2, 300)
    np.testing.assert_array_equal(q, a[0])


def test_training_cache_equals_tinode_data(planar, tmp_path):
    """On-the-fly training draws shard j of its seed and --cache writes exactly that shard."""
    space = FlowSpace.of(planar)
    inputs = FlowInputs(planar, space, split(planar))
    fresh = FreshSamples(planar, inputs, seed=9, chunk=256, world=World("cpu"), cache=tmp_path / "cache")
    qn, (cond,) = fresh.batch(step=1, size=200, generator=None)  # rows 200..399: shards 0 and 1
    assert qn.shape == (200, 3) and cond.shape == (200, 9)
    _write(planar, tmp_path / "data", samples=512, shard_size=256, seed=9)
    for i in (0, 1):
        cached = read_shard(tmp_path / "cache" / shard_name(i), shard_meta(planar))
        written = read_shard(tmp_path / "data" / shard_name(i), shard_meta(planar))
        np.testing.assert_array_equal(cached[0], written[0])
        np.testing.assert_array_equal(cached[1], written[1])
    q_all = np.concatenate([read_shard(tmp_path / "data" / shard_name(i))[0] for i in (0, 1)])
    np.testing.assert_allclose(qn.numpy(), space.normalize(q_all[200:400].astype(np.float64)), atol=1e-6)


def test_truncated_shard_is_refused(planar, tmp_path):
    (path,) = _write(planar, tmp_path, samples=100, shard_size=100)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(TinodeError, match="truncated or corrupt"):
        read_shard(path)


def test_altered_shard_fails_its_checksum(planar, tmp_path):
    (path,) = _write(planar, tmp_path, samples=100, shard_size=100)
    with h5py.File(path, "r+") as f:
        f["q"][3, 1] = f["q"][3, 1] + 0.5
    with pytest.raises(TinodeError, match="checksum"):
        read_shard(path)


def test_shard_of_another_robot_or_version_is_refused(planar, tmp_path):
    (path,) = _write(planar, tmp_path, samples=50, shard_size=50)
    panda = load_robot("panda")
    with pytest.raises(TinodeError, match="drawn for robot 'planar3'.*not for robot 'panda'"):
        read_shard(path, shard_meta(panda))
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = FORMAT_VERSION + 1
    with pytest.raises(TinodeError, match=f"format version {FORMAT_VERSION + 1}"):
        read_shard(path, shard_meta(planar))


def test_directory_errors(planar, tmp_path):
    with pytest.raises(TinodeError, match="no such data directory"):
        read_dataset(tmp_path / "missing", shard_meta(planar))
    with pytest.raises(TinodeError, match="no data shards"):
        read_dataset(tmp_path, shard_meta(planar))
    with pytest.raises(TinodeError, match="not a tinode data shard"):
        with h5py.File(tmp_path / shard_name(0), "w") as f:
            f["q"] = np.zeros((2, 3))
        read_dataset(tmp_path, shard_meta(planar))


def test_write_is_atomic(planar, tmp_path):
    q, pose = draw(planar.uniform, planar.chain, 0, 0, 10)
    with pytest.raises(ValueError):
        write_shard(tmp_path / "x.h5", q, pose[:5], shard_meta(planar), 0, 0)
    assert list(tmp_path.iterdir()) == []


def test_cli_data_writes_shards(planar, tmp_path):
    out = tmp_path / "d"
    result = CliRunner().invoke(cli, ["data", "planar3", "--samples", "700", "--shard-size", "300", "--seed",
                                      "3", "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == [shard_name(i) for i in range(3)]
    q, _ = read_dataset(out, shard_meta(planar))
    assert q.shape == (700, 3)
    assert "wrote 700 samples" in result.stderr
    bad = CliRunner().invoke(cli, ["data", "planar3", "--samples", "0", "-o", str(out)])
    assert bad.exit_code == 1 and bad.stderr.count("\n") == 1 and bad.stderr.startswith("error:")
