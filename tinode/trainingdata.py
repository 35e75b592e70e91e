"""Where training batches come from: fresh FK samples drawn on the fly, stored data shards, or
another model's samples paired with their latents.

Each gives (normalized joints, [condition of each factor]) float32 tensors on
the training device (see :class:`tinode.chainflow.FlowInputs`), the pairs their
latents too; each is fixed by (seed, rank, step), which is what makes a resumed
run continue the exact stream (see :mod:`tinode.train`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .chainflow import ChainSampler
from .datasets.shards import draw, read_dataset, shard_meta, shard_name, write_shard
from .distributed import World
from .errors import SettingError
from .solver import raw_integrator

# Keep the frame noise's and the paired latents' random streams apart from the shards' (seeded by
# (seed, index)).
_NOISE_STREAM = 7
_LATENT_STREAM = 11
# Pairs a model samples per call while drawing them: a progress update every few seconds.
_PAIRS_AT_ONCE = 8192


def prepare(inputs, q: np.ndarray, pose: np.ndarray, device, rng: np.random.Generator):
    """Normalized joints (N, dof) and each factor's (N, cond_dim) condition as float32 tensors on device.

    ``rng`` draws the frame noise of :class:`tinode.chainflow.FlowInputs`.
    """
    qn, conds = inputs(np.asarray(q, dtype=np.float64), pose, rng)
    return torch.from_numpy(qn).to(device), [torch.from_numpy(c).to(device) for c in conds]


class FreshSamples:
    """Training pairs drawn on the fly, ``chunk`` at a time (one FK launch each).

    Rank r's j-th chunk is data shard j * world + r of the run's seed, so the
    stream is fixed by (seed, rank, step) and ``cache`` receives exactly the
    shards `tinode data --shard-size CHUNK --seed SEED` would write.
    """

    def __init__(self, robot, inputs, seed: int, chunk: int, world: World, cache: Path | None = None, sample=None):
        self.robot, self.inputs, self.seed, self.chunk, self.world, self.cache = robot, inputs, seed, chunk, world, cache
        # ``sample(n, rng)``: the configurations to learn (Robot.uniform unless told).
        self.sample = robot.uniform if sample is None else sample
        if cache is not None:
            try:
                cache.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise SettingError("cache", f"{cache}: cannot create the directory: {exc}") from None
        self.meta = shard_meta(robot)
        self._chunks: dict[int, tuple] = {}

    def _get(self, j: int):
        if j not in self._chunks:
            index = j * self.world.size + self.world.rank
            q, pose = draw(self.sample, self.robot.chain, self.seed, index, self.chunk)
            if self.cache is not None and not (self.cache / shard_name(index)).exists():
                write_shard(self.cache / shard_name(index), q, pose, self.meta, self.seed, index)
            self._chunks = {k: v for k, v in self._chunks.items() if k == j - 1}
            rng = np.random.default_rng((self.seed, index, _NOISE_STREAM))
            self._chunks[j] = prepare(self.inputs, q, pose, self.world.device, rng)
        return self._chunks[j]

    def batch(self, step: int, size: int, generator):
        """(size, dof) normalized joints and the factors' (size, cond_dim) conditions of this rank's step."""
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
        q, pose = read_dataset(directory, shard_meta(robot))
        # Stored samples keep one draw of frame noise each: the set is read once.
        self.qn, self.conds = prepare(inputs, q, pose, world.device, np.random.default_rng((seed, _NOISE_STREAM)))
        self.n = q.shape[0]

    def batch(self, step: int, size: int, generator):
        """``size`` rows drawn with ``generator`` (seeded per step by the trainer): (qn, cond) tensors."""
        idx = torch.randint(0, self.n, (size,), generator=generator, device=self.qn.device)
        return self.qn[idx], [c[idx] for c in self.conds]


class DistilledPairs:
    """Another model's samples, each with the latent it came from: a distillation's training pairs.

    Flow matching on independent pairs (a configuration, a fresh latent) learns
    where configurations lie, and a step of its integrator averages over all
    the configurations a latent might go to. Pairs of a trained model's own map
    (latent z, the joints its flow carries z to for a target) give every latent
    one destination, so a smaller network learns where the model sends it and
    paths that cross less, which few integration steps follow (docs/training.md,
    "Distilled start flows").

    The ``n`` targets are the poses of the run's shards (index ``j * world + rank``
    for this rank's j-th chunk, as :class:`FreshSamples` draws them), the latents
    z ~ N(0, I), and the model samples them with its measured raw integrator,
    all drawn once, here; each step then draws a batch with replacement. The
    factors' conditions are computed from the model's joints, so each factor of
    the run is taught where the model goes from where the model's joints above it went.

    Args:
        robot, inputs: the run's Robot and FlowInputs.
        model: the IKModel whose flow is distilled (the same robot).
        seed, n, chunk, world: the run's seed, pairs per rank, samples per draw, World.
        progress: where the drawing reports (a tinode.progress.Progress), or None.

    Attributes:
        qn, conds, z: the pairs' normalized joints, conditions and latents, tensors on the
            training device; poses: their (n, n_ee, 7) float32 targets; n: their count.
    """

    def __init__(self, robot, inputs, model, seed: int, n: int, chunk: int, world: World, progress=None):
        dev = world.device
        on_cpu = dev.type == "cpu"
        # On a CPU the kernels and pieces of "auto"; elsewhere the networks run where training does.
        sampler = ChainSampler(model.robot, model.space, model.flow if on_cpu else model.flow.to(dev),
                               backend="auto" if on_cpu else "torch")
        method, steps = raw_integrator(model)
        q_all, pose_all, z_all = [], [], []
        for j, a in enumerate(range(0, n, chunk)):
            index = j * world.size + world.rank
            _, pose = draw(robot.uniform, robot.chain, seed, index, min(chunk, n - a))
            z = np.random.default_rng((seed, index, _LATENT_STREAM)).standard_normal(
                (len(pose), robot.dof)).astype(np.float32)
            pose_all.append(pose)
            z_all.append(z)
            for b in range(0, len(pose), _PAIRS_AT_ONCE):
                part = slice(b, b + _PAIRS_AT_ONCE)
                q_all.append(sampler.sample(pose[part].astype(np.float64), z[part], steps, method))
                if progress is not None:
                    done = a + min(b + _PAIRS_AT_ONCE, len(pose))
                    progress.status(f"distill {progress.bar(done / n)} {done:,}/{n:,} pairs from {model.path.name}")
        q, pose, z = np.concatenate(q_all), np.concatenate(pose_all), np.concatenate(z_all)
        self.qn, self.conds = prepare(inputs, q, pose, dev, np.random.default_rng((seed, _NOISE_STREAM)))
        self.z = torch.from_numpy(z).to(dev)
        self.poses = pose                    # (n, n_ee, 7) float32, the targets of the pairs, host memory
        self.n = len(q)

    def batch(self, step: int, size: int, generator):
        """``size`` pairs drawn with ``generator`` (seeded per step by the trainer): (qn, conds, z) tensors."""
        idx = torch.randint(0, self.n, (size,), generator=generator, device=self.qn.device)
        return self.qn[idx], [c[idx] for c in self.conds], self.z[idx]
