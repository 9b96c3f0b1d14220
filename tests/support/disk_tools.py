"""Test helpers for full disks: a real tiny tmpfs (root only), filled to the last byte, and
an injected ENOSPC at the point where every atomic write makes its data durable."""
import contextlib
import errno
import os
import subprocess

import pytest


@contextlib.contextmanager
def tiny_tmpfs(folder, size: str = "2m"):
    """Mount a tmpfs of ``size`` on ``folder`` (made if missing) for the block; skips the
    test where mounting is not permitted (not root, no CAP_SYS_ADMIN). Always unmounted."""
    os.makedirs(folder, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip() or done.returncode}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


def fill(folder, name="filler", leave: int = 0):
    """Fill the file system of ``folder`` with one file, leaving ``leave`` bytes free (as
    near as its block size allows); returns the file."""
    path = os.path.join(folder, name)
    with open(path, "wb") as f:
        try:
            while True:
                free = os.statvfs(folder).f_bavail * os.statvfs(folder).f_frsize
                if free <= leave:
                    break
                f.write(b"\0" * min(1 << 16, free - leave))
                f.flush()
        except OSError as exc:
            assert exc.errno == errno.ENOSPC, exc
    return path


def no_space_on_fsync(monkeypatch):
    """Every ``os.fsync`` (``files.write_bytes_atomic`` calls it before the rename) fails as
    on a full disk."""
    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(os, "fsync", full)
