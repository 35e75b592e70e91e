"""Where the arrays live: one device for torch and the Taichi kernels, chosen once per process.

    dev = select("auto")        # 'auto', 'cpu', 'cuda' or 'cuda:N'
    dev.torch                   # torch.device('cuda', 0) or torch.device('cpu')
    dev.resident                # arrays stay on the device between kernels

``auto`` is a CUDA GPU when torch sees one and Taichi starts on it, else the
CPU. With no choice made, ``TINODE_ARCH`` decides as before (``auto``,
``cpu``, ``cuda``, ``vulkan``: Taichi's kernels on a Vulkan GPU, torch on the
CPU). GPU numbers are torch's, so they count within CUDA_VISIBLE_DEVICES;
Taichi is pointed at the same GPU through its TI_VISIBLE_DEVICE.

Taichi initializes once per process, so the first choice holds; asking for a
different one later is an error rather than a silent second device.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from .errors import SettingError
from .kernels import runtime
from .optional import require

CHOICES = ("auto", "cpu", "cuda", "cuda:N")

_selected: "Device | None" = None


@dataclass(frozen=True)
class Device:
    """A torch device and the Taichi arch that run one pipeline.

    Attributes:
        arch: Taichi's arch, 'cpu', 'cuda' or 'vulkan'.
        index: the CUDA GPU (torch's numbering), None off CUDA.
    """

    arch: str
    index: int | None = None

    @property
    def torch(self):
        """The torch.device that holds the pipeline's tensors (the CPU unless Taichi runs on CUDA)."""
        torch = require("torch")
        return torch.device("cuda", self.index or 0) if self.arch == "cuda" else torch.device("cpu")

    @property
    def resident(self) -> bool:
        """Whether kernels take the tensors themselves (on CUDA: no copy) rather than host arrays."""
        return self.arch == "cuda" or runtime.PASS_TENSORS_ON_CPU

    def __str__(self) -> str:
        if self.arch != "cuda":
            return self.arch
        return f"cuda:{self.index or 0} ({require('torch').cuda.get_device_name(self.index or 0)})"


def parse(spec: str) -> tuple[str, int | None]:
    """('auto' | 'cpu' | 'cuda' | 'vulkan', GPU index or None) of a device choice.

    Raises:
        SettingError: ("device") anything else, e.g. 'gpu' or 'cuda:x'.
    """
    text = str(spec).strip().lower()
    if text in ("auto", "cpu", "cuda", "vulkan"):
        return text, None
    if text.startswith("cuda:") and text[5:].isdigit():
        return "cuda", int(text[5:])
    raise SettingError("device", f"{spec!r} is not one of auto, cpu, cuda, cuda:N")


def select(spec: str | None = None) -> Device:
    """The process's device, chosen on the first call (``spec`` None: ``TINODE_ARCH``, else 'auto').

    Raises:
        SettingError: ("device") an unknown choice; CUDA asked for where torch sees no
            CUDA GPU, or a GPU number it does not have; a choice different from the one
            this process already made.
    """
    global _selected
    kind, index = parse(spec if spec is not None else os.environ.get("TINODE_ARCH", "auto") or "auto")
    if _selected is None and runtime.started() is not None:
        # A kernel ran before any choice was made (TINODE_ARCH decided).
        _selected = Device(runtime.started(), 0 if runtime.started() == "cuda" else None)
    if _selected is not None:
        if spec is None or kind == "auto" or (kind == _selected.arch and index in (None, _selected.index)):
            return _selected
        raise SettingError("device", f"{spec} asked for, but this process already runs on {_selected.arch}"
                                     f"{'' if _selected.index is None else f':{_selected.index}'}")
    if kind in ("cuda", "auto"):
        count = _cuda_count()
        if kind == "cuda" and count == 0:
            raise SettingError("device", f"{spec or 'cuda'}: torch sees no CUDA GPU on this machine "
                                         "(use cpu or auto)")
        if index is not None and index >= count:
            raise SettingError("device", f"{spec}: torch sees {count} CUDA GPU(s), numbered 0-{count - 1}")
        if count:
            try:
                runtime.start("cuda", index or 0)
                _selected = Device("cuda", index or 0)
                return _selected
            except runtime.ArchError as exc:
                if kind == "cuda":
                    raise SettingError("device", f"{spec}: {exc}") from None
    arch = runtime.start("vulkan" if kind == "vulkan" else "cpu")
    _selected = Device(arch)
    return _selected


def _cuda_count() -> int:
    try:
        torch = require("torch")
        return torch.cuda.device_count() if torch.cuda.is_available() else 0
    except Exception:  # a broken CUDA install reads as no GPU  # noqa: BLE001
        return 0

