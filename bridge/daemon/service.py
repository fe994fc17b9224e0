"""``acf-bridge install-service``: write the systemd unit shipped with the package, checked against itself.

The unit (``bridge/acf-bridge.service``) is a template whose ``ExecStart=`` names this installation's
Python and ``python -m bridge.cli run --config /etc/acf-bridge/config.toml``; everything else (Type=notify,
WatchdogSec, Restart=on-failure, DynamicUser with the dialout group, ProtectSystem=strict, ...) is as
shipped, except ``ProtectHome=``, chosen here.

The unit's own protections can hide its interpreter: ``ProtectHome=yes`` makes /home, /root and /run/user
inaccessible, ``PrivateTmp=yes`` replaces /tmp and /var/tmp with empty directories, and ``DynamicUser=`` runs
as a user that is neither owner nor group of the installation. So every path the service needs (the
interpreter as written and as resolved, its prefix and standard library, the installed ``bridge`` package) is
checked: under /tmp or /var/tmp, or not readable by "others", the command refuses and says what to change;
under /home or /root (a virtualenv in /home/pi, the usual Pi set-up) it chooses ``ProtectHome=read-only``
and says so.

Without ``--stdout``, the unit and its target path are shown and the command asks before writing (``--yes``
writes without asking). After writing it runs ``acf-bridge warm-up`` as the service's user into the
service's cache directory (``systemd-run`` with the unit's ``DynamicUser``/``CacheDirectory``), so the first
boot does not compile.
"""
from __future__ import annotations

import json
import logging
import os
import shlex
import stat
import subprocess
import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from .config import DEFAULT_PATH as DEFAULT_CONFIG

log = logging.getLogger(__name__)

DEFAULT_UNIT_PATH = "/etc/systemd/system/acf-bridge.service"
SERVICE_USER = "acf-bridge"  # the unit's User= (with DynamicUser=yes)
CACHE_DIRECTORY = "acf-bridge"  # the unit's CacheDirectory=

HOME_PATHS = ("/home", "/root", "/run/user")  # ProtectHome=yes hides these (systemd.exec(5))
TMP_PATHS = ("/tmp", "/var/tmp")  # PrivateTmp=yes replaces these


class ServiceError(ValueError):
    """The unit would not run as written; the message says what to change."""


@dataclass(frozen=True)
class Placement:
    """What the unit needs to see of one installation, and the ProtectHome= value that lets it."""

    python: str
    paths: tuple[str, ...]
    protect_home: str
    note: str


def _under(path: str, roots: tuple[str, ...]) -> str | None:
    for root in roots:
        if path == root or path.startswith(root.rstrip("/") + "/"):
            return root
    return None


def _installation_paths(python: str) -> tuple[str, ...]:
    """The interpreter (as given and resolved), its prefixes and standard library, and the ``bridge`` package."""
    probe = ("import json, os, sys, sysconfig, bridge; print(json.dumps([os.path.realpath(sys.executable), "
             "sys.prefix, sys.base_prefix, sysconfig.get_paths()['stdlib'], os.path.dirname(bridge.__file__)]))")
    if os.path.realpath(python) == os.path.realpath(sys.executable):
        import sysconfig

        import bridge

        found = [os.path.realpath(sys.executable), sys.prefix, sys.base_prefix, sysconfig.get_paths()["stdlib"],
                 os.path.dirname(bridge.__file__)]
    else:
        done = subprocess.run([python, "-c", probe], capture_output=True, text=True, timeout=60)
        if done.returncode != 0:
            raise ServiceError(f"{python} cannot import acf-bridge ({done.stderr.strip().splitlines()[-1:] or '?'}): "
                               f"pass the --python of the environment acf-bridge is installed in")
        found = json.loads(done.stdout)
    seen: list[str] = []
    for p in [python, *found]:
        p = os.path.abspath(p)
        if p not in seen:
            seen.append(p)
    return tuple(seen)


def _unreadable_by_others(path: str) -> str | None:
    """The first directory on the way to ``path`` (or ``path`` itself) that a user who is neither owner nor
    group cannot pass through or read, or None."""
    p = Path(path)
    for step in [*reversed(p.parents), p]:
        try:
            st = step.stat()
        except OSError:
            return str(step)
        need = stat.S_IXOTH if stat.S_ISDIR(st.st_mode) else stat.S_IROTH
        if step == p and stat.S_ISDIR(st.st_mode):
            need |= stat.S_IROTH
        if not st.st_mode & need:
            return str(step)
    return None


def place(paths: tuple[str, ...], python: str, check_permissions: bool = True) -> Placement:
    """The ProtectHome= value under which the service can run ``paths``, or ServiceError saying why none can."""
    for p in paths:
        root = _under(p, TMP_PATHS)
        if root:
            raise ServiceError(f"{p} is under {root}, which the unit's PrivateTmp=yes replaces with an empty "
                               f"directory: install acf-bridge elsewhere (e.g. python3 -m venv /opt/acf-bridge && "
                               f"/opt/acf-bridge/bin/pip install acf-bridge) and run its install-service")
    if check_permissions:
        for p in paths:
            blocked = _unreadable_by_others(p)
            if blocked:
                raise ServiceError(f"{p}: {blocked} is not readable by other users, and the service runs as its own "
                                   f"dynamic user ({SERVICE_USER}): install acf-bridge into a venv under /opt made "
                                   f"from a Python every user can run (/usr/bin/python3 -m venv /opt/acf-bridge; a "
                                   f"venv keeps using the pyenv or conda Python it was made from), or chmod o+rX "
                                   f"the path")
    homes = sorted({root for p in paths if (root := _under(p, HOME_PATHS))})
    if homes:
        return Placement(python, paths, "read-only",
                         f"the installation is under {', '.join(homes)} ({next(p for p in paths if _under(p, HOME_PATHS))}):"
                         f" the unit sets ProtectHome=read-only instead of yes (the home directories stay visible to "
                         f"the service, read-only); install under /opt to keep ProtectHome=yes")
    return Placement(python, paths, "yes", "ProtectHome=yes: the installation is outside the home directories")


def unit_template() -> str:
    return resources.files("bridge").joinpath("acf-bridge.service").read_text(encoding="utf-8")


def exec_start(config: str, python: str | None = None, extra: list[str] | None = None) -> str:
    argv = [python or sys.executable, "-m", "bridge.cli", "run", "--config", config] + list(extra or [])
    return " ".join(shlex.quote(a) for a in argv)


def render(config: str = DEFAULT_CONFIG, python: str | None = None, extra: list[str] | None = None,
           protect_home: str = "yes") -> str:
    if protect_home not in ("yes", "read-only"):
        raise ValueError(f"protect_home {protect_home!r}: 'yes' or 'read-only'")
    return (unit_template().replace("@EXEC_START@", exec_start(config, python, extra))
            .replace("@PROTECT_HOME@", protect_home))


def warm_up_command(python: str, config: str, protect_home: str) -> list[str]:
    """``acf-bridge warm-up`` as the service would run: its dynamic user, its cache directory, its protections."""
    props = [f"DynamicUser=yes", f"User={SERVICE_USER}", f"CacheDirectory={CACHE_DIRECTORY}",
             f"ConfigurationDirectory=acf-bridge", "ProtectSystem=strict", f"ProtectHome={protect_home}",
             "PrivateTmp=yes", "Environment=PYTHONUNBUFFERED=1"]
    argv = ["systemd-run", "--quiet", "--wait", "--pipe", "--collect", "--service-type=exec",
            f"--unit={SERVICE_USER}-warm-up"]
    for p in props:
        argv += ["-p", p]
    return argv + [python, "-m", "bridge.cli", "warm-up", *_config_args(config)]


def _config_args(config: str) -> list[str]:
    """``--config FILE`` if it exists (else the defaults, as the daemon would run until it is written)."""
    return ["--config", config] if Path(config).is_file() else []


def add_arguments(parser) -> None:
    parser.add_argument("--output", default=DEFAULT_UNIT_PATH, metavar="FILE",
                        help=f"where to write the unit (default {DEFAULT_UNIT_PATH})")
    parser.add_argument("--config", default=DEFAULT_CONFIG, metavar="FILE",
                        help=f"the config file the service reads (default {DEFAULT_CONFIG})")
    parser.add_argument("--python", default=None, metavar="EXE",
                        help="the interpreter with acf-bridge installed (default: this one)")
    parser.add_argument("--stdout", action="store_true", help="print the unit instead of writing it")
    parser.add_argument("--yes", action="store_true", help="write without asking (the unit and path are still shown)")
    parser.add_argument("--no-warm-up", action="store_true",
                        help="do not compile the kernels now (the first start of the service then does, for longer)")
    parser.add_argument("--verify", action="store_true", help="run systemd-analyze verify on the written unit")


def _warm_up(python: str, config: str, protect_home: str) -> None:
    if os.path.isdir("/run/systemd/system") and os.geteuid() == 0:
        argv = warm_up_command(python, config, protect_home)
        log.info("warming up as the service's user: %s", " ".join(shlex.quote(a) for a in argv))
        done = subprocess.run(argv)
        if done.returncode != 0:
            log.warning("warm-up failed (exit %d): the first start of the service compiles instead (slower); "
                        "see the lines above", done.returncode)
        return
    # No running systemd (an image being built, a container): warm the directory the unit will use. systemd
    # hands CacheDirectory= to the dynamic user (chown) at the first start.
    cache = f"/var/cache/{CACHE_DIRECTORY}" if os.geteuid() == 0 else None
    env = dict(os.environ)
    if cache:
        env["CACHE_DIRECTORY"] = cache
        env.pop("NUMBA_CACHE_DIR", None)
    log.info("systemd is not running here: warming up into %s", cache or "this user's cache (not the service's)")
    done = subprocess.run([python, "-m", "bridge.cli", "warm-up", *_config_args(config)], env=env)
    if done.returncode != 0:
        log.warning("warm-up failed (exit %d): the first start of the service compiles instead", done.returncode)


def run(args) -> int:
    python = args.python or sys.executable
    if not args.stdout:
        from bridge.errors import check_writable

        check_writable(args.output, "--output")  # a wrong path: one line and exit 2, before anything is shown
    try:
        placement = place(_installation_paths(python), python)
    except ServiceError as exc:
        log.error("install-service: %s", exc)
        return 1
    log.info("%s", placement.note)
    text = render(args.config, python, protect_home=placement.protect_home)
    if args.stdout:
        sys.stdout.write(text)
        return 0
    out = Path(args.output)
    sys.stdout.write(f"--- {out} ---\n{text}--- end of {out} ---\n")
    sys.stdout.flush()
    if not args.yes:
        if not sys.stdin.isatty():
            log.error("not written: pass --yes to write %s without asking (or --stdout to print it only)", out)
            return 1
        answer = input(f"write {out}{' (replacing it)' if out.exists() else ''}? [y/N] ").strip().lower()
        if answer not in ("y", "yes"):
            log.info("not written")
            return 1
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(out.suffix + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, out)
    except OSError as exc:
        log.error("cannot write %s: %s — run as root (sudo acf-bridge install-service) or pass --output FILE",
                  out, exc.strerror or exc)
        return 2  # a path the user gave (or its permissions): the CLI's input-error status
    log.info("wrote %s", out)
    if not args.no_warm_up:
        _warm_up(python, args.config, placement.protect_home)
    if not Path(args.config).exists():
        log.warning("%s does not exist yet: create it (see 'acf-bridge run --help'), then "
                    "'systemctl daemon-reload && systemctl enable --now acf-bridge'", args.config)
    else:
        log.info("next: systemctl daemon-reload && systemctl enable --now %s", out.stem)
    if args.verify:
        done = subprocess.run(["systemd-analyze", "verify", str(out)], capture_output=True, text=True)
        for line in (done.stdout + done.stderr).splitlines():
            log.warning("systemd-analyze: %s", line)
        return 0 if done.returncode == 0 else 1
    return 0
