"""The runtime's own subcommands, registered with ``bridge.cli`` (entry point group ``acf_bridge.commands``).

Each entry: command name -> (module, one-line help). The module exposes ``add_arguments(parser)`` and
``run(args) -> int``; it is imported only when its command runs.
"""
from __future__ import annotations

COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("bridge.daemon.main", "run the bridge daemon: MTi in, MAVLink ATTITUDE out"),
    "install-service": ("bridge.daemon.service", "write the systemd unit for the daemon"),
    "warm-up": ("bridge.daemon.warmup", "compile the estimator kernels and the MAVLink dialect the daemon needs"),
    "xsens": ("bridge.xsens.cli", "talk to an Xsens MTi or decode its byte stream (dump, info)"),
}
