"""The project's MAVLink dialect (``acf.xml``: common.xml plus ``ACF_STATUS``) and its Python module.

The Python module is generated from the XML with pymavlink's ``mavgen`` at first use, into a cache
directory keyed by the XML's content and the pymavlink version, and imported from there. It is never
hand-edited and never committed: change ``acf.xml`` and the next ``load()`` regenerates it.

``mavgen`` resolves ``<include>common.xml</include>`` relative to the including file, so the build
copies ``acf.xml`` beside the ``common.xml`` / ``standard.xml`` / ``minimal.xml`` that the pymavlink
wheel ships in ``pymavlink/dialects/v20/``.

One correction to the shipped common.xml: pymavlink up to at least 2.4.50 ships a TIMESYNC (111) without
the ``target_system`` / ``target_component`` extension fields that the MAVLink standard (and PX4) has had
since 2023: a TIMESYNC answer must name the requester. The build adds them when they are missing.
Extension fields do not enter the CRC extra, so the message stays wire-compatible either way.
"""
from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import shutil
import stat
import subprocess
import sys
import tempfile
from pathlib import Path
from types import ModuleType

log = logging.getLogger(__name__)

XML_PATH = Path(__file__).resolve().parent / "acf.xml"
DIALECT_NAME = "acf"
ACF_STATUS_ID = 43100
_INCLUDED = ("common.xml", "standard.xml", "minimal.xml")
_PATCHES = "timesync-targets-2"  # part of the cache key: a change here regenerates the module
_TIMESYNC_TARGETS = (
    '<extensions/>'
    '<field type="uint8_t" name="target_system">Target system id. Request: 0 (broadcast) or id of specific '
    'system. Response must contain system id of the requesting component.</field>'
    '<field type="uint8_t" name="target_component">Target component id. Request: 0 (broadcast) or id of specific '
    'component. Response must contain component id of the requesting component.</field>'
)

_module: ModuleType | None = None


def xml_text() -> str:
    """The dialect's XML, e.g. for MAVSDK's ``MavlinkDirect.load_custom_xml``."""
    return XML_PATH.read_text(encoding="utf-8")


def cache_dir() -> Path:
    """Where the generated module lives.

    ``$ACF_BRIDGE_CACHE`` if set; else systemd's ``$CACHE_DIRECTORY`` (the unit's ``CacheDirectory=``,
    the only writable place under ``DynamicUser=``); else ``$XDG_CACHE_HOME`` or ``~/.cache``;
    else the temporary directory.
    """
    for env in ("ACF_BRIDGE_CACHE", "CACHE_DIRECTORY"):
        if os.environ.get(env):
            return Path(os.environ[env].split(":")[0]) / "mavlink"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    if os.access(os.path.dirname(base.rstrip("/")) or "/", os.W_OK) or os.access(base, os.W_OK):
        return Path(base) / "acf-bridge" / "mavlink"
    return _private_temp_dir() / "mavlink"


def _private_temp_dir() -> Path:
    """``<tmp>/acf-bridge-<uid>`` when it is this user's own and private, else a new private directory: the
    generated module is code this process imports, and another user could have made that predictable name
    first, with a module of theirs in it (as ``estimators._cache`` guards the kernels)."""
    uid = os.getuid()
    parent = Path(tempfile.gettempdir()) / f"acf-bridge-{uid}"
    try:
        parent.mkdir(mode=0o700, exist_ok=True)
        st = parent.lstat()
        if stat.S_ISDIR(st.st_mode) and st.st_uid == uid and not st.st_mode & 0o077:
            return parent
    except OSError:
        pass
    log.warning("%s is not a private directory of this user: the MAVLink dialect is generated into a new "
                "temporary directory instead (set ACF_BRIDGE_CACHE to a directory of your own to keep it)", parent)
    return Path(tempfile.mkdtemp(prefix=f"acf-bridge-{uid}-"))


def _pymavlink_v20_dir() -> Path:
    import pymavlink

    return Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"


def _build_key() -> str:
    import pymavlink

    version = getattr(pymavlink, "__version__", "")
    if not version:
        try:
            from importlib.metadata import version as _v

            version = _v("pymavlink")
        except Exception:  # pragma: no cover - metadata missing
            version = "unknown"
    digest = hashlib.sha256(XML_PATH.read_bytes())
    digest.update(version.encode())
    digest.update(_PATCHES.encode())
    return digest.hexdigest()[:16]


def generate(out_dir: Path) -> Path:
    """Run mavgen on ``acf.xml`` and return the path of the generated ``acf.py`` in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    source = _pymavlink_v20_dir()
    with tempfile.TemporaryDirectory(prefix="acf-mavgen-") as build:
        for name in _INCLUDED:
            if not (source / name).exists():
                raise RuntimeError(
                    f"pymavlink ships no {name} in {source}: reinstall pymavlink (pip install --force-reinstall pymavlink)"
                )
            # contents only: the copies are edited (TIMESYNC below), and a read-only install's files would
            # keep their read-only mode under shutil.copy
            shutil.copyfile(source / name, Path(build) / name)
        _add_timesync_targets(Path(build) / "common.xml")
        shutil.copyfile(XML_PATH, Path(build) / XML_PATH.name)
        tmp_out = Path(build) / f"{DIALECT_NAME}.py"
        cmd = [
            sys.executable, "-m", "pymavlink.tools.mavgen", "--lang=Python3", "--wire-protocol=2.0",
            "--no-validate", f"--output={tmp_out}", str(Path(build) / XML_PATH.name),
        ]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        if done.returncode != 0 or not tmp_out.exists():
            raise RuntimeError(
                f"mavgen failed on {XML_PATH} (exit {done.returncode}): {done.stderr.strip() or done.stdout.strip()}"
                " — check the XML against common.xml (duplicate ids or names)"
            )
        final = out_dir / f"{DIALECT_NAME}.py"
        # Atomic: a concurrent first use in another process sees either nothing or the whole file.
        fd, partial = tempfile.mkstemp(dir=out_dir, suffix=".partial")
        with os.fdopen(fd, "wb") as f:
            f.write(tmp_out.read_bytes())
        os.replace(partial, final)
    return final


def _add_timesync_targets(common: Path) -> None:
    """TIMESYNC's ``target_system`` / ``target_component`` extensions, when the shipped common.xml lacks them."""
    text = common.read_text(encoding="utf-8")
    start = text.find('name="TIMESYNC"')
    if start < 0:
        return
    end = text.find("</message>", start)
    if 'name="target_system"' in text[start:end]:
        return
    common.write_text(text[:end] + _TIMESYNC_TARGETS + text[end:], encoding="utf-8")


def load() -> ModuleType:
    """The generated dialect module (common.xml's messages plus ACF_STATUS), generating it if needed."""
    global _module
    if _module is not None:
        return _module
    out_dir = cache_dir() / _build_key()
    path = out_dir / f"{DIALECT_NAME}.py"
    if not path.exists():
        log.info("generating the MAVLink dialect module from %s into %s", XML_PATH, out_dir)
        generate(out_dir)
    spec = importlib.util.spec_from_file_location(f"mavlink_defs._generated_{DIALECT_NAME}", path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    _module = module
    return module
