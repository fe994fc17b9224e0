"""Writing a small state file so that a crash or a power cut leaves either the old or the new file, whole."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path


def write_durably(path: Path, text: str, prefix: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, fsync it, rename it over ``path``, sync the folder.

    A failed write leaves ``path`` as it was and removes the temporary file; the error is raised."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:  # the rename itself survives power loss only once the directory is synced
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass
