"""The one rule for bad input (issue 13): every subcommand, on every input kind it reads, given a missing,
empty, cut, wrong-format or wrong-valued input, prints ONE line naming the input and the fix and exits 2,
never a traceback.

The subcommands are enumerated from the CLI's own parser (``bridge.cli.commands()`` and each command's
subparsers), so a new subcommand without a row here fails ``test_every_subcommand_has_rows``; every option
of a subcommand that names a file or folder must be covered by a row or listed in ``NOT_CHECKED`` with the
reason (``test_every_path_option_has_a_row``). Most rows run in-process through ``bridge.cli.main`` (fast);
one row per subcommand runs the real ``acf-bridge`` in a subprocess.

A cut PX4 log, Xsens byte stream or CSV is not refused: the whole part is read and a warning says how much
and that the tail was cut (a log cut by a power loss is still worth reading); those rows expect exit 0 and
that warning.
"""
from __future__ import annotations

import argparse
import logging
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from bridge import cli

FIXTURES = Path(__file__).resolve().parent / "fixtures"
RECORDINGS = {  # input kind -> a good file of that kind
    ".npz": FIXTURES / "broad" / "07_excerpt.npz",
    ".hdf5": FIXTURES / "broad" / "07_excerpt.hdf5",
    ".mat": FIXTURES / "broad" / "07_excerpt.mat",
    ".ulg": FIXTURES / "ulog" / "sample_excerpt.ulg",
    ".bin": FIXTURES / "xsens" / "1" / "output.bin",
    ".csv": FIXTURES / "csv" / "broad_07_excerpt.csv",
}
# what a file of another format looks like under this suffix (a wrong extension)
FOREIGN = {".npz": ".csv", ".hdf5": ".npz", ".mat": ".ulg", ".ulg": ".npz", ".bin": ".csv", ".csv": ".npz"}
AS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


# ------------------------------------------------------------------------------------------- defective files
def missing(tmp: Path, good: Path) -> Path:
    return tmp / f"absent{good.suffix}"


def empty(tmp: Path, good: Path) -> Path:
    path = tmp / f"empty{good.suffix}"
    path.write_bytes(b"")
    return path


def cut(tmp: Path, good: Path) -> Path:
    """The file cut at a byte chosen at random (seeded) in its middle half, not at a line end."""
    data = good.read_bytes()
    at = int(np.random.default_rng(len(data)).integers(len(data) // 4, 3 * len(data) // 4))
    while data[at - 1:at] in (b"\n", b"\r"):
        at += 1
    path = tmp / f"cut{good.suffix}"
    path.write_bytes(data[:at])
    return path


def garbage(tmp: Path, good: Path) -> Path:
    path = tmp / f"garbage{good.suffix}"
    path.write_bytes(np.random.default_rng(7).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    return path


def folder(tmp: Path, good: Path) -> Path:
    path = tmp / f"folder{good.suffix}"
    path.mkdir()
    return path


def unreadable(tmp: Path, good: Path) -> Path:
    if AS_ROOT:
        pytest.skip("running as root: every file is readable")
    path = tmp / f"unreadable{good.suffix}"
    shutil.copy(good, path)
    path.chmod(0)
    return path


def wrong_suffix(tmp: Path, good: Path) -> Path:
    path = tmp / f"renamed{good.suffix}"
    shutil.copy(RECORDINGS[FOREIGN[good.suffix]], path)
    return path


def text(tmp: Path, good: Path, body: str) -> Path:
    path = tmp / f"written{good.suffix}"
    path.write_text(body)
    return path


DEFECTS: dict[str, Callable[[Path, Path], Path]] = {
    "missing": missing, "empty": empty, "cut": cut, "garbage": garbage, "folder": folder,
    "unreadable": unreadable, "wrong-suffix": wrong_suffix,
}
SOME_DEFECTS = {k: DEFECTS[k] for k in ("missing", "cut", "garbage", "folder")}
# a cut of these formats is read up to the cut, with a warning (see the module docstring)
CUT_TOLERATED = {".ulg", ".bin", ".csv"}


# ------------------------------------------------------------------------------------------------ the table
@dataclass(frozen=True)
class Row:
    """``acf-bridge ARGV`` where ``{in}`` is the defective input and ``{tmp}`` a scratch folder."""

    leaf: str  # "replay", "xsens dump", "evaluate broad": the subcommand
    option: str  # the option (or "INPUT") that carries the defect
    argv: tuple[str, ...]
    make: Callable[[Path], str] | None = None  # builds the defective input in tmp; None: argv says it all
    expect_in_line: str = "{in}"  # the one line must contain this (the input's name)
    status: int = 2
    warning: str | None = None  # exit-0 rows: a log warning that must say this

    @property
    def id(self) -> str:
        return f"{self.leaf}|{self.option}|{self.label}"

    label: str = ""


def _file_rows(leaf: str, option: str, argv: tuple[str, ...], kinds=RECORDINGS, defects=DEFECTS) -> list[Row]:
    rows = []
    for suffix in kinds:
        good = RECORDINGS[suffix]
        for name, make in defects.items():
            if name == "cut" and suffix in CUT_TOLERATED:
                if leaf != "replay":
                    continue  # only replay runs to the end in a test's time; the warning is the loader's
                rows.append(Row(leaf, option, argv, lambda tmp, m=make, g=good: str(m(tmp, g)), "{in}", 0,
                                "the tail was cut", label=f"{suffix}:{name}"))
                continue
            rows.append(Row(leaf, option, argv, lambda tmp, m=make, g=good: str(m(tmp, g)), label=f"{suffix}:{name}"))
    return rows


def _toml(body: str) -> Callable[[Path], str]:
    def make(tmp: Path) -> str:
        path = tmp / "written.toml"
        path.write_text(body)
        return str(path)
    return make


def _defect(name: str, suffix: str) -> Callable[[Path], str]:
    good = FIXTURES / f"good{suffix}"  # only the suffix matters for missing / folder / garbage
    return lambda tmp: str(DEFECTS[name](tmp, good))


def _bad_cell_csv(tmp: Path) -> str:
    """The CSV fixture with one cell of its file line 21 made a word."""
    lines = RECORDINGS[".csv"].read_text().splitlines()
    cells = lines[20].split(",")
    cells[3] = "abc"
    lines[20] = ",".join(cells)
    path = tmp / "bad_cell.csv"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def _time_back_csv(tmp: Path) -> str:
    """A CSV whose third sample's time lies before the second's."""
    path = tmp / "time_back.csv"
    rows = ["0,0,0,0,0,0,-9.81", "0.01,0,0,0,0,0,-9.81", "0.005,0,0,0,0,0,-9.81", "0.02,0,0,0,0,0,-9.81"]
    path.write_text(",".join(("t_s", "gyr_x_rad_s", "gyr_y_rad_s", "gyr_z_rad_s", "acc_x_m_s2", "acc_y_m_s2",
                              "acc_z_m_s2")) + "\n" + "\n".join(rows) + "\n")
    return str(path)


def _file_in_place_of_folder(tmp: Path) -> str:
    path = tmp / "a_file"
    path.write_text("x")
    return str(path)


def _cut_trial_folder(tmp: Path) -> str:
    data = tmp / "trials"
    data.mkdir()
    (data / "07_excerpt.npz").write_bytes(RECORDINGS[".npz"].read_bytes()[:50_000])
    return str(data)


def _trial_folder(tmp: Path) -> str:
    data = tmp / "trials"
    data.mkdir(exist_ok=True)
    shutil.copy(RECORDINGS[".npz"], data / "07_excerpt.npz")
    return str(data)


def _empty_folder(tmp: Path) -> str:
    path = tmp / "nothing"
    path.mkdir()
    return str(path)


def _value(text: str) -> Callable[[Path], str]:
    return lambda tmp: text


LINK = "{tmp}/mti"
ROWS: list[Row] = [
    # ---- the recordings: one loader behind replay, emulate, sitl, identify
    *_file_rows("replay", "INPUT", ("replay", "{in}", "--output", "{tmp}/out.npz")),
    # the same loader: every defect through replay, the telling ones through the others (the suite's time)
    *_file_rows("emulate", "INPUT", ("emulate", "{in}", "--link", LINK), defects=SOME_DEFECTS),
    *_file_rows("sitl", "INPUT", ("sitl", "{in}"), defects=SOME_DEFECTS),
    *_file_rows("identify", "INPUT", ("identify", "{in}", "--out", "{tmp}/m.toml"), defects=SOME_DEFECTS),
    Row("replay", "INPUT", ("replay", "{in}", "--output", "{tmp}/o.npz"), _bad_cell_csv, "line 21, column",
        label=".csv:bad cell"),
    Row("replay", "INPUT", ("replay", "{in}", "--output", "{tmp}/o.npz"), _time_back_csv, "t = 0.005 s after t = 0.01 s",
        label=".csv:time back"),
    Row("replay", "INPUT", ("replay", "{in}", "--output", "{tmp}/o.npz"), _value("scenario:nope"), "nope",
        label="unknown scenario"),
    Row("replay", "INPUT", ("replay", "{in}", "--output", "{tmp}/o.npz"), _value("recording.txt"), "recording.txt",
        label="unknown suffix"),
    Row("replay", "--output", ("replay", "default", "--output", "{in}"), lambda tmp: str(folder(tmp, Path("x.npz"))),
        label="folder"),
    Row("replay", "--output", ("replay", "default", "--output", "{in}"),
        lambda tmp: _file_in_place_of_folder(tmp) + "/out.npz", label="under a file"),
    Row("replay", "--estimator", ("replay", "default", "-o", "{tmp}/o.npz", "--estimator", "{in}"), _value("foo"),
        "foo", label="unknown"),
    Row("replay", "--param", ("replay", "default", "-o", "{tmp}/o.npz", "--param", "{in}"), _value("kp_1_s=abc"),
        "kp_1_s", label="not a number"),
    Row("replay", "--param", ("replay", "default", "-o", "{tmp}/o.npz", "--param", "{in}"), _value("nokey"),
        "nokey", label="no ="),
    Row("replay", "--mounting", ("replay", "default", "-o", "{tmp}/o.npz", "--mounting", "{in}"), _value("sideways"),
        "sideways", label="unknown"),
    Row("replay", "--start-s", ("replay", "default", "-o", "{tmp}/o.npz", "--start-s", "{in}"), _value("1e6"),
        "window", label="after the end"),
    # ---- emulate's other inputs
    Row("emulate", "--link", ("emulate", "default", "--link", "{in}"), lambda tmp: str(tmp / "no" / "such" / "mti"),
        label="folder missing"),
    Row("emulate", "--write-log", ("emulate", "default", "--link", LINK, "--write-log", "{in}"),
        lambda tmp: str(folder(tmp, Path("x.npz"))), label="folder"),
    Row("emulate", "--events", ("emulate", "default", "--link", LINK, "--events", "{in}"),
        lambda tmp: _file_in_place_of_folder(tmp) + "/ev.jsonl", label="under a file"),
    Row("emulate", "--sign", ("emulate", "default", "--link", LINK, "--sign", "{in}"), _value("gyr_q"), "gyr_q",
        label="unknown axis"),
    Row("emulate", "--drop", ("emulate", "default", "--link", LINK, "--drop", "{in}"), _value("2"), "2",
        label="not a probability"),
    Row("emulate", "--rate", ("emulate", "default", "--link", LINK, "--rate", "{in}"), _value("-5"), "-5",
        label="negative"),
    *[Row("emulate", flag, ("emulate", "default", "--link", LINK, f"{flag}={{in}}"), _value(v), v, label=label)
      for flag, v, label in (("--stall", "3:-1", "negative length"), ("--stall", "nan:1", "not a time"),
                             ("--vanish", "-2:1", "negative start"), ("--linger", "-3", "negative"),
                             ("--baud", "7", "not an MTi baud rate"))],
    # ---- sitl's other inputs
    Row("sitl", "--json", ("sitl", "default", "--json", "{in}"), lambda tmp: str(folder(tmp, Path("x.json"))),
        label="folder"),
    Row("sitl", "--report", ("sitl", "default", "--report", "{in}"), _file_in_place_of_folder, label="a file"),
    Row("sitl", "--inject-sign", ("sitl", "default", "--inject-sign", "{in}"), _value("gyr_q"), "gyr_q",
        label="unknown axis"),
    Row("sitl", "--inject-drop", ("sitl", "default", "--inject-drop", "{in}"), _value("5"), "5",
        label="not a probability"),
    Row("sitl", "--speed", ("sitl", "default", "--speed", "{in}"), _value("-1"), "-1", label="negative"),
    *[Row("sitl", flag, ("sitl", "default", f"{flag}={{in}}"), _value(v), v, label=label)
      for flag, v, label in (("--warmup", "-2", "negative"), ("--stop-daemon-at", "-1", "negative"),
                             ("--inject-stall", "5:0", "zero length"), ("--inject-vanish", "inf:1", "not a time"))],
    Row("sitl", "--short", ("sitl", "--closed-loop", "--short", "{in}"), _value("scenario:steps"), "--short",
        label="with an INPUT"),
    # ---- identify's other inputs
    Row("identify", "--reference", ("identify", "scenario:sine", "--axis", "roll", "--reference", "{in}"),
        _defect("missing", ".csv"), label="missing"),
    Row("identify", "--reference", ("identify", "scenario:sine", "--axis", "roll", "--reference", "{in}"),
        _defect("folder", ".csv"), label="folder"),
    Row("identify", "--reference", ("identify", "scenario:sine", "--axis", "roll", "--reference", "{in}"),
        _defect("garbage", ".csv"), label="garbage"),
    Row("identify", "--reference", ("identify", "scenario:sine", "--reference", "{in}"), _defect("garbage", ".csv"),
        "--axis", label="without --axis"),
    *[Row("identify", flag, ("identify", "scenario:sine", f"{flag}={{in}}"), _value(v), v, label=label)
      for flag, v, label in (("--segment-s", "-1", "negative"), ("--segment-s", "nan", "not a number"),
                             ("--min-coherence", "2", "above 1"), ("--min-power", "-1", "negative"))],
    Row("identify", "--freqs-hz", ("identify", "scenario:sine", "--freqs-hz", "{in}"), _value("0.1,x"), "0.1,x",
        label="not a number"),
    Row("identify", "--freqs-hz", ("identify", "scenario:sine", "--freqs-hz", "{in}"), _value("-1"), "-1",
        label="negative"),
    Row("identify", "--base", ("identify", "scenario:sine", "--base", "{in}"), _defect("missing", ".toml"),
        label="missing"),
    Row("identify", "--base", ("identify", "scenario:sine", "--base", "{in}"), _defect("garbage", ".toml"),
        label="garbage"),
    Row("identify", "--out", ("identify", "scenario:sine", "--out", "{in}"),
        lambda tmp: _file_in_place_of_folder(tmp) + "/m.toml", label="under a file"),
    Row("identify", "--plot", ("identify", "scenario:sine", "--plot", "{in}"), _file_in_place_of_folder,
        label="a file"),
    Row("identify", "--json", ("identify", "scenario:sine", "--json", "{in}"),
        lambda tmp: str(folder(tmp, Path("x.json"))), label="folder"),
    # ---- design
    *[Row("design", "--sensor-models", ("design", "--sensor-models", "{in}"), _defect(d, ".toml"), label=d)
      for d in ("missing", "empty", "garbage", "folder")],
    Row("design", "--sensor-models", ("design", "--sensor-models", "{in}"), _value("nope"), "nope", label="no preset"),
    Row("design", "--sensor-models", ("design", "--sensor-models", "{in}"),
        _toml('format = "acf-sensor-models"\nversion = 1\n[acc]\nnum = "x"\n'), label="wrong value"),
    Row("design", "--sensor-models", ("design", "--sensor-models", "{in}"),
        _toml('format = "acf-bridge-sensor-models"\nversion = 1\n[acc]\nnum = [2.0]\nden = [1.0]\n'),
        label="DC gain not 1"),
    Row("design", "--highpass-corner", ("design", "--highpass-corner", "{in}"), _value("5"), "--highpass-corner",
        label="unstable compensator"),
    Row("design", "--lowpass-corner", ("design", "--lowpass-corner", "{in}"), _value("-1"), "--lowpass-corner",
        label="negative"),
    Row("design", "--rate", ("design", "--rate", "{in}"), _value("0"), "--rate", label="zero"),
    Row("design", "--plot", ("design", "--plot", "{in}"), _file_in_place_of_folder, label="a file"),
    # ---- evaluate broad
    Row("evaluate broad", "--data", ("evaluate", "broad", "--data", "{in}"), _value("/no/such/folder"),
        label="missing"),
    Row("evaluate broad", "--data", ("evaluate", "broad", "--data", "{in}"), _file_in_place_of_folder, label="a file"),
    Row("evaluate broad", "--data", ("evaluate", "broad", "--data", "{in}"), _empty_folder, label="no trials"),
    Row("evaluate broad", "--data", ("evaluate", "broad", "--data", "{in}"), _cut_trial_folder, "07_excerpt.npz",
        label="a cut trial"),
    Row("evaluate broad", "--estimators", ("evaluate", "broad", "--data", "{tmp}/trials", "--estimators", "{in}"),
        lambda tmp: (_trial_folder(tmp), "foo")[1], "foo", label="unknown"),
    Row("evaluate broad", "--trials", ("evaluate", "broad", "--data", "{tmp}/trials", "--trials", "{in}"),
        lambda tmp: (_trial_folder(tmp), "nope")[1], "nope", label="unknown"),
    Row("evaluate broad", "--trials", ("evaluate", "broad", "--data", "{tmp}/trials", "--trials", "{in}"),
        lambda tmp: (_trial_folder(tmp), ",")[1], "--trials", label="empty list"),
    *[Row("evaluate broad", "--grid", ("evaluate", "broad", "--data", "{tmp}/trials", "--grid", "{in}"),
          lambda tmp, d=d: (_trial_folder(tmp), _defect(d, ".toml")(tmp))[1], label=d)
      for d in ("missing", "empty", "garbage", "folder")],
    Row("evaluate broad", "--grid", ("evaluate", "broad", "--data", "{tmp}/trials", "--grid", "{in}"),
        lambda tmp: (_trial_folder(tmp), _toml("[acf]\nkp_1_s = []\n")(tmp))[1], label="empty list"),
    Row("evaluate broad", "--grid", ("evaluate", "broad", "--data", "{tmp}/trials", "--estimators", "acf", "--grid",
                                     "{in}"),
        lambda tmp: (_trial_folder(tmp), _toml('[acf]\nkp_1_s = [0.5, "a"]\n')(tmp))[1], "--grid [acf] kp_1_s",
        label="wrong value"),
    Row("evaluate broad", "--trials-json", ("evaluate", "broad", "--data", "{tmp}/trials", "--trials-json", "{in}"),
        lambda tmp: (_trial_folder(tmp), str(tmp / "absent.json"))[1], label="missing"),
    *[Row("evaluate broad", "--trials-json", ("evaluate", "broad", "--data", "{tmp}/trials", "--trials-json", "{in}"),
          lambda tmp, body=body: (_trial_folder(tmp), str(text(tmp, Path("t.json"), body)))[1], label=label)
      for label, body in (("cut", '{"trials": {"07_excerpt": {"groups"'), ("a list", "[1, 2]"),
                          ("no groups", '{"trials": {"07_excerpt": {"description": "x"}}}'))],
    Row("evaluate broad", "--json", ("evaluate", "broad", "--data", "{tmp}/trials", "--json", "{in}"),
        lambda tmp: (_trial_folder(tmp), str(folder(tmp, Path("x.json"))))[1], label="folder"),
    Row("evaluate broad", "--report", ("evaluate", "broad", "--data", "{tmp}/trials", "--report", "{in}"),
        lambda tmp: (_trial_folder(tmp), _file_in_place_of_folder(tmp))[1], label="a file"),
    Row("evaluate broad", "--jobs", ("evaluate", "broad", "--data", "{tmp}/trials", "--jobs", "{in}"),
        lambda tmp: (_trial_folder(tmp), "0")[1], "--jobs", label="zero"),
    # ---- evaluate thesis
    *[Row("evaluate thesis", "--sensor-models", ("evaluate", "thesis", "--sensor-models", "{in}"), _defect(d, ".toml"),
          label=d) for d in ("missing", "garbage", "folder")],
    Row("evaluate thesis", "--sensor-models", ("evaluate", "thesis", "--rows", "sine-y-1hz", "--estimators", "acf",
                                               "--sensor-models", "{in}"),
        _toml('format = "acf-bridge-sensor-models"\nversion = 1\n[acc]\nnum = [2.0]\nden = [1.0]\n'),
        label="DC gain not 1"),
    Row("evaluate thesis", "--estimators", ("evaluate", "thesis", "--estimators", "{in}"), _value("foo"), "foo",
        label="unknown"),
    Row("evaluate thesis", "--rows", ("evaluate", "thesis", "--rows", "{in}"), _value("nope"), "nope",
        label="unknown"),
    Row("evaluate thesis", "--rate", ("evaluate", "thesis", "--rate", "{in}"), _value("-1"), "--rate",
        label="negative"),
    Row("evaluate thesis", "--rows", ("evaluate", "thesis", "--rows", "{in}"), _value(","), "--rows",
        label="empty list"),
    Row("evaluate thesis", "--scheduler", ("evaluate", "thesis", "--rows", "sine-y-1hz", "--estimators", "gyro",
                                           "--scheduler", "{in}"), _value("nonsense"), "--scheduler nonsense",
        label="not an address"),
    Row("evaluate broad", "--scheduler", ("evaluate", "broad", "--data", "{tmp}/trials", "--estimators", "gyro",
                                          "--scheduler", "{in}"),
        lambda tmp: (_trial_folder(tmp), "nonsense")[1], "--scheduler nonsense", label="not an address"),
    Row("evaluate thesis", "--json", ("evaluate", "thesis", "--json", "{in}"),
        lambda tmp: str(folder(tmp, Path("x.json"))), label="folder"),
    Row("evaluate thesis", "--report", ("evaluate", "thesis", "--report", "{in}"), _file_in_place_of_folder,
        label="a file"),
    # ---- xsens dump / info
    *[Row("xsens dump", "INPUT", ("xsens", "dump", "{in}"), lambda tmp, d=d: str(DEFECTS[d](tmp, RECORDINGS[".bin"])),
          label=d) for d in ("missing", "empty", "garbage", "folder", "unreadable", "wrong-suffix")],
    Row("xsens dump", "INPUT", ("xsens", "dump", "{in}", "--output", "{tmp}/out.jsonl"),
        lambda tmp: str(cut(tmp, RECORDINGS[".bin"])), status=0, warning="the tail", label="cut"),
    Row("xsens dump", "--output", ("xsens", "dump", str(RECORDINGS[".bin"]), "--output", "{in}"),
        lambda tmp: str(folder(tmp, Path("x.jsonl"))), label="folder"),
    Row("xsens info", "--port", ("xsens", "info", "--timeout", "0.05", "--port", "{in}"), _value("/dev/no-such-port"),
        label="missing"),
    # ---- run (the daemon: its own configuration errors, logged as one line)
    Row("run", "--config", ("run", "--config", "{in}"), _defect("missing", ".toml"), label="missing"),
    Row("run", "--config", ("run", "--config", "{in}"), _defect("folder", ".toml"), label="folder"),
    Row("run", "--config", ("run", "--config", "{in}"), _defect("garbage", ".toml"), label="garbage"),
    Row("run", "--config", ("run", "--config", "{in}"), _toml('[device]\nport = "/dev/tt'), label="cut"),
    # the parameter must be the configured estimator's (the daemon's default is acf-plus, which has no kp_1_s: a
    # row without the name would be refused as an unknown parameter and pass for the wrong reason)
    Row("run", "--config", ("run", "--config", "{in}"),
        _toml('[estimator]\nname = "acf"\n[estimator.params]\nkp_1_s = "0.5"\n'), "kp_1_s = '0.5' is text",
        label="text for a number"),
    Row("run", "--config", ("run", "--config", "{in}"), _toml('[estimator.params]\ntau_acc_s = "3"\n'),
        "tau_acc_s = '3' is text", label="text for a number (default estimator)"),
    Row("run", "--config", ("run", "--config", "{in}"), _toml('[device]\nrate_hz = "50"\n'), "rate_hz",
        label="text for a rate"),
    Row("run", "--config", ("run", "--config", "{in}"), _toml("[device]\nspeed = 3\n"), "speed", label="unknown key"),
    Row("run", "--signing-key", ("run", "--mavlink", "udpout:127.0.0.1:9", "--signing-key", "{in}"),
        _defect("missing", ".key"), label="missing"),
    Row("run", "--signing-key", ("run", "--mavlink", "udpout:127.0.0.1:9", "--signing-key", "{in}"),
        _defect("garbage", ".key"), label="garbage"),
    Row("run", "--mavlink", ("run", "--mavlink", "{in}"), _value("carrier-pigeon"), "carrier-pigeon", label="bad URL"),
    Row("run", "--mounting", ("run", "--mounting", "{in}"), _value("sideways"), "sideways", label="unknown"),
    Row("run", "--param", ("run", "--param", "{in}"), _value("nokey=1"), "nokey", label="unknown"),
    Row("run", "--estimator", ("run", "--estimator", "{in}"), _value("foo"), "foo", label="unknown"),
    # ---- warm-up (the daemon's configuration, checked as the daemon checks it)
    Row("warm-up", "--config", ("warm-up", "--config", "{in}"), _defect("missing", ".toml"), label="missing"),
    Row("warm-up", "--config", ("warm-up", "--config", "{in}"), _defect("garbage", ".toml"), label="garbage"),
    Row("warm-up", "--config", ("warm-up", "--config", "{in}"), _toml('[estimator.params]\ntau_acc_s = "3"\n'),
        "tau_acc_s = '3' is text", label="text for a number"),
    Row("warm-up", "--signing-key", ("warm-up", "--signing-key", "{in}"), _defect("missing", ".key"),
        label="missing"),
    Row("warm-up", "--estimator", ("warm-up", "--estimator", "{in}"), _value("foo"), "foo", label="unknown"),
    # ---- install-service
    Row("install-service", "--output", ("install-service", "--output", "{in}"),
        lambda tmp: _file_in_place_of_folder(tmp) + "/acf-bridge.service", label="under a file"),
]

# Options that name a path but are not checked here, each with its reason.
NOT_CHECKED = {
    ("run", "--device"): "the daemon waits for the device and retries it (a USB adapter may come later): by design",
    ("run", "--state-file"): "an unreadable state file is logged and the daemon starts from the configured values",
    ("run", "--record"): "checked when the daemon starts the recorder (after the estimator warm-up); "
                         "tests/bridge/daemon covers recording",
    ("warm-up", "--device"): "warm-up compiles; it opens no device",
    ("warm-up", "--state-file"): "warm-up compiles; it reads no parameter state",
    ("warm-up", "--record"): "warm-up compiles; it records nothing",
    ("install-service", "--config"): "need not exist yet: the command says to create it",
    ("sitl", "--inject-mounting"): "a fault injected on purpose: handed to the daemon verbatim, whose refusal ends the "
                                   "run with its own message (tests/sitl/harness/test_harness_replay.py)",
    ("install-service", "--python"): "written into the unit verbatim; --verify runs systemd-analyze on it",
}


# ------------------------------------------------------------------------------------------- the parser's view
def leaves() -> dict[str, argparse.ArgumentParser]:
    """Every subcommand, from the CLI's own parsers: 'replay', 'xsens dump', 'evaluate broad', ..."""
    out: dict[str, argparse.ArgumentParser] = {}
    table = cli.commands()

    def walk(name: str, parser: argparse.ArgumentParser) -> None:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            out[name] = parser
            return
        for sub_name, sub in subs[0].choices.items():
            walk(f"{name} {sub_name}", sub)

    for name in table:
        walk(name, cli.command_parser(name, table)[0])
    return out


PATH_METAVARS = ("FILE", "DIR", "OUT", "PATH", "INPUT", "PORT", "EXE")
PATH_DESTS = ("input", "output", "port", "link")


def path_options(parser: argparse.ArgumentParser) -> set[str]:
    """The options (and positionals, as INPUT) of a parser that name a file, folder or port."""
    found = set()
    for action in parser._actions:
        metavar = str(action.metavar or "")
        names = action.option_strings
        is_path = action.type is Path or any(m in metavar.upper() for m in PATH_METAVARS)
        if not (is_path or action.dest in PATH_DESTS):
            continue
        found.add(next((n for n in names if n.startswith("--")), names[0]) if names else "INPUT")
    return found


def test_every_subcommand_has_rows():
    have = {row.leaf for row in ROWS}
    missing_rows = sorted(set(leaves()) - have)
    assert not missing_rows, f"subcommands without a bad-input row in tests/test_bad_input.py: {missing_rows}"
    assert len(leaves()) >= 11  # run, install-service, xsens dump/info, replay, emulate, sitl, evaluate x2, ...


def test_every_path_option_has_a_row():
    covered = {(row.leaf, row.option) for row in ROWS} | set(NOT_CHECKED)
    gaps = sorted((leaf, opt) for leaf, parser in leaves().items() for opt in path_options(parser)
                  if (leaf, opt) not in covered)
    assert not gaps, f"options naming a path without a bad-input row (or a reason in NOT_CHECKED): {gaps}"


# ------------------------------------------------------------------------------------------------ running
def _argv(row: Row, tmp: Path) -> tuple[list[str], str]:
    value = row.make(tmp) if row.make else ""
    argv = [a.replace("{in}", value).replace("{tmp}", str(tmp)) for a in row.argv]
    return argv, row.expect_in_line.replace("{in}", value)


def _check(row: Row, status: int, err_lines: list[str], expect: str, warnings: list[str]) -> None:
    assert not any("Traceback" in line for line in err_lines), "\n".join(err_lines)
    assert status == row.status, f"exit {status}, expected {row.status}: {err_lines}"
    if row.status == 2:
        assert len(err_lines) == 1, f"expected ONE line, got {len(err_lines)}: {err_lines}"
        assert expect in err_lines[0], f"the line does not name {expect!r}: {err_lines[0]}"
    if row.warning:
        assert any(row.warning in w for w in warnings), f"no warning saying {row.warning!r}: {warnings}"


@pytest.mark.parametrize("row", ROWS, ids=[r.id for r in ROWS])
def test_bad_input_gives_one_line_and_status_2(row, tmp_path, capsys, caplog):
    argv, expect = _argv(row, tmp_path)
    caplog.set_level(logging.WARNING)
    try:
        status = cli.main(["--log-level", "WARNING", *argv])
    except SystemExit as exc:  # argparse's own refusals
        status = exc.code
    err = capsys.readouterr().err
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    lines = [line for line in err.splitlines() if line.strip()] + errors
    _check(row, status, lines, expect, warnings)


def _command() -> list[str]:
    exe = Path(sys.executable).with_name("acf-bridge")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "bridge.cli"]


FIRST_PER_LEAF = list({row.leaf: row for row in reversed([r for r in ROWS if r.status == 2])}.values())


@pytest.mark.parametrize("row", FIRST_PER_LEAF, ids=[r.id for r in FIRST_PER_LEAF])
def test_the_real_command_gives_one_line_and_status_2(row, tmp_path):
    argv, expect = _argv(row, tmp_path)
    done = subprocess.run([*_command(), "--log-level", "WARNING", *argv], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    _check(row, done.returncode, lines, expect, [])


def test_a_bug_keeps_its_traceback(monkeypatch):
    """Only input errors become one line: anything else is a bug and must stay visible."""
    import sitl.replay

    def broken(args):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(sitl.replay, "run", broken)
    with pytest.raises(ZeroDivisionError):
        cli.main(["replay", "default", "-o", "/tmp/x.npz"])
