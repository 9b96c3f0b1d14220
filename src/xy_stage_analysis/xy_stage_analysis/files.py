"""Writing results so that a failure (a full disk, a signal) never leaves a file that looks
complete: each file is written under a temporary name in its own folder, flushed, and then
renamed into place (``os.replace`` is atomic on one file system). No ROS.
"""
from __future__ import annotations

import errno
import json
import os
import tempfile
from pathlib import Path

NO_SPACE_ERRNOS = {errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)}


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` whole or not at all (a partial write is removed)."""
    path = Path(path)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part",
                                         dir=path.parent)
    try:
        with os.fdopen(handle, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)      # mkstemp makes it 0600; results are not private
        os.replace(temporary, path)
    except BaseException:
        try:
            os.unlink(temporary)
        except FileNotFoundError:
            pass
        raise
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | Path, document, **kwargs) -> Path:
    return write_text_atomic(path, json.dumps(document, indent=2, **kwargs) + "\n")


def is_no_space(exc: BaseException) -> bool:
    """True for an OSError that says the disk (or the quota) is full."""
    return isinstance(exc, OSError) and exc.errno in NO_SPACE_ERRNOS


def no_space_message(exc: OSError, path: str | Path | None = None) -> str:
    """One line: which path, and that there is no space left."""
    where = path or exc.filename or "(output)"
    return f"{where}: no space left on device"
