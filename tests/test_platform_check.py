"""The install-time platform check (setup.py): 32-bit ARM is refused with the fix, 64-bit boards pass."""
from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _setup_module():
    spec = importlib.util.spec_from_file_location("acf_bridge_setup", ROOT / "setup.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # not __main__: defines the check, runs no setup()
    return module


def test_32_bit_arm_is_refused_with_the_fix_and_64_bit_boards_pass():
    check = _setup_module().unsupported_reason
    assert check("aarch64", 64) is None and check("x86_64", 64) is None
    reason = check("armv7l", 32)
    assert "no wheels for 32-bit ARM" in reason and "64-bit OS" in reason
    assert "32-bit ARM" in check("aarch64", 32)  # a 32-bit userland on a 64-bit kernel
    assert "no wheels for i686" in check("i686", 32)
