"""``njit`` for the project's numerical cores, with a compile cache that cannot go stale.

numba's on-disk cache (``cache=True``) checks only the source file of the function it
compiled. The batch loop in one file inlines the plant and the control laws of others:
after a change to the plant, the cached loop would still run the old plant. So the cache
lives in a folder named by a digest of every source file of the packages that hold
kernels (``KERNEL_PACKAGES``): any change to any of them starts a new cache. Folders
unused for ``STALE_DAYS`` are removed (another checkout on the same machine may still use
a recent one). ``NUMBA_CACHE_DIR``, when set, is used as it is. No ROS import.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import time
from pathlib import Path

import numba
from numba.core import config

KERNEL_PACKAGES = ("xy_stage_sim", "afsmc_controller", "contour_planner", "xy_stage_bringup",
                   "stage_contract")
STALE_DAYS = 7


def source_digest(packages=KERNEL_PACKAGES) -> str:
    """SHA-256 (16 hex digits) over the names and contents of the packages' .py files."""
    digest = hashlib.sha256()
    for package in packages:
        spec = importlib.util.find_spec(package)      # finds, does not import, the package
        if spec is None or not spec.submodule_search_locations:
            continue
        for folder in spec.submodule_search_locations:
            for path in sorted(Path(folder).rglob("*.py")):
                digest.update(f"{package}/{path.relative_to(folder)}\0".encode())
                digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "xy-stage" / "numba"


def configure_cache() -> str:
    """Point numba's cache at the folder of the current sources; returns that folder."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return os.environ["NUMBA_CACHE_DIR"]
    if config.CACHE_DIR and Path(config.CACHE_DIR).parent == cache_root():
        return config.CACHE_DIR                       # done already in this process
    root = cache_root()
    folder = root / source_digest()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        os.utime(folder)                              # in use: not stale
        for other in root.iterdir():
            if other != folder and time.time() - other.stat().st_mtime > STALE_DAYS * 86400:
                shutil.rmtree(other, ignore_errors=True)
    except OSError:
        return ""                                     # not writable: compile every time
    config.CACHE_DIR = str(folder)
    return config.CACHE_DIR


def njit(*args, **kwargs):
    """``numba.njit``, with ``cache=True`` kept in the folder of ``configure_cache``."""
    if kwargs.get("cache"):
        configure_cache()
    return numba.njit(*args, **kwargs)


def specialised(kernel, *example_args):
    """The compiled function of ``kernel`` for the types of ``example_args``, to be called
    without numba's type dispatch; ``kernel`` itself if it is not compiled.

    A call through the dispatcher first works out the numba type of every argument. For
    the kernels that take a parameter record (a NamedTuple of ~40 fields) that is most of
    a call: ``controller_step`` costs ~14 us through the dispatcher and ~2-4 us through its
    compiled entry point (measured here). The nodes call their per-tick kernel with the
    same records every tick, so they call it this way. The entry point converts each
    argument to the type it was compiled for (an int where a float was is taken as
    float()): call it only with arguments of the examples' types, and ask again for a
    record of other types. The kernel is compiled (or loaded from the cache) here."""
    if not isinstance(kernel, numba.core.registry.CPUDispatcher):
        return kernel
    kernel(*example_args)
    types = tuple(kernel.typeof_pyval(arg) for arg in example_args)
    return kernel.overloads[types].entry_point
