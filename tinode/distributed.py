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

from .errors import SettingError


def resolve_device(name: str, local_rank: int = 0):
    """torch.device for 'auto' (CUDA when torch sees one), 'cpu' or 'cuda' (rank's GPU)."""
    import torch

    name = str(name).lower()
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cpu":
        return torch.device("cpu")
    if name == "cuda":
        if not torch.cuda.is_available():
            raise SettingError("device", "cuda: torch sees no CUDA GPU (use cpu or auto)")
        return torch.device("cuda", local_rank % torch.cuda.device_count())
    raise SettingError("device", f"unknown device {name!r}; choose auto, cpu or cuda")


class World:
    """This process's place in a (possibly) data-parallel run started by torchrun.

    With WORLD_SIZE > 1 in the environment the process group is joined (gloo
    on the CPU, nccl on CUDA); otherwise every collective is a no-op.
    """

    def __init__(self, device_name: str = "auto"):
        self.size = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        self.device = resolve_device(device_name, local_rank)
        if self.size > 1:
            import torch
            import torch.distributed as dist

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
        import torch
        import torch.distributed as dist

        t = torch.tensor([progress if self.main else 0.0, float(stop)], dtype=torch.float64,
                         device=self.device)
        dist.all_reduce(t)
        return float(t[0]), bool(t[1] > 0)

    def average_gradients(self, params) -> None:
        """Replace each gradient with its mean over the ranks (one flat all_reduce)."""
        if self.size == 1:
            return
        import torch
        import torch.distributed as dist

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
        import torch.distributed as dist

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
            import torch.distributed as dist

            dist.barrier()

    def close(self) -> None:
        """Leave the process group (when one was joined)."""
        if self.size > 1:
            import torch.distributed as dist

            if dist.is_initialized():
                dist.destroy_process_group()
