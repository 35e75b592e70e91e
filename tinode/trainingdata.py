"""Where training batches come from: fresh FK samples drawn on the fly, or stored data shards.

Both give (normalized joints, [condition of each factor]) float32 tensors on
the training device (see :class:`tinode.chainflow.FlowInputs`); both are fixed
by (seed, rank, step), which is what makes a resumed run continue the exact
stream (see :mod:`tinode.train`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .distributed import World
from .errors import SettingError

# Keeps the frame noise's random stream apart from the shards' (seeded by (seed, index)).
_NOISE_STREAM = 7


def prepare(inputs, q: np.ndarray, pose: np.ndarray, device, rng: np.random.Generator):
    """Normalized joints (N, dof) and each factor's (N, cond_dim) condition as float32 tensors on device.

    ``rng`` draws the frame noise of :class:`tinode.chainflow.FlowInputs`.
    """
    import torch

    qn, conds = inputs(np.asarray(q, dtype=np.float64), pose, rng)
    return torch.from_numpy(qn).to(device), [torch.from_numpy(c).to(device) for c in conds]


class FreshSamples:
    """Training pairs drawn on the fly, ``chunk`` at a time (one FK launch each).

    Rank r's j-th chunk is data shard j * world + r of the run's seed, so the
    stream is fixed by (seed, rank, step) and ``cache`` receives exactly the
    shards `tinode data --shard-size CHUNK --seed SEED` would write.
    """

    def __init__(self, robot, inputs, seed: int, chunk: int, world: World, cache: Path | None = None):
        from .datasets.shards import shard_meta

        self.robot, self.inputs, self.seed, self.chunk, self.world, self.cache = robot, inputs, seed, chunk, world, cache
        if cache is not None:
            try:
                cache.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise SettingError("cache", f"{cache}: cannot create the directory: {exc}") from None
        self.meta = shard_meta(robot)
        self._chunks: dict[int, tuple] = {}

    def _get(self, j: int):
        from .datasets.shards import draw, shard_name, write_shard

        if j not in self._chunks:
            index = j * self.world.size + self.world.rank
            q, pose = draw(self.robot.uniform, self.robot.chain, self.seed, index, self.chunk)
            if self.cache is not None and not (self.cache / shard_name(index)).exists():
                write_shard(self.cache / shard_name(index), q, pose, self.meta, self.seed, index)
            self._chunks = {k: v for k, v in self._chunks.items() if k == j - 1}
            rng = np.random.default_rng((self.seed, index, _NOISE_STREAM))
            self._chunks[j] = prepare(self.inputs, q, pose, self.world.device, rng)
        return self._chunks[j]

    def batch(self, step: int, size: int, generator):
        """(size, dof) normalized joints and the factors' (size, cond_dim) conditions of this rank's step."""
        import torch

        start, parts = step * size, []
        while size > 0:
            j, off = divmod(start, self.chunk)
            take = min(size, self.chunk - off)
            qn, conds = self._get(j)
            parts.append((qn[off:off + take], [c[off:off + take] for c in conds]))
            start, size = start + take, size - take
        if len(parts) == 1:
            return parts[0]
        return (torch.cat([p[0] for p in parts]),
                [torch.cat([p[1][i] for p in parts]) for i in range(len(parts[0][1]))])


class StoredSamples:
    """Training pairs from a data directory, read once; each step draws a batch with replacement."""

    def __init__(self, robot, inputs, directory: Path, world: World, seed: int):
        from .datasets.shards import read_dataset, shard_meta

        q, pose = read_dataset(directory, shard_meta(robot))
        # Stored samples keep one draw of frame noise each: the set is read once.
        self.qn, self.conds = prepare(inputs, q, pose, world.device, np.random.default_rng((seed, _NOISE_STREAM)))
        self.n = q.shape[0]

    def batch(self, step: int, size: int, generator):
        """``size`` rows drawn with ``generator`` (seeded per step by the trainer): (qn, cond) tensors."""
        import torch

        idx = torch.randint(0, self.n, (size,), generator=generator, device=self.qn.device)
        return self.qn[idx], [c[idx] for c in self.conds]
