"""Where numba's kernel cache goes (estimators/_cache.py): by the sources' digest, never in the install."""
from __future__ import annotations

import os

import numpy as np

from estimators import _cache


def test_digest_follows_every_source_recursively(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "reference").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "reference" / "b.py").write_text("y = 2\n")
    before = _cache.source_digest(pkg)
    (pkg / "reference" / "b.py").write_text("y = 3\n")  # a change one level down is a new directory
    assert _cache.source_digest(pkg) != before
    (pkg / "reference" / "b.py").write_text("y = 2\n")
    assert _cache.source_digest(pkg) == before


def test_order_numba_dir_then_service_then_xdg(tmp_path):
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "n"), "CACHE_DIRECTORY": f"{tmp_path / 's'}:{tmp_path / 't'}",
           "XDG_CACHE_HOME": str(tmp_path / "x")}
    got = _cache.candidates("d1", env)
    assert [o for o, _ in got] == ["NUMBA_CACHE_DIR", "CACHE_DIRECTORY", "XDG_CACHE_HOME"]
    assert got[0][1] == tmp_path / "n" / _cache.SUBDIR / "d1"
    assert got[1][1] == tmp_path / "s" / _cache.SUBDIR / "d1"
    # a child process inherits the parent's digest directory as NUMBA_CACHE_DIR: no nesting
    child = _cache.candidates("d2", {"NUMBA_CACHE_DIR": str(got[0][1])})
    assert child[0][1] == tmp_path / "n" / _cache.SUBDIR / "d2"


def test_read_only_places_fall_through_to_a_private_temporary_dir(tmp_path, monkeypatch, caplog):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    monkeypatch.setattr(_cache.tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    env = {"NUMBA_CACHE_DIR": str(ro / "n"), "XDG_CACHE_HOME": str(ro / "x"), "HOME": str(ro)}
    if os.geteuid() == 0:  # root writes through mode bits: make the places impossible instead
        (tmp_path / "file").write_text("")
        env = {"NUMBA_CACHE_DIR": str(tmp_path / "file" / "n"), "XDG_CACHE_HOME": str(tmp_path / "file" / "x")}
    path, origin = _cache.choose("d3", env)
    assert origin == "temporary directory" and path.is_relative_to(tmp_path / "tmp")
    assert (path.parent.stat().st_mode & 0o077) == 0  # private: a cached kernel is code this process runs
    assert "compiled again after every reboot" in caplog.text


def test_design_results_are_read_back_without_computing(tmp_path, monkeypatch):
    monkeypatch.setattr(_cache, "_chosen", (tmp_path, "test"))
    calls = []

    def compute():
        calls.append(1)
        return [np.eye(2), np.ones(2)]

    first = _cache.memo_arrays("k", [np.array([1.0, 2.0])], compute)
    again = _cache.memo_arrays("k", [np.array([1.0, 2.0])], compute)
    other = _cache.memo_arrays("k", [np.array([1.0, 2.5])], compute)
    assert len(calls) == 2 and all(np.array_equal(a, b) for a, b in zip(first, again))
    assert len(other) == 2 and list((tmp_path / "design").glob("*.partial")) == []
