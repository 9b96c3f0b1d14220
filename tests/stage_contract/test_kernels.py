"""The numba cache folder follows every kernel source: a change in any file starts anew."""
import sys

from stage_contract import kernels


def test_the_digest_changes_with_any_file_of_the_packages(tmp_path, monkeypatch):
    for name in ("plant_pkg", "loop_pkg"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text("")
    (tmp_path / "plant_pkg" / "plant.py").write_text("FRICTION = 0.24\n")
    (tmp_path / "loop_pkg" / "loop.py").write_text("from plant_pkg.plant import FRICTION\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    packages = ("plant_pkg", "loop_pkg")
    before = kernels.source_digest(packages)
    assert kernels.source_digest(packages) == before
    (tmp_path / "plant_pkg" / "plant.py").write_text("FRICTION = 0.20\n")   # not the loop's file
    assert kernels.source_digest(packages) != before
    assert "plant_pkg" not in sys.modules           # found, not imported


def test_a_new_source_digest_gets_its_own_folder_and_stale_ones_go(tmp_path, monkeypatch):
    import os
    import time

    from numba.core import config
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(config, "CACHE_DIR", "")
    stale = tmp_path / "xy-stage" / "numba" / "0123456789abcdef"
    recent = stale.parent / "fedcba9876543210"     # another checkout's, in use
    stale.mkdir(parents=True)
    recent.mkdir()
    old = time.time() - (kernels.STALE_DAYS + 1) * 86400
    os.utime(stale, (old, old))
    folder = kernels.configure_cache()
    assert folder == config.CACHE_DIR == str(tmp_path / "xy-stage" / "numba"
                                             / kernels.source_digest())
    assert not stale.exists() and recent.exists()


def test_numba_cache_dir_from_the_environment_wins(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert kernels.configure_cache() == str(tmp_path)


def test_a_specialised_kernel_computes_what_the_dispatcher_does():
    from typing import NamedTuple

    import numpy as np

    class Gains(NamedTuple):
        k: float
        n: int

    @kernels.njit
    def weighted(gains, values, scale):
        total = 0.0
        for i in range(gains.n):
            total += gains.k * values[i] * scale
        values[0] += 1.0                       # in place, as the control laws update theta
        return total

    values = np.arange(5.0)
    fast = kernels.specialised(weighted, Gains(0.5, 3), values.copy(), 2.0)
    assert fast is not weighted
    a, b = values.copy(), values.copy()
    assert fast(Gains(1.5, 4), a, 3.0) == weighted(Gains(1.5, 4), b, 3.0)
    np.testing.assert_array_equal(a, b)
    assert kernels.specialised(len, "abc") is len          # not compiled: itself
