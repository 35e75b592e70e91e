"""Chunks of a big job on Ray actors, on this machine or a cluster (the optional ``[ray]`` extra).

Each actor holds one worker (:mod:`tinode.workers`), so a model is loaded
once per actor, not per chunk; the driver keeps a few chunks in flight per
actor and takes the results back in chunk order, so the output is written
exactly as a single-process run writes it.
"""

from __future__ import annotations

import collections
import math
import os
from typing import Iterable, Iterator

from .errors import TinodeError
from .jobs import Done, Work
from .optional import require

# Chunks queued per actor: one computing, one waiting, so an actor never idles
# while the driver stores a result.
IN_FLIGHT = 2


def make_pool(worker, address: str | None, actors: int | None = None, threads: int | None = None,
              gpus: bool = False):
    """A :class:`RayPool` for ``address`` ('local' or a cluster address), or None when ``address`` is None;
    ``gpus``: the job runs on CUDA, so each actor is given a share of a GPU."""
    if address is None:
        return None
    return RayPool(worker, address, actors, threads or 1, gpus)


def gpu_share(gpus: float, actors: int) -> float:
    """The GPUs each of ``actors`` actors asks Ray for when a cluster has ``gpus``: a whole GPU while there are
    enough, else an equal fraction (rounded down to Ray's 1e-4 granularity, so every actor fits).

    Ray gives an actor that asks for no GPU an empty CUDA_VISIBLE_DEVICES, and one that asks for a share
    the GPU it took it from, which the actor's torch and Taichi then see as GPU 0.
    """
    if gpus <= 0:
        return 0.0
    return min(1.0, math.floor(gpus / actors * 1e4) / 1e4)


def thread_env(threads: int) -> dict:
    """Environment that holds torch, OpenMP and Taichi to ``threads`` CPU threads in a new process.

    An actor is given that many CPUs; without it each thread pool would claim every core of its node.
    """
    n = str(int(threads))
    return {"OMP_NUM_THREADS": n, "MKL_NUM_THREADS": n, "TI_CPU_MAX_NUM_THREADS": n}


class RayPool:
    """Run a worker's chunks on Ray actors, results in chunk order.

    Args:
        worker: a picklable worker (called with :class:`tinode.jobs.Work`, returns :class:`tinode.jobs.Done`).
        address: 'local' starts Ray on this machine; anything else is passed to ``ray.init(address=...)``.
        actors: how many actors (default: the cluster's CPUs divided by ``threads``).
        threads: CPU threads (and CPUs reserved) per actor.
        gpus: the worker runs on CUDA: each actor asks for a GPU, or a share of one
            (:func:`gpu_share`); by default there is one actor per GPU.
    Raises:
        TinodeError: Ray is not installed, the cluster cannot be reached, or it has no GPU for ``gpus``.
    """

    def __init__(self, worker, address: str = "local", actors: int | None = None, threads: int = 1,
                 gpus: bool = False):
        ray = require("ray", "--ray")
        self.ray = ray
        env = {**thread_env(threads), "ENABLE_TAICHI_HEADER_PRINT": "0",
               **{k: v for k, v in os.environ.items() if k.startswith(("TINODE_", "TI_OFFLINE"))}}
        try:
            if not ray.is_initialized():
                ray.init(address=None if address == "local" else address, include_dashboard=False,
                         log_to_driver=False, configure_logging=False, runtime_env={"env_vars": env})
        except Exception as exc:  # Ray raises ConnectionError, RuntimeError, ValueError for a bad address
            raise TinodeError(f"--ray {address}: cannot start or join Ray: {exc}") from None
        resources = ray.cluster_resources()
        share = 0.0
        if gpus:
            have = resources.get("GPU", 0)
            if have < 1:
                raise TinodeError(f"--ray {address}: the Ray cluster has no GPU for a CUDA --device "
                                  "(use --device cpu, or start Ray's nodes with their GPUs)")
            count = actors or int(have)
            share = gpu_share(have, count)
        else:
            count = actors or max(1, int(resources.get("CPU", 1)) // threads)
        host = ray.remote(num_cpus=threads, num_gpus=share)(_Host)
        self.actors = [host.remote(worker) for _ in range(count)]

    def map(self, work: Iterable[Work]) -> Iterator[Done]:
        """Each chunk's result, in the order of ``work``."""
        pending = collections.deque()
        work = iter(work)
        turn = 0
        for item in work:
            pending.append(self.actors[turn % len(self.actors)].run.remote(item))
            turn += 1
            if len(pending) >= IN_FLIGHT * len(self.actors):
                yield self._get(pending.popleft())
        while pending:
            yield self._get(pending.popleft())

    def _get(self, ref) -> Done:
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.RayTaskError as exc:
            cause = exc.cause if isinstance(exc.cause, TinodeError) else None
            if cause is not None:
                raise cause from None
            raise


class _Host:
    """A Ray actor's state: one worker, called per chunk."""

    def __init__(self, worker):
        self.worker = worker

    def run(self, work: Work) -> Done:
        return self.worker(work)
