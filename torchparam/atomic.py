"""Atomic file writes: a temporary file, synced and renamed over the old one, or nothing at all."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import IO

from torchparam.errors import OutputError


def write_atomically(path: Path, write: Callable[[IO[bytes]], object], sync: bool = True) -> None:
    """Write ``path`` through ``write(file)`` into ``path.tmp``, then rename it over ``path``.

    A kill or an error during the write leaves the previous ``path`` as it was and no temporary
    file behind (also when the write is interrupted by ``KeyboardInterrupt``).

    Args:
        path: the file to write.
        write: writes the whole content into the open binary file it is handed.
        sync: ``fsync`` before the rename, so the new file survives a power failure too.

    Raises:
        OutputError: naming the file, when it cannot be written (a full disk, a read-only folder).
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        try:
            with open(tmp, "wb") as f:
                write(f)
                f.flush()
                if sync:
                    os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    except OSError as error:
        raise OutputError(f"cannot write {path}: {error.strerror or error}") from error
