"""A one-line progress display on stderr, and log lines that do not tear it.

On a terminal the status line is redrawn in place (at most a few times a
second); when stderr is a file or a pipe it is written as a plain line every
``log_every`` seconds instead, so long runs leave a readable log.
"""

from __future__ import annotations

import shutil
import sys
import time


def format_duration(seconds: float) -> str:
    """'1h02m', '4m05s' or '12s' for a duration in seconds."""
    seconds = max(0, int(round(seconds)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    if h:
        return f"{h}h{m:02d}m"
    if m:
        return f"{m}m{s:02d}s"
    return f"{s}s"


class Progress:
    """Status line plus log lines on one stream.

    Args:
        stream: where to write (default stderr).
        enabled: False makes every call a no-op (other ranks of a distributed run).
        refresh: minimum seconds between redraws on a terminal.
        log_every: seconds between status lines when the stream is not a terminal.
    """

    def __init__(self, stream=None, enabled: bool = True, refresh: float = 0.2, log_every: float = 30.0):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = refresh if self.tty else log_every
        self._last = float("-inf")
        self._shown = ""

    @staticmethod
    def bar(fraction: float, width: int = 20) -> str:
        """'[#####.....]  25%' for a fraction in [0, 1]."""
        fraction = min(max(fraction, 0.0), 1.0)
        full = int(fraction * width)
        return "[" + "#" * full + "." * (width - full) + f"] {100 * fraction:3.0f}%"

    def due(self) -> bool:
        """True when a status update would be shown now (lets callers skip building it)."""
        return self.enabled and time.monotonic() - self._last >= self.interval

    def status(self, text: str, force: bool = False) -> None:
        """Show ``text`` as the current status (rate-limited unless ``force``)."""
        if not self.enabled or not (force or self.due()):
            return
        self._last = time.monotonic()
        if self.tty:
            cols = shutil.get_terminal_size((100, 20)).columns - 1
            self._shown = text[:cols]
            self.stream.write("\r\x1b[K" + self._shown)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def line(self, text: str) -> None:
        """Print a permanent line above the status line."""
        if not self.enabled:
            return
        if self.tty and self._shown:
            self.stream.write("\r\x1b[K" + text + "\n" + self._shown)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the status line (on a terminal) so later output starts on a fresh line."""
        if self.enabled and self.tty and self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = ""
