"""Where numba keeps the compiled kernels: one directory per version of the sources they are built from.

numba stamps a cached kernel with its own source file only. A kernel that inlines a helper from another
module (every estimator inlines ``_kernels``), or that freezes a constant imported from one at compile time,
would keep running the old helper or constant after that module changed. So the cache directory is named by
a digest of every source a cached kernel depends on (``KERNEL_SOURCES``, relative to the directory that holds
the packages, an installed site-packages or a checkout):

- ``estimators/``, every ``.py`` file recursively: the estimators' kernels and what they inline (``_kernels``
  and its split, ``_layout``, ``reference/`` included so that no file has to be argued out);
- ``bridge/xsens/``, every ``.py`` file: ``fastread``'s per-read kernel and the protocol facts it freezes
  (``codec.PREAMBLE``, ``samples.CLIPPING_MASK``, ``stream.COUNTER_MODULUS``/``STF_MODULUS``/``TICKS_PER_S``,
  and whatever those modules take from ``messages``, ``mtdata2``, ``legacy``, ``layout``);
- ``bridge/daemon/fastpath.py``: the daemon's plan kernel (its constants restate ``Daemon._sample_dt``'s and
  ``Decimator.due``'s; it takes the output row's layout from ``estimators._layout``, covered above);
- ``bridge/daemon/clock.py``: the sample clock's kernels (their constants and state layout are in that file).

A module that comes to feed a cached kernel (a kernel importing a constant from the daemon's modules, a new
``cache=True`` kernel) must be added here: tests/estimators/test_kernel_cache.py follows every cached
kernel's imports and fails, naming the file, when one lies outside the digest.

A changed source gives a new, empty directory, a stale kernel cannot be loaded, and nothing is ever deleted —
a daemon and a test importing at once never race on a clean-up. Old directories are left for the user
(``acf-bridge warm-up`` logs the current one; the others can go once no older version runs).

The base directory, the first that is writable (tried by creating the directory and a file in it):

1. ``$NUMBA_CACHE_DIR`` — the user's choice, as numba itself would use it;
2. ``$CACHE_DIRECTORY`` — the one systemd makes for the service (``CacheDirectory=acf-bridge``);
3. ``$XDG_CACHE_HOME`` or ``~/.cache``;
4. a directory of the user's own in the system's temporary directory, with a warning (a service user
   without a home, a read-only home): compiled again after every reboot.

Nothing is written inside the installed package. numba reads ``NUMBA_CACHE_DIR`` when it is first imported,
so the choice is put in the environment before that (and into ``numba.config`` if numba is already loaded).
Child processes inherit it; a ``NUMBA_CACHE_DIR`` that already names a digest directory is taken as is.
"""
from __future__ import annotations

import hashlib
import logging
import os
import stat
import sys
import tempfile
from pathlib import Path
from typing import Callable, Sequence

log = logging.getLogger(__name__)

PACKAGE_DIR = Path(__file__).resolve().parent
ROOT_DIR = PACKAGE_DIR.parent  # where ``estimators`` and ``bridge`` are installed side by side
SUBDIR = "acf-bridge-kernels"  # <base>/acf-bridge-kernels/<digest>
DIGEST_CHARS = 20
# every source a cached kernel depends on, relative to ROOT_DIR (a directory: its .py files, recursively); why
# each one, in the module's docstring
KERNEL_SOURCES = ("estimators", "bridge/xsens", "bridge/daemon/fastpath.py", "bridge/daemon/clock.py")


def kernel_source_files(root: Path = ROOT_DIR, sources: Sequence[str] = KERNEL_SOURCES) -> list[Path]:
    """The files ``source_digest`` reads, in its order (a source absent from ``root`` contributes none)."""
    files: set[Path] = set()
    for name in sources:
        src = root / name
        if src.is_dir():
            files.update(f for f in src.rglob("*.py") if "__pycache__" not in f.relative_to(root).parts)
        elif src.is_file():
            files.add(src)
    return sorted(files, key=lambda f: f.relative_to(root).as_posix())


def source_digest(root: Path = ROOT_DIR, sources: Sequence[str] = KERNEL_SOURCES) -> str:
    """SHA-256 over the relative path and bytes of every file of ``sources`` under ``root``, in sorted order; the
    names of the sources absent from ``root`` are hashed too (an install without ``bridge`` is another tree)."""
    h = hashlib.sha256()
    for name in sources:
        if not (root / name).exists():
            h.update(b"absent:" + name.encode() + b"\0")
    for src in kernel_source_files(root, sources):
        h.update(src.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(src.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:DIGEST_CHARS]


def _writable(directory: Path) -> bool:
    try:
        directory.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=directory).close()
        return True
    except OSError:
        return False


def _home_cache(environ) -> Path | None:
    xdg = environ.get("XDG_CACHE_HOME", "")
    if xdg and os.path.isabs(xdg):
        return Path(xdg)
    try:
        home = Path.home()  # $HOME, else the password database; RuntimeError when neither knows
    except (RuntimeError, KeyError):
        return None
    return home / ".cache" if home.is_absolute() and str(home) != "/" else None


def _private_temp_dir(digest: str) -> Path | None:
    """``<tmp>/acf-bridge-kernels-<uid>/<digest>``, only if that parent is ours and private (a cached kernel is
    code this process will run: never reuse one planted by another user); else a fresh ``mkdtemp``."""
    try:
        tmp = Path(tempfile.gettempdir())
    except OSError:
        return None
    uid = os.getuid() if hasattr(os, "getuid") else 0
    parent = tmp / f"{SUBDIR}-{uid}"
    try:
        parent.mkdir(mode=0o700, exist_ok=True)
        st = parent.lstat()
        if stat.S_ISDIR(st.st_mode) and st.st_uid == uid and not st.st_mode & 0o077:
            target = parent / digest
            if _writable(target):
                return target
    except OSError:
        pass
    try:
        return Path(tempfile.mkdtemp(prefix=f"{SUBDIR}-"))
    except OSError:
        return None


def candidates(digest: str, environ=None) -> list[tuple[str, Path]]:
    """The cache directories to try, in order, each with the name of where it came from."""
    env = os.environ if environ is None else environ
    out: list[tuple[str, Path]] = []
    numba_dir = env.get("NUMBA_CACHE_DIR", "")
    if numba_dir:
        given = Path(numba_dir)
        if given.parent.name == SUBDIR:  # inherited from a parent process: already a digest directory
            out.append(("NUMBA_CACHE_DIR", given.parent / digest))
        else:
            out.append(("NUMBA_CACHE_DIR", given / SUBDIR / digest))
    service_dirs = env.get("CACHE_DIRECTORY", "")
    if service_dirs:
        # systemd lists several directories separated by ':' when CacheDirectory= names several
        out.append(("CACHE_DIRECTORY", Path(service_dirs.split(":")[0]) / SUBDIR / digest))
    home = _home_cache(env)
    if home is not None:
        out.append(("XDG_CACHE_HOME" if env.get("XDG_CACHE_HOME") else "~/.cache", home / SUBDIR / digest))
    return out


def choose(digest: str | None = None, environ=None) -> tuple[Path | None, str]:
    """The kernel cache directory for this version of the sources, and where it came from."""
    digest = digest or source_digest()
    for origin, path in candidates(digest, environ):
        if _writable(path):
            return path, origin
        log.debug("kernel cache: %s (from %s) is not writable, trying the next place", path, origin)
    path = _private_temp_dir(digest)
    if path is not None:
        log.warning("kernel cache: no writable cache directory (NUMBA_CACHE_DIR, CACHE_DIRECTORY, XDG_CACHE_HOME "
                    "and ~/.cache unset or read-only); using %s, so the estimator kernels are compiled again after "
                    "every reboot — set NUMBA_CACHE_DIR to a writable directory to keep them", path)
        return path, "temporary directory"
    log.error("kernel cache: no writable directory at all, not even a temporary one; numba cannot cache the "
              "estimator kernels — set NUMBA_CACHE_DIR to a writable directory")
    return None, "none"


_chosen: tuple[Path | None, str] | None = None
_digest: str | None = None


def digest() -> str:
    """``source_digest()`` of the installed sources, computed once per process."""
    global _digest
    if _digest is None:
        _digest = source_digest()
    return _digest


def configure() -> tuple[Path | None, str]:
    """Choose the directory once per process and point numba at it (before or after numba's import)."""
    global _chosen
    if _chosen is None:
        try:
            _chosen = choose(digest())
        except OSError as exc:  # sources unreadable: numba's own defaults, never a crash at import
            log.warning("kernel cache: cannot hash the kernels' sources (%s); numba's default cache applies", exc)
            _chosen = (None, "none")
        path = _chosen[0]
        if path is not None:
            os.environ["NUMBA_CACHE_DIR"] = str(path)
            numba = sys.modules.get("numba")
            if numba is not None:
                numba.config.CACHE_DIR = str(path)
            log.debug("kernel cache: %s (from %s)", path, _chosen[1])
    return _chosen


def directory() -> Path | None:
    """The kernel cache directory in use (None: numba's defaults)."""
    return configure()[0]


def memo_arrays(kind: str, inputs: Sequence, compute: Callable[[], Sequence]) -> list:
    """``compute()``'s arrays, kept on disk beside the kernels under a key made of ``kind`` and ``inputs``.

    For the design's work that needs scipy (the state-space realisation of a transfer function): done once
    by ``acf-bridge warm-up`` or the first start, then read back with numpy alone, so that the daemon never
    imports scipy (tens of MB resident). The directory is the kernels' (named by the sources' digest), so a
    changed design code cannot read an old result. A file is written whole (``os.replace``) and read without
    pickle; any failure just computes again.
    """
    import numpy as np

    h = hashlib.sha256(kind.encode())
    for a in inputs:
        a = np.ascontiguousarray(a, dtype=np.float64)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    base = directory()
    path = base / "design" / f"{kind}-{h.hexdigest()[:32]}.npz" if base is not None else None
    if path is not None and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                return [z[f"a{i}"] for i in range(len(z.files))]
        except (OSError, ValueError, KeyError) as exc:
            log.debug("design cache: %s unreadable (%s); computing again", path, exc)
    result = [np.asarray(r, dtype=np.float64) for r in compute()]
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, partial = tempfile.mkstemp(dir=path.parent, suffix=".partial")
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **{f"a{i}": r for i, r in enumerate(result)})
            os.replace(partial, path)
        except OSError as exc:
            log.debug("design cache: cannot write %s (%s)", path, exc)
    return result
