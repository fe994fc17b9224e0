"""The tooling's subcommands, registered with ``bridge.cli`` through the entry point group
``acf_bridge.commands`` (pyproject.toml): the runtime never names them.

Each entry: command name -> (module, one-line help). The module exposes ``add_arguments(parser)`` and
``run(args) -> int``; it is imported only when its command runs.
"""
from __future__ import annotations

COMMANDS: dict[str, tuple[str, str]] = {
    "replay": ("sitl.replay", "run an estimator over a recording and write the attitude"),
    "emulate": ("sitl.emulator.cli", "emulate an MTi on a pseudo-terminal from a recording"),
    "sitl": ("sitl.harness.cli", "run the whole chain on a recording or in closed loop"),
    "evaluate": ("sitl.evaluation.cli", "benchmark estimators on BROAD or the thesis's experiments"),
    "design": ("sitl.evaluation.design_cli", "print the complementary-filter design, write Bode plots"),
    "identify": ("sitl.evaluation.identify_cli", "fit sensor models from a sine-sweep recording"),
}
