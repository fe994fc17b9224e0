"""Where numba's kernel cache goes (estimators/_cache.py): by the sources' digest, never in the install."""
from __future__ import annotations

import ast
import os
import re
import shutil
from pathlib import Path

import numpy as np

from estimators import _cache


def test_digest_follows_every_source_recursively(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "reference").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "reference" / "b.py").write_text("y = 2\n")
    before = _cache.source_digest(tmp_path, ("pkg",))
    (pkg / "reference" / "b.py").write_text("y = 3\n")  # a change one level down is a new directory
    assert _cache.source_digest(tmp_path, ("pkg",)) != before
    (pkg / "reference" / "b.py").write_text("y = 2\n")
    assert _cache.source_digest(tmp_path, ("pkg",)) == before


# the sources the daemon's kernels freeze constants from (numba stamps a kernel with its own file only)
FROZEN_INTO_KERNELS = ("bridge/xsens/codec.py", "bridge/xsens/samples.py", "bridge/xsens/stream.py",
                       "bridge/xsens/fastread.py", "bridge/daemon/fastpath.py", "estimators/_layout.py",
                       "estimators/_kernels.py")
ROOT = _cache.ROOT_DIR
PROJECT_PACKAGES = ("bridge", "estimators", "sitl", "mavlink_defs")
COMPILES = re.compile(r"numba\.(njit|jit|vectorize|guvectorize|cfunc)\b|from numba import")


def copy_sources(dest: Path) -> None:
    for f in _cache.kernel_source_files():
        rel = f.relative_to(ROOT)
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f, dest / rel)


def test_a_change_to_any_source_a_kernel_freezes_is_a_new_digest(tmp_path):
    covered = {f.relative_to(ROOT).as_posix() for f in _cache.kernel_source_files()}
    assert set(FROZEN_INTO_KERNELS) <= covered
    copy_sources(tmp_path)
    before = _cache.source_digest(tmp_path)
    assert before == _cache.source_digest()  # the copy is the tree: the digest reads nothing else
    for rel in sorted(covered):
        f = tmp_path / rel
        text = f.read_bytes()
        f.write_bytes(text.replace(b"1", b"2", 1) if b"1" in text else text + b"#\n")  # one constant changed
        assert _cache.source_digest(tmp_path) != before, f"{rel} changed, the kernel cache's digest did not"
        f.write_bytes(text)
    assert _cache.source_digest(tmp_path) == before


def _module_file(root: Path, dotted: str) -> Path | None:
    p = root.joinpath(*dotted.split("."))
    if (p / "__init__.py").is_file():
        return p / "__init__.py"
    return p.with_suffix(".py") if p.with_suffix(".py").is_file() else None


def _imported_files(root: Path, path: Path) -> set[Path]:
    """The project's modules that ``path`` takes names from (module level and inside functions): for ``from a.b
    import c`` the module ``a.b.c`` when it is one, else ``a.b``; parents' ``__init__`` only when named."""
    rel = path.relative_to(root).with_suffix("")
    package = list(rel.parts[:-1]) if rel.name != "__init__" else list(rel.parts[:-1])
    found: set[Path] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = ".".join((package[:len(package) - node.level + 1] if node.level else [])
                            + ([node.module] if node.module else []))
            names = []
            for a in node.names:
                sub = f"{base}.{a.name}"
                names.append(sub if _module_file(root, sub) is not None else base)
        else:
            continue
        for name in names:
            if name.split(".")[0] in PROJECT_PACKAGES and (f := _module_file(root, name)) is not None:
                found.add(f)
    return found


def uncovered_kernel_dependencies(root: Path) -> list[str]:
    """Every project module a numba-compiling module reaches through its imports, transitively, that the
    kernel cache's digest does not read (so a change there could keep a stale kernel)."""
    covered = set(_cache.kernel_source_files(root))
    todo = [f for pkg in PROJECT_PACKAGES for f in sorted((root / pkg).rglob("*.py"))
            if "__pycache__" not in f.parts and COMPILES.search(f.read_text())]
    assert todo, "no module compiles a kernel: the search for them is broken"
    seen: set[Path] = set()
    while todo:
        f = todo.pop()
        if f not in seen:
            seen.add(f)
            todo.extend(_imported_files(root, f))
    return sorted(f.relative_to(root).as_posix() for f in seen - covered)


def test_every_source_a_cached_kernel_imports_is_in_the_digest(tmp_path):
    missing = uncovered_kernel_dependencies(ROOT)
    assert missing == [], (f"cached numba kernels depend on {missing}, which the kernel cache's digest does not "
                           f"read: add them to estimators/_cache.py KERNEL_SOURCES (and say why in its docstring)")
    # the check itself: a kernel module taking a constant from the daemon's modules is caught
    copy_sources(tmp_path)
    (tmp_path / "bridge" / "daemon" / "telemetry.py").write_text("DUE_SLACK = 1e-6\n")
    with open(tmp_path / "bridge" / "daemon" / "fastpath.py", "a") as f:
        f.write("\nfrom .telemetry import DUE_SLACK\n")
    assert uncovered_kernel_dependencies(tmp_path) == ["bridge/daemon/telemetry.py"]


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
