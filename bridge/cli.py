"""`acf-bridge`: one entry point, one module per command.

Each command lives in the module that owns its work and exposes two functions:
``add_arguments(parser)`` fills an ``argparse.ArgumentParser`` and ``run(args) -> int``
does the work and returns the exit code. Only the module of the command being run is
imported, so the daemon does not pay for matplotlib and the evaluation does not pay
for pyserial.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

# command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("bridge.daemon.main", "run the bridge daemon: MTi in, MAVLink ATTITUDE out"),
    "install-service": ("bridge.daemon.service", "write the systemd unit for the daemon"),
    "warm-up": ("bridge.daemon.warmup", "compile the estimator kernels and the MAVLink dialect the daemon needs"),
    "xsens": ("bridge.xsens.cli", "talk to an Xsens MTi or decode its byte stream (dump, info)"),
    "replay": ("sitl.replay", "run an estimator over a recording and write the attitude"),
    "emulate": ("sitl.emulator.cli", "emulate an MTi on a pseudo-terminal from a recording"),
    "sitl": ("sitl.harness.cli", "run the whole chain on a recording or in closed loop"),
    "evaluate": ("sitl.evaluation.cli", "benchmark estimators on BROAD or the thesis's experiments"),
    "design": ("sitl.evaluation.design_cli", "print the complementary-filter design, write Bode plots"),
    "identify": ("sitl.evaluation.identify_cli", "fit sensor models from a sine-sweep recording"),
}


def _top_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="acf-bridge",
        description="Adaptive complementary filter attitude estimation and an Xsens MTi to MAVLink bridge.",
        epilog="commands:\n"
        + "\n".join(f"  {name:<16}{text}" for name, (_, text) in COMMANDS.items())
        + "\n\n'acf-bridge COMMAND --help' tells more.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("command", choices=sorted(COMMANDS), metavar="COMMAND")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    top = _top_parser()
    log_level = "INFO"
    if "--log-level" in argv[:2]:
        i = argv.index("--log-level")
        log_level = argv[i + 1] if i + 1 < len(argv) else log_level
        del argv[i : i + 2]
    if not argv or argv[0] not in COMMANDS:
        top.parse_args(argv[:1] or ["--help"])
        return 2
    name, rest = argv[0], argv[1:]
    module_name, text = COMMANDS[name]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=f"acf-bridge {name}", description=text)
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    logging.basicConfig(
        level=getattr(logging, log_level),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except ModuleNotFoundError as exc:  # an optional dependency (sitl/extras.py) names its own pip install
        if not getattr(exc, "pip_install", None):
            raise
        logging.getLogger("acf-bridge").error("%s: %s", name, exc)
        return 3


if __name__ == "__main__":
    sys.exit(main())
