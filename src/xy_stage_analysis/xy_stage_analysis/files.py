"""Writing results so that a failure (a full disk, a signal) never leaves a file that looks
complete: each file is written under a temporary name in its own folder, flushed, and then
renamed into place (``os.replace`` is atomic on one file system). No ROS.
"""
from __future__ import annotations

import errno
import json
import os
import secrets
from pathlib import Path

NO_SPACE_ERRNOS = {errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)}


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` whole or not at all (a partial write is removed). The
    temporary file is named before it is made, inside the ``try`` that removes it: an
    interrupt between any two bytecodes (a signal's KeyboardInterrupt) leaves nothing."""
    path = Path(path)
    # 128 random bits: no other file has this name; created exclusively ("x"), readable as
    # the umask allows (results are not private)
    temporary = path.parent / f".{path.name}.{secrets.token_hex(16)}.part"
    try:
        with open(temporary, "xb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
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
