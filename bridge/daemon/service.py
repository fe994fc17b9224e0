"""``acf-bridge install-service``: write the systemd unit shipped with the package.

The unit (``bridge/acf-bridge.service``) is a template whose ``ExecStart=`` names this installation's
Python and ``python -m bridge.cli run --config /etc/acf-bridge/config.toml``; everything else (Type=notify,
WatchdogSec, Restart=on-failure, DynamicUser with the dialout group, ProtectSystem=strict, ...) is as
shipped. ``--stdout`` prints it instead of writing it.
"""
from __future__ import annotations

import logging
import os
import shlex
import subprocess
import sys
from importlib import resources
from pathlib import Path

log = logging.getLogger(__name__)

DEFAULT_UNIT_PATH = "/etc/systemd/system/acf-bridge.service"
DEFAULT_CONFIG = "/etc/acf-bridge/config.toml"


def unit_template() -> str:
    return resources.files("bridge").joinpath("acf-bridge.service").read_text(encoding="utf-8")


def exec_start(config: str, python: str | None = None, extra: list[str] | None = None) -> str:
    argv = [python or sys.executable, "-m", "bridge.cli", "run", "--config", config] + list(extra or [])
    return " ".join(shlex.quote(a) for a in argv)


def render(config: str = DEFAULT_CONFIG, python: str | None = None, extra: list[str] | None = None) -> str:
    return unit_template().replace("@EXEC_START@", exec_start(config, python, extra))


def add_arguments(parser) -> None:
    parser.add_argument("--output", default=DEFAULT_UNIT_PATH, metavar="FILE",
                        help=f"where to write the unit (default {DEFAULT_UNIT_PATH})")
    parser.add_argument("--config", default=DEFAULT_CONFIG, metavar="FILE",
                        help=f"the config file the service reads (default {DEFAULT_CONFIG})")
    parser.add_argument("--python", default=None, metavar="EXE",
                        help="the interpreter with acf-bridge installed (default: this one)")
    parser.add_argument("--stdout", action="store_true", help="print the unit instead of writing it")
    parser.add_argument("--verify", action="store_true", help="run systemd-analyze verify on the written unit")


def run(args) -> int:
    text = render(args.config, args.python)
    if args.stdout:
        sys.stdout.write(text)
        return 0
    out = Path(args.output)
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
