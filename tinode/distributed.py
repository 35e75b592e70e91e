"""Data-parallel training under torchrun: which process this is, and the few collectives it needs.

``torchrun --nproc_per_node K -m tinode.cli train ...`` sets WORLD_SIZE, RANK
and LOCAL_RANK; :class:`World` joins the process group (gloo on the CPU, nccl
on CUDA). Outside torchrun it is a world of one and every collective is a no-op.
Gradients are averaged with one flat all_reduce per step rather than through
DistributedDataParallel, because the ml objective evaluates the network
through ``condition``/``dynamics`` and autograd.grad, which DDP's forward
hooks do not see.
"""

from __future__ import annotations

import os

import torch
import torch.distributed as dist

from .device import parse, select
from .errors import SettingError


def rank_device(spec: str | None, local_rank: int, local_ranks: int, gpus: int) -> str | None:
    """The device choice (a :func:`tinode.device.select` value) of one rank of a node.

    One process (``local_ranks`` 1) keeps ``spec`` (None: ``TINODE_ARCH``, else auto). Several ranks on a
    node each take their own GPU, rank i GPU i (torch's numbering, within CUDA_VISIBLE_DEVICES), when the
    choice is cuda or auto and the node has a GPU; auto without one is the CPU for every rank.

    Args:
        spec: the --device value; local_rank, local_ranks: this rank and the ranks on its node
            (torchrun's LOCAL_RANK, LOCAL_WORLD_SIZE); gpus: the CUDA GPUs torch sees here.
    Raises:
        SettingError: ("device") an unknown choice; one GPU (cuda:N) named for several ranks; fewer GPUs
            than ranks on the node (NCCL refuses two ranks on one GPU).
    """
    if local_ranks <= 1:
        return spec
    text = spec if spec is not None else os.environ.get("TINODE_ARCH", "auto") or "auto"
    kind, index = parse(text)
    if kind in ("cpu", "vulkan") or (kind == "auto" and gpus == 0):
        return "cpu" if kind == "auto" else kind
    if index is not None:
        raise SettingError("device", f"{text} puts all {local_ranks} ranks of this node on one GPU; give cuda "
                                     "(rank i on GPU i) or cpu")
    if gpus == 0:
        return "cuda"  # tinode.device.select says that there is no CUDA GPU
    if gpus < local_ranks:
        raise SettingError("device", f"{text}: {local_ranks} ranks on this node, but torch sees {gpus} CUDA GPU(s)"
                                     f"{_visible()}; each rank needs a GPU of its own: start at most {gpus} per "
                                     f"node (torchrun --nproc_per_node {gpus}), or train with --device cpu")
    return f"cuda:{local_rank}"


def _visible() -> str:
    visible = os.environ.get("CUDA_VISIBLE_DEVICES")
    return "" if visible is None else f" (CUDA_VISIBLE_DEVICES={visible})"


def gpu_count() -> int:
    """CUDA GPUs torch sees (within CUDA_VISIBLE_DEVICES); 0 without CUDA."""
    try:
        return torch.cuda.device_count() if torch.cuda.is_available() else 0
    except Exception:  # a broken CUDA install reads as no GPU  # noqa: BLE001
        return 0


class World:
    """This process's place in a (possibly) data-parallel run started by torchrun.

    With WORLD_SIZE > 1 in the environment the process group is joined (gloo
    on the CPU, nccl on CUDA); otherwise every collective is a no-op.

    Args:
        device_name: 'auto', 'cpu', 'cuda' or 'cuda:N' (None: ``TINODE_ARCH``, else auto); under
            torchrun each rank takes its node's GPU number LOCAL_RANK (:func:`rank_device`).
    Attributes:
        selected: the process's :class:`tinode.device.Device` (Taichi's dataset FK runs there too);
        device: its torch.device, where the networks and batches live.
    Raises:
        SettingError: ("device") see :func:`rank_device` and :func:`tinode.device.select`.
    """

    def __init__(self, device_name: str | None = None):
        self.size = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        local_ranks = max(local_rank + 1, int(os.environ.get("LOCAL_WORLD_SIZE", "1"))) if self.size > 1 else 1
        spec = rank_device(device_name, local_rank, local_ranks, gpu_count() if local_ranks > 1 else 0)
        self.selected = select(spec)
        self.device = self.selected.torch
        if self.size > 1:
            if self.device.type == "cuda":
                torch.cuda.set_device(self.device)
            if not dist.is_initialized():
                dist.init_process_group("nccl" if self.device.type == "cuda" else "gloo")

    @property
    def main(self) -> bool:
        """True on rank 0, the one that validates, prints and writes files."""
        return self.rank == 0

    def agree(self, progress: float, stop: bool) -> tuple[float, bool]:
        """Rank 0's progress and whether any rank wants to stop, the same on every rank.

        The learning rate follows progress, so every replica must use rank 0's
        value to stay identical.
        """
        if self.size == 1:
            return progress, stop
        t = torch.tensor([progress if self.main else 0.0, float(stop)], dtype=torch.float64,
                         device=self.device)
        dist.all_reduce(t)
        return float(t[0]), bool(t[1] > 0)

    def average_gradients(self, params) -> None:
        """Replace each gradient with its mean over the ranks (one flat all_reduce)."""
        if self.size == 1:
            return
        grads = [p.grad for p in params]
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat)
        flat /= self.size
        offset = 0
        for g in grads:
            g.copy_(flat[offset:offset + g.numel()].view_as(g))
            offset += g.numel()

    def broadcast(self, module) -> None:
        """Give every rank rank 0's parameters."""
        if self.size == 1:
            return
        for p in module.state_dict().values():
            dist.broadcast(p, 0)

    def barrier(self) -> None:
        """Wait until every rank gets here.

        Trainers meet here before leaving: rank 0 still validates and writes
        the model after the last step, and a gloo peer that tears its group
        down meanwhile can abort the other process ("terminate called without
        an active exception": 1 two-rank run in 12 without the barrier, 1 in 530
        with it, on the 2-core CPU machine).
        """
        if self.size > 1:
            dist.barrier()

    def close(self) -> None:
        """Leave the process group (when one was joined)."""
        if self.size > 1:
            if dist.is_initialized():
                dist.destroy_process_group()
