"""Install-time check (the metadata is in pyproject.toml): say plainly when this board cannot run acf-bridge.

numba (the estimator kernels) ships wheels for x86-64 and 64-bit ARM (aarch64: Raspberry Pi 3/4/5 and Zero 2 W
with a 64-bit OS, Jetson); on 32-bit ARM (armv6l/armv7l: 32-bit Raspberry Pi OS) or 32-bit x86 pip would try to
build llvmlite from source and fail deep inside LLVM's build. This stops before that, with the fix.
ACF_BRIDGE_SKIP_PLATFORM_CHECK=1 skips it (e.g. with numba built by hand or from piwheels).
"""
import os
import platform
import sys

from setuptools import setup

SUPPORTED_MACHINES = ("x86_64", "amd64", "aarch64", "arm64")


def unsupported_reason(machine: str, bits: int) -> str | None:
    """Why acf-bridge cannot be installed on this machine, or None."""
    m = machine.lower()
    if m in SUPPORTED_MACHINES and bits == 64:
        return None
    if m.startswith("arm") or m.startswith("aarch64"):
        return (f"acf-bridge needs numba, which has no wheels for 32-bit ARM ({machine}, {bits}-bit Python): install a "
                f"64-bit OS on the board (Raspberry Pi OS 64-bit or Ubuntu arm64 on a Pi 3/4/5 or Zero 2 W; Jetson "
                f"is 64-bit already) and install again")
    return (f"acf-bridge needs numba, which has no wheels for {machine} with {bits}-bit Python: use an x86-64 or a "
            f"64-bit ARM (aarch64) machine with a 64-bit Python")


if __name__ == "__main__":
    reason = unsupported_reason(platform.machine(), 64 if sys.maxsize > 2**32 else 32)
    if reason and os.environ.get("ACF_BRIDGE_SKIP_PLATFORM_CHECK") != "1":
        sys.exit(f"error: {reason} (ACF_BRIDGE_SKIP_PLATFORM_CHECK=1 tries anyway)")
    setup()
