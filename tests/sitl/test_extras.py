"""A command that needs an optional dependency names the pip install that brings it (sitl/extras.py)."""
from __future__ import annotations

import subprocess
import sys

import pytest

from sitl import extras


def test_require_names_the_extra(monkeypatch):
    monkeypatch.setitem(extras.EXTRAS, "acf_bridge_no_such_module", ("sitl", "PX4 logs"))
    with pytest.raises(extras.MissingExtra, match=r"PX4 logs need acf_bridge_no_such_module.*pip install 'acf-bridge\[sitl\]'"):
        extras.require("acf_bridge_no_such_module")
    with pytest.raises(ModuleNotFoundError) as info:  # not an extra: the plain error, unchanged
        extras.require("acf_bridge_other_missing_module")
    assert not isinstance(info.value, extras.MissingExtra)


def test_replay_of_a_ulog_without_pyulog_says_which_pip_install(fixtures_dir, tmp_path):
    ulg = fixtures_dir / "ulog" / "sample_excerpt.ulg"
    code = ("import sys; sys.modules['pyulog'] = None; from bridge.cli import main; "
            f"sys.exit(main(['replay', {str(ulg)!r}, '--output', {str(tmp_path / 'o.npz')!r}]))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 3, done.stderr[-2000:]
    assert "pip install 'acf-bridge[sitl]'" in done.stderr and "Traceback" not in done.stderr
