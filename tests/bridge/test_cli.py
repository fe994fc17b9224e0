"""bridge.cli: the habits of the command line (issue 13) and the commands the packages register."""
from __future__ import annotations

import logging
import re
import subprocess
import sys
from pathlib import Path

import pytest

from bridge import cli

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "tests" / "fixtures"


def _acf(*args: str, cwd: Path = ROOT, timeout: float = 120) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("acf-bridge")
    command = [str(exe)] if exe.exists() else [sys.executable, "-m", "bridge.cli"]
    return subprocess.run([*command, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd)


def test_version_names_the_installed_package():
    from importlib import metadata

    done = _acf("--version")
    assert done.returncode == 0
    assert done.stdout.strip() == f"acf-bridge {metadata.version('acf-bridge')}"


def test_log_level_is_accepted_after_the_command_and_only_the_project_logs_at_debug(tmp_path):
    """--log-level DEBUG after the subcommand: the project's debug lines, none from numba or other libraries."""
    done = _acf("replay", str(FIXTURES / "xsens" / "1" / "output.bin"), "--estimator", "gyro",
                "--output", str(tmp_path / "o.npz"), "--log-level", "DEBUG")
    assert done.returncode == 0, done.stderr
    names = re.findall(r"^\S+ \S+ (DEBUG|INFO|WARNING|ERROR) (\S+):", done.stderr, flags=re.M)
    assert any(level == "DEBUG" for level, _ in names), done.stderr[-2000:]
    foreign = {name for level, name in names if level in ("DEBUG", "INFO")
               and name.split(".")[0] not in cli.project_loggers()}
    assert not foreign, f"debug/info lines from other libraries: {sorted(foreign)}"


def test_the_project_loggers_are_the_runtime_s_and_the_packages_that_registered_commands():
    assert cli.project_loggers() == ("bridge", "estimators", "mavlink_defs", "sitl")
    assert cli.project_loggers({"run": ("bridge.daemon.main", "")}) == cli.RUNTIME_LOGGERS


def test_output_into_a_closed_pipe_ends_quietly_with_sigpipe_s_status():
    """``replay --list-params | head -1`` where ``head`` has left: stdout's reader is gone before the command
    writes (its read end closed here at once), so every write fails; no BrokenPipeError traceback."""
    import os

    exe = Path(sys.executable).with_name("acf-bridge")
    command = [str(exe)] if exe.exists() else [sys.executable, "-m", "bridge.cli"]
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        done = subprocess.run([*command, "replay", "--estimator", "acf-plus", "--list-params"], stdout=write_end,
                              stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(write_end)
    assert "Traceback" not in done.stderr and "BrokenPipe" not in done.stderr, done.stderr
    assert done.returncode == cli.EXIT_PIPE_CLOSED, done.stderr


def test_configure_logging_sets_the_project_loggers_not_the_root():
    before = cli.configure_logging("DEBUG")
    try:
        assert logging.getLogger("sitl.replay").isEnabledFor(logging.DEBUG)
        assert logging.getLogger("bridge.daemon").isEnabledFor(logging.DEBUG)
        assert not logging.getLogger("numba.core.ssa").isEnabledFor(logging.INFO)
    finally:
        for name, level in before.items():
            logging.getLogger(name).setLevel(level)


def test_a_wrong_log_level_is_one_line_and_status_2(capsys):
    assert cli.main(["replay", "--log-level", "LOUD"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "LOUD" in err[0] and "DEBUG" in err[0]


def test_list_params_names_the_estimator_aligns_its_columns_and_hints_a_real_parameter(capsys):
    import estimators

    for name in estimators.NAMES:
        assert cli.main(["replay", "--list-params", "--estimator", name]) == 0
        out = capsys.readouterr().out.splitlines()
        assert out[0].startswith(f"estimator {name}:"), out[0]
        hinted = re.search(r"--param (\w+)=", out[0]).group(1)
        rows = out[2:]
        names = [row.split()[0] for row in rows]
        assert hinted in names, f"{name}: the hint names {hinted!r}, not a parameter ({names})"
        value_column = {len(row) - len(row[len(row.split()[0]):].lstrip()) for row in rows}
        assert len(value_column) == 1, f"{name}: the value column starts at {sorted(value_column)}"
        assert len(rows) == len(estimators.make(name).param_items())


def test_a_param_without_equals_hints_a_real_parameter(capsys):
    import estimators

    assert cli.main(["replay", "default", "-o", "/tmp/unused.npz", "--estimator", "pcf", "--param", "gain"]) == 2
    hinted = re.search(r"--param (\w+)=", capsys.readouterr().err).group(1)
    assert hinted in {p.name for p in estimators.make("pcf").param_items()}


def test_a_recording_without_magnetometer_scores_tilt_only(tmp_path, capsys):
    """../shared's Xsens recordings 1-3 (and their excerpts here) carry no MagneticField: heading drifts with
    the gyro and cannot be scored against the MTi's own heading."""
    from sitl.loaders import load

    path = FIXTURES / "xsens" / "1" / "output.bin"
    assert not load(str(path)).has_mag
    assert cli.main(["replay", str(path), "--output", str(tmp_path / "o.npz"), "--score"]) == 0
    out = capsys.readouterr().out
    assert "heading not scored" in out and "not observable" in out
    assert re.search(r"inclination \(tilt\) \d+\.\d+°", out)
    assert not re.search(r"heading \d", out)


def test_the_runtime_names_no_tooling_command():
    """bridge/cli.py names no sitl module: the packages register their commands (entry points)."""
    source = (ROOT / "bridge" / "cli.py").read_text()
    assert "sitl." not in source and '"replay"' not in source
    table = cli.commands()
    assert {"run", "install-service", "xsens"} <= set(table)
    assert {"replay", "emulate", "sitl", "evaluate", "design", "identify"} <= set(table), \
        "sitl's commands are not registered: reinstall (python3 dev.py setup) so the entry points exist"


def test_the_runtime_runs_without_the_tooling_registered(monkeypatch, capsys, tmp_path):
    """Without sitl's entry point (a runtime-only install), the daemon's commands still work."""
    from bridge import commands as runtime

    monkeypatch.setattr(cli, "_entry_points", lambda: [])
    assert set(cli.commands()) == set(runtime.COMMANDS) >= {"run", "install-service", "xsens"}
    out = tmp_path / "dump.jsonl"
    assert cli.main(["xsens", "dump", str(FIXTURES / "xsens" / "1" / "output.bin"), "--output", str(out)]) == 0
    assert out.read_text().count("\n") == 100  # the fixture's 100 data messages
    assert cli.main(["replay"]) == 2
    assert "unknown command 'replay'" in capsys.readouterr().err


def test_the_daemon_command_imports_without_matplotlib():
    code = ("import sys; sys.modules['matplotlib'] = None\n"
            "from bridge.cli import main\n"
            "sys.exit(main(['run', '--help']))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert "--device" in done.stdout


def test_a_command_that_plots_names_the_extra_before_it_runs(tmp_path, monkeypatch, capsys):
    """The plain install has no matplotlib: ``sitl --report`` said so only after the whole run (48 s here), and
    exited 2 instead of the missing extra's 3."""
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib: ModuleNotFoundError
    assert cli.main(["sitl", "default", "--report", str(tmp_path / "rep")]) == 3
    said = capsys.readouterr()
    assert "pip install 'acf-bridge[sitl]'" in said.err
    assert "roll/pitch" not in said.out  # said before the chain ran (its table), not after


def test_a_missing_peer_names_the_bench_extra_and_exits_as_a_missing_extra(monkeypatch, capsys):
    """README: a command that needs a missing extra stops with the pip install to run, exit status 3."""
    from sitl.evaluation import peers

    monkeypatch.setattr(peers, "available", lambda name: False)
    assert cli.main(["evaluate", "broad", "--data", str(FIXTURES / "broad"), "--estimators", "acf,vqf"]) == 3
    assert "pip install 'acf-bridge[bench]'" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["replay", "--estimator"], ["evaluate"], ["nonsense-command"]])
def test_argument_errors_are_one_line(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        code = cli.main(argv)
        raise SystemExit(code)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
