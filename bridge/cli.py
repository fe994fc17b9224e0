"""`acf-bridge`: one entry point, one module per command, commands registered by their packages.

A package adds commands by naming a module with a ``COMMANDS`` table (command -> (module, one-line help)) in
the entry point group ``acf_bridge.commands`` (pyproject.toml); the runtime's own are in
``bridge.commands``. A command's module exposes ``add_arguments(parser)`` and ``run(args) -> int``. Only the
module of the command being run is imported, so the daemon does not pay for matplotlib and the evaluation
does not pay for pyserial; a package whose table cannot be imported is left out, the rest still runs.

One rule for what goes wrong: an input the command cannot use (``bridge.errors.InputError``, or the OS
refusing a path) is printed as ONE line naming the input and the fix, and the exit status is 2, as for a
wrong flag. Anything else keeps its traceback: it is a bug.

``--log-level`` and ``--version`` go before the command; ``--log-level`` is also accepted anywhere after it.
The level applies to the project's own loggers (bridge, estimators, sitl, mavlink_defs); other libraries'
loggers stay at WARNING (numba's compiler, at DEBUG, writes megabytes a minute).
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from typing import NamedTuple

from bridge.errors import InputError, from_os_error

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "acf_bridge.commands"
RUNTIME_LOGGERS = ("bridge", "estimators", "mavlink_defs")  # and the package of every registered command
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
EXIT_INPUT = 2  # a wrong input or flag: what argparse uses for a wrong flag
EXIT_MISSING_EXTRA = 3  # an optional dependency is not installed; the message says which pip install brings it
EXIT_PIPE_CLOSED = 141  # stdout's reader left early: 128 + SIGPIPE, as a shell reports a tool ended by it


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (the usage is one ``--help`` away) and exit 2."""

    def error(self, message: str):  # argparse's hook; it must not return
        self.exit(EXIT_INPUT, f"{self.prog}: {message}; see '{self.prog} --help'\n")


def commands() -> dict[str, tuple[str, str]]:
    """Every registered command: name -> (module, one-line help), the runtime's first."""
    from bridge import commands as own

    table = dict(own.COMMANDS)
    seen = {own.__name__}
    for ep in _entry_points():
        if ep.value in seen:
            continue
        seen.add(ep.value)
        try:
            extra = importlib.import_module(ep.value).COMMANDS
        except (ImportError, AttributeError) as exc:
            log.debug("commands of %s (%s) left out: %s", ep.name, ep.value, exc)
            continue
        for name, entry in extra.items():
            if name in table:
                log.warning("command %r of %s is already registered by %s: ignored", name, ep.value, table[name][0])
                continue
            table[name] = entry
    return table


class EntryPoint(NamedTuple):
    name: str
    value: str  # the module with the COMMANDS table


def _entry_points() -> list[EntryPoint]:
    """The entry points of ``ENTRY_POINT_GROUP``, from the ``entry_points.txt`` of every distribution installed on
    ``sys.path`` (the first of each name, as ``importlib.metadata.entry_points`` takes them).

    The same files importlib.metadata reads, without importing it: its import (the email parser, csv, inspect,
    zipfile's path support) and its scan took 30–70 ms of CPU of every command's start here (``python -X
    importtime``, ``time.process_time``), up to a tenth of what ``acf-bridge replay`` spends before its first
    sample."""
    seen: set[str] = set()
    found: list[EntryPoint] = []
    for entry in sys.path:
        try:
            names = sorted(os.listdir(entry or "."))
        except OSError:  # not a directory (a zip), or gone
            continue
        for meta in names:
            base = meta.removesuffix(".dist-info") if meta.endswith(".dist-info") else meta.removesuffix(".egg-info")
            if base == meta:
                continue
            dist = base.split("-")[0].lower().replace("_", "-").replace(".", "-")
            if dist in seen:
                continue
            seen.add(dist)
            try:
                with open(os.path.join(entry or ".", meta, "entry_points.txt"), encoding="utf-8") as f:
                    text = f.read()
            except OSError:
                continue
            found += _group_entries(text, ENTRY_POINT_GROUP)
    return found


def _group_entries(text: str, group: str) -> list[EntryPoint]:
    """``name = value`` lines of section ``[group]`` of an ``entry_points.txt`` (an INI file)."""
    out, section = [], None
    for line in text.splitlines():
        line = line.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1].strip()
        elif section == group and "=" in line:
            name, _, value = line.partition("=")
            out.append(EntryPoint(name.strip(), value.strip()))
    return out


def version() -> str:
    from importlib import metadata

    try:
        return metadata.version("acf-bridge")
    except metadata.PackageNotFoundError:
        return "unknown (not installed: pip install -e .)"


class _VersionAction(argparse.Action):
    """``--version``: the installed version, looked up only when asked (importlib.metadata is slow to import)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"acf-bridge {version()}")  # to stdout, as argparse's own version action
        parser.exit()


def command_parser(name: str, table: dict[str, tuple[str, str]] | None = None) -> tuple[argparse.ArgumentParser, object]:
    """The argument parser of one command, as ``acf-bridge NAME`` parses it, and the command's module."""
    table = commands() if table is None else table
    module_name, text = table[name]
    module = importlib.import_module(module_name)
    parser = Parser(prog=f"acf-bridge {name}", description=text)
    module.add_arguments(parser)
    _add_log_level(parser)
    return parser, module


def _add_log_level(parser: argparse.ArgumentParser) -> None:
    """List ``--log-level`` in every (sub)command's help; ``main`` takes it off the line before parsing."""
    parser.add_argument("--log-level", choices=LOG_LEVELS, default=argparse.SUPPRESS,
                        help="the project's log level (default INFO); accepted anywhere on the line")
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):
                _add_log_level(sub)


def _top_parser(table: dict[str, tuple[str, str]]) -> argparse.ArgumentParser:
    parser = Parser(
        prog="acf-bridge",
        description="Adaptive complementary filter attitude estimation and an Xsens MTi to MAVLink bridge.",
        epilog="commands:\n"
        + "\n".join(f"  {name:<16}{text}" for name, (_, text) in table.items())
        + "\n\n'acf-bridge COMMAND --help' tells more.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("command", choices=list(table), metavar="COMMAND")
    parser.add_argument("--log-level", default="INFO", choices=LOG_LEVELS,
                        help="the project's log level (also accepted after the command)")
    parser.add_argument("--version", action=_VersionAction, help="show the installed version and exit")
    return parser


def _take_log_level(argv: list[str]) -> tuple[str, list[str]]:
    """``--log-level LEVEL`` / ``--log-level=LEVEL`` from anywhere before a ``--``, and the rest of the line."""
    level, rest, i = "INFO", [], 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--":
            rest += argv[i:]
            break
        if arg == "--log-level" or arg.startswith("--log-level="):
            value = arg.partition("=")[2] if "=" in arg else (argv[i + 1] if i + 1 < len(argv) else "")
            i += 1 if "=" in arg else 2
            if value.upper() not in LOG_LEVELS:
                raise InputError(f"--log-level {value!r}", "not a level", f"use one of {', '.join(LOG_LEVELS)}")
            level = value.upper()
            continue
        rest.append(arg)
        i += 1
    return level, rest


def project_loggers(table: dict[str, tuple[str, str]] | None = None) -> tuple[str, ...]:
    """The runtime's packages and those that registered commands (``sitl`` when installed): the loggers that
    ``--log-level`` sets."""
    table = commands() if table is None else table
    return tuple(dict.fromkeys((*RUNTIME_LOGGERS, *(module.split(".")[0] for module, _ in table.values()))))


def configure_logging(level: str, table: dict[str, tuple[str, str]] | None = None) -> dict[str, int]:
    """The project's loggers at ``level``, everyone else's at WARNING, all to stderr; returns the levels the
    project's loggers had (``main`` puts them back, for callers in the same process such as tests)."""
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        stream=sys.stderr)
    names = project_loggers(table)
    before = {name: logging.getLogger(name).level for name in names}
    for name in names:
        logging.getLogger(name).setLevel(getattr(logging, level))
    return before


def _stdout_closed() -> int:
    """The reader of our output went away (``acf-bridge ... | head``): what it read was written, so no
    traceback; stdout goes to /dev/null so that the interpreter's last flush cannot fail again. 141 is what a
    shell reports for a process ended by SIGPIPE, as other tools in a pipeline end."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return EXIT_PIPE_CLOSED


def _say(name: str, exc: BaseException) -> None:
    text = " ".join(str(exc).split())  # one line, whatever the message held
    print(f"acf-bridge {name}: {text}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    table = commands()
    top = _top_parser(table)
    try:
        log_level, argv = _take_log_level(argv)
    except InputError as exc:
        print(f"acf-bridge: {exc}", file=sys.stderr)
        return EXIT_INPUT
    if not argv or argv[0] not in table:
        if argv and not argv[0].startswith("-"):
            print(f"acf-bridge: unknown command {argv[0]!r}; the commands are {', '.join(table)} "
                  "(a command missing from that list: reinstall with 'python3 dev.py setup')", file=sys.stderr)
            return EXIT_INPUT
        top.parse_args(argv[:1] or ["--help"])
        return EXIT_INPUT
    name, rest = argv[0], argv[1:]
    parser, module = command_parser(name, table)
    args = parser.parse_args(rest)
    levels_before = configure_logging(log_level, table)
    try:
        code = int(module.run(args) or 0)
        sys.stdout.flush()  # here, where a closed pipe is caught, rather than at the interpreter's exit
        return code
    except BrokenPipeError:
        return _stdout_closed()
    except InputError as exc:
        _say(name, exc)
        return EXIT_INPUT
    except ModuleNotFoundError as exc:  # an optional dependency (sitl/extras.py) names its own pip install
        if not getattr(exc, "pip_install", None):
            raise
        _say(name, exc)
        return EXIT_MISSING_EXTRA
    except OSError as exc:
        if exc.filename is None:  # not about a path the user gave: a bug or the machine, keep the traceback
            raise
        _say(name, from_os_error(exc))
        return EXIT_INPUT
    except KeyboardInterrupt:
        return 130
    finally:
        for logger_name, level in levels_before.items():
            logging.getLogger(logger_name).setLevel(level)


if __name__ == "__main__":
    sys.exit(main())
