"""The ahead-of-time batch kernels (estimators/_aot.py): found only when built from these sources for this platform,
else the JIT with one log line saying why; one built here where a C compiler and the Python headers are (slow)."""
from __future__ import annotations

import json
import logging
import os
import shutil

import numpy as np
import pytest

from estimators import _aot, _cache
from estimators.gyro import Gyro
from estimators.pcf import PCF


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setattr(_cache, "_chosen", (tmp_path, "test"))
    return tmp_path


def _plant(estimator_cls, **stamp_changes) -> None:
    """A module file and its stamp as a build leaves them, the stamp changed as given."""
    path = _aot.module_path(estimator_cls.name)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"not an extension module")
    stamp = {**_aot._stamp(estimator_cls), **stamp_changes}
    _aot._stamp_path(path).write_text(json.dumps(stamp))


def test_nothing_built_falls_back_to_numba_saying_how_to_build(cache_dir, caplog):
    caplog.set_level(logging.INFO, logger="estimators._aot")
    assert Gyro().load_kernels(ahead_of_time=True) == "numba"
    lines = [r.getMessage() for r in caplog.records if r.name == "estimators._aot"]
    assert len(lines) == 1 and "none built for these sources" in lines[0] and "acf-bridge warm-up" in lines[0]


@pytest.mark.parametrize("change, said", [({"platform": "sparc-cpython-27-numpy1.0-cpu0"}, "another platform"),
                                          ({"sources": "0" * 20}, "stale")])
def test_a_module_for_other_sources_or_another_platform_is_not_loaded(cache_dir, caplog, change, said):
    _plant(Gyro, **change)
    caplog.set_level(logging.INFO, logger="estimators._aot")
    assert _aot.load(Gyro) is None
    lines = [r.getMessage() for r in caplog.records if r.name == "estimators._aot"]
    assert len(lines) == 1 and said in lines[0], lines


def test_an_unloadable_module_falls_back_instead_of_failing(cache_dir, caplog):
    _plant(Gyro)  # the stamp matches, the file is garbage (a cut copy, a disk error)
    caplog.set_level(logging.INFO, logger="estimators._aot")
    est = Gyro()
    assert est.load_kernels(ahead_of_time=True) == "numba"
    assert "cannot load" in caplog.text
    assert len(est.batch(np.zeros((5, 3)), np.tile([0.0, 0.0, -9.81], (5, 1)), None, 0.01)) == 5


def _python_headers() -> bool:
    import sysconfig

    return os.path.isfile(os.path.join(sysconfig.get_paths()["include"], "Python.h"))


@pytest.mark.slow  # (15–60 s: numba.pycc and the C compiler; the path replay takes after warm-up, so it runs)
@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                    reason="no C compiler: replay then runs the JIT kernel (tested everywhere else)")
@pytest.mark.skipif(not _python_headers(), reason="no Python headers (python3-dev): no module can be built")
def test_a_module_built_here_is_loaded_without_numba_and_matches_the_reference(cache_dir, fixtures_dir):
    import subprocess
    import sys

    from estimators import rotations as R
    from estimators.reference import pcf as reference

    path = _aot.build(PCF)
    assert path.is_file() and path.is_relative_to(cache_dir)
    # another process finds it for these sources and runs it without importing numba
    probe = ("import sys, numpy as np; from estimators import _cache; _cache._chosen = (__import__('pathlib')."
             f"Path({str(cache_dir)!r}), 'test'); from estimators.pcf import PCF; e = PCF(); "
             "k = e.load_kernels(ahead_of_time=True); e.batch(np.zeros((3, 3)), np.tile([0.0, 0.0, -9.81], "
             "(3, 1)), None, 0.01); print(k, 'numba' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert done.stdout.split() == ["ahead-of-time", "False"], done.stderr[-2000:]
    # and its output is the reference's, sample by sample
    with np.load(fixtures_dir / "broad" / "07_excerpt.npz") as f:
        m = R.MOUNTING_Z_UP
        gyr, acc, mag = (R.sensor_to_body(f[k], m) for k in ("imu_gyr", "imu_acc", "imu_mag"))
        dt = np.full(len(gyr), 1.0 / float(f["sampling_rate"]))
    est = PCF()
    assert est.load_kernels(ahead_of_time=True) == "ahead-of-time"
    out = est.batch(gyr, acc, mag, dt)
    ref = reference.run(est.params, gyr, acc, mag, dt)
    sign = np.where(np.sum(out.quat_wxyz * ref.quat_wxyz, axis=1) < 0.0, -1.0, 1.0)[:, None]
    assert np.abs(out.quat_wxyz - sign * ref.quat_wxyz).max() <= 1e-12
