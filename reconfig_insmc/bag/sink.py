"""
The file sink of a recording: every write reaches the operating system at once.

:class:`DirectSink` writes with ``os.write`` on an unbuffered descriptor, so a finished chunk
is in the kernel's hands as soon as mcap writes it, and a process killed at any moment (even
``SIGKILL``) loses at most the chunk in progress (:mod:`reconfig_insmc.bag.writer`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Optional

__all__ = ["DirectSink"]


class DirectSink:
    """Unbuffered file sink: every write() reaches the OS at once (survives SIGKILL)."""

    def __init__(self, path: Path, overwrite: bool):
        """Create ``path`` (replace it if ``overwrite``, else FileExistsError if it exists)."""
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        self._fd: Optional[int] = os.open(path, flags | getattr(os, "O_CLOEXEC", 0), 0o644)
        self._position = 0

    def write(self, data: Any) -> int:
        """Write all of ``data`` (bytes-like); return its length."""
        view = memoryview(data).cast("B")
        total = len(view)
        while view:
            written = os.write(self._fd, view)  # type: ignore[arg-type]
            view = view[written:]
        self._position += total
        return total

    def tell(self) -> int:
        """Return the bytes written so far."""
        return self._position

    def flush(self) -> None:
        """Do nothing: every write has reached the operating system already."""

    def fsync(self) -> None:
        """Hand what was written to the disk (``os.fsync``)."""
        if self._fd is not None:
            os.fsync(self._fd)

    def close(self) -> None:
        """Close the file; idempotent."""
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)
