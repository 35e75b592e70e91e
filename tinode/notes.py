"""Notes to the user on stderr, each said once per process (a mesh not found, a chain that starts below a
free joint): facts worth knowing that are not errors."""

from __future__ import annotations

import sys

_said: set[str] = set()


def note(message: str) -> None:
    """Write ``note: MESSAGE`` to stderr unless this process already said it."""
    if message in _said:
        return
    _said.add(message)
    print(f"note: {message}", file=sys.stderr, flush=True)
