"""Where the commands write: the default folder names, paths checked before any work
starts (never overwrite), folders built under a temporary name and put in place whole at
the end, so that a failure (a full disk, a signal, an error) leaves nothing that looks
complete, and the one line that says why a write failed. Single files:
``files.write_*_atomic``. No ROS.
"""
from __future__ import annotations

import contextlib
import datetime
import os
import secrets
import shutil
import tempfile
from pathlib import Path

from xy_stage_analysis.files import is_no_space, no_space_message


RUNS_FOLDER = Path("runs")          # default parent of run folders (run, resim)
REPORTS_FOLDER = Path("reports")    # default parent of report folders


class OutputError(ValueError):
    """An output path that cannot be used: it exists, is not a folder, cannot be written."""


def dated_folder(parent: Path, *parts: str) -> Path:
    """A command's default output folder: ``parent/<YYYYmmdd-HHMMSS>[-part...]`` in local
    time, e.g. ``runs/20250101-120000-star-afsmc-lockstep``."""
    return Path(parent) / "-".join((datetime.datetime.now().strftime("%Y%m%d-%H%M%S"), *parts))


def nearest_existing(path: Path) -> Path:
    """``path`` itself if it exists, else its closest ancestor that does."""
    path = Path(os.path.abspath(path))
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_writable_folder(folder: Path, what: str) -> None:
    """Refuse ``folder`` (an existing one) unless a file can be made in it: a probe folder
    is created and removed at once (as root, permission bits alone say little)."""
    if not folder.is_dir():
        raise OutputError(f"{what}: {folder} is not a folder")
    try:
        probe = tempfile.mkdtemp(prefix=".xystage-probe-", dir=folder)
    except OSError as exc:
        if is_no_space(exc):
            raise
        raise OutputError(f"{what}: cannot write in {folder} ({exc.strerror or exc})") from exc
    os.rmdir(probe)


def check_new_folder(out: Path, what: str, empty_ok: bool) -> None:
    """An output folder: new (its missing parents are made when it is written) or, with
    ``empty_ok``, an existing empty folder; never anything with contents. Checked to be
    writable where it will be made. Without ``empty_ok`` it is a run folder (``xystage
    run``, ``resim``), always made new. The one never-overwrite check of every command."""
    out = Path(out)
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise OutputError(f"{what}: {out} exists and is not a folder (never overwritten)")
        if not empty_ok:
            raise OutputError(f"{what}: {out} exists already; choose a new folder "
                              "(runs are never overwritten)")
        if any(out.iterdir()):
            raise OutputError(f"{what}: {out} exists and is not empty; choose a new or empty "
                              "folder (results are never overwritten)")
        check_writable_folder(out, what)
        return
    ancestor = nearest_existing(out.parent)
    if not ancestor.is_dir():
        raise OutputError(f"{what}: {ancestor} is not a folder, so {out} cannot be made")
    check_writable_folder(ancestor, what)


def check_new_file(path: Path, what: str) -> Path:
    """An output file in an existing, writable folder: new, or a regular file that is
    replaced whole. Returns the path to write (a symbolic link is followed)."""
    path = Path(path)
    target = Path(os.path.realpath(path))
    if target.is_dir():
        raise OutputError(f"{what} {path}: is a folder; give a file path in an existing folder")
    if not target.parent.is_dir():
        raise OutputError(f"{what} {path}: no folder {path.parent}; give a file path in an "
                          "existing folder")
    if target.exists() and not target.is_file():
        raise OutputError(f"{what} {path}: exists and is not a regular file (a device, a pipe "
                          "or a socket is never replaced)")
    check_writable_folder(target.parent, what)
    return target


def _missing_parents(folder: Path) -> list[Path]:
    """``folder`` and those of its parents that do not exist, outermost first."""
    missing = []
    while not folder.exists() and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    return missing[::-1]


@contextlib.contextmanager
def staged_folder(out: Path):
    """Yield a temporary folder to write the results into; when the block ends without an
    error they become ``out``: a new folder is renamed into place, and into an existing
    empty folder (a mount point, say) the files are moved one by one. On any failure,
    Ctrl-C and SIGTERM included, everything written is removed, and so are the parent
    folders made for it: nothing is left under the name the user gave.

    Every folder it makes is named before it is made, inside the ``try`` that removes it:
    a signal's KeyboardInterrupt can come between any two bytecodes (Python runs the
    handler in the main thread whichever thread the signal reached, so blocking it in one
    thread does not keep it out), and one after a ``mkdir`` returned but before its result
    was stored would leave that folder behind."""
    out = Path(out)
    existing = out.is_dir()
    made = _missing_parents(out.parent)
    # 128 random bits: no other folder has this name (mkdtemp's retry is not needed)
    work = (out if existing else out.parent) / f".{out.name}.{secrets.token_hex(16)}.part"
    try:
        for directory in made:
            directory.mkdir(exist_ok=True)
        work.mkdir()                   # 0777 & ~umask: results are not private
        yield work
        if existing:
            moved = []
            try:
                for item in sorted(work.iterdir()):
                    os.replace(item, out / item.name)
                    moved.append(out / item.name)
            except BaseException:
                for item in moved:
                    shutil.rmtree(item) if item.is_dir() else item.unlink()
                raise
            work.rmdir()
        else:
            work.rename(out)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        _remove_made(made)
        raise


def _remove_made(made: list[Path]) -> None:
    for directory in reversed(made):
        with contextlib.suppress(OSError):
            directory.rmdir()


def os_error_in(exc: BaseException) -> OSError | None:
    """The OSError behind ``exc`` (itself, or its cause or context), if there is one:
    some writers wrap the error of the file system in their own."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, OSError):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


class WriteFailed(Exception):
    """Writing the results at ``path`` failed with the OSError ``error`` (and what was
    begun was removed); its text is ``write_failure``'s one line."""

    def __init__(self, path: str | Path, error: OSError):
        super().__init__(path, error)
        self.path, self.error = path, error

    def __str__(self) -> str:
        return write_failure(self.error, self.path)


@contextlib.contextmanager
def writing(out: str | Path, keep: tuple = ()):
    """A failed write inside the block (an OSError, or an error a writer raised because of
    one) becomes ``WriteFailed(out, error)``; ``cli.main`` prints it in one line, exit 1.
    Errors of the types in ``keep`` (bad input) pass unchanged. What the block had begun is
    its own to remove (``staged_folder``)."""
    try:
        yield
    except (WriteFailed, *keep):
        raise
    except Exception as exc:
        error = os_error_in(exc)
        if error is None:
            raise
        raise WriteFailed(out, error) from exc


def write_failure(exc: OSError, path: str | Path | None = None, prefer_path: bool = False) -> str:
    """One line for an OSError while writing ``path``: "PATH: no space left on device" for
    a full disk (else the error's own file name), otherwise the file the error names (else
    ``path``) and the system's reason. ``prefer_path``: name ``path`` in every case (an
    atomic write fails on its temporary name, which says less)."""
    if is_no_space(exc):
        return no_space_message(exc, path)
    where = (path or exc.filename) if prefer_path else (exc.filename or path)
    return f"{where or '(output)'}: {exc.strerror or exc}"
