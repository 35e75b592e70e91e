"""When a training run reports, saves and stops: intervals, running means of the loss, deferred interrupts."""

from __future__ import annotations

import contextlib
import signal
import threading
import time

from .optional import require
from .settings import parse_interval


class RunningMean:
    """Running mean of detached loss tensors, summed on their device (no sync per step)."""

    def __init__(self, device, total: float = 0.0, n: int = 0):
        torch = require("torch")
        self.device = device
        self.total, self.n = torch.tensor(float(total), device=device), int(n)

    def add(self, value) -> None:
        self.total += value
        self.n += 1

    def mean(self) -> float | None:
        return float(self.total) / self.n if self.n else None

    def reset(self) -> None:
        self.total.zero_()
        self.n = 0

    def state(self) -> list:
        """[sum, count] as plain numbers (for the model file)."""
        return [float(self.total), self.n]


class Every:
    """An interval in steps (due at multiples of it, so resumed runs keep the grid) or seconds; 0: never."""

    def __init__(self, spec: str, setting: str, step: int):
        self.kind, self.value = parse_interval(spec, setting)
        self.last_step, self.last_time = step, time.monotonic()

    def due(self, step: int) -> bool:
        if self.value <= 0:
            return False
        if self.kind == "steps":
            return step // self.value > self.last_step // self.value
        return time.monotonic() - self.last_time >= self.value

    def mark(self, step: int) -> None:
        self.last_step, self.last_time = step, time.monotonic()


@contextlib.contextmanager
def deferred_interrupt():
    """Turn the first SIGINT/SIGTERM into a flag checked between steps; a second one interrupts at once."""
    hit = {"signal": None}
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return

    def handler(signum, frame):
        if hit["signal"] is not None:
            raise KeyboardInterrupt
        hit["signal"] = signum

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield lambda: hit["signal"] is not None
    finally:
        for s, h in old.items():
            signal.signal(s, h)
