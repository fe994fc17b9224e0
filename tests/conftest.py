"""Shared test fixtures: where the repository's own fixtures and ../shared live."""
from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "tests" / "fixtures"
SHARED = ROOT.parent / "shared"


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    return FIXTURES


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """../shared beside the clone; tests that need it skip with a reason when it is absent."""
    if not (SHARED / "data").is_dir():
        pytest.skip(f"{SHARED} is absent: this test needs the shared data beside the clone")
    return SHARED


# Tests that pace real processes against the wall clock: a daemon or an emulator on a pty, the harness, the
# closed-loop flights. `python3 dev.py test` runs them on their own, one at a time, after the others have run on
# every core (pytest-xdist): their timing bounds hold for an otherwise idle machine, not beside a CPU-bound test.
REALTIME = ("tests/bridge/daemon/", "tests/sitl/harness/", "tests/sitl/emulator/", "tests/test_readonly_install.py",
            "tests/bridge/xsens/test_xsens_cli.py", "tests/bridge/xsens/test_xsens_session.py",
            "tests/sitl/test_autopilot_sim.py")
# ... except the files there that only compute (no process paced against the clock: configuration, packing,
# signing, unit files, the read-only install's compile and first sample, the harness's offline comparison):
# they run in the first phase, on every core.
COMPUTING = ("tests/bridge/daemon/test_config.py", "tests/bridge/daemon/test_clocks_and_signing.py",
             "tests/bridge/daemon/test_messages.py", "tests/bridge/daemon/test_service_units.py",
             "tests/bridge/daemon/test_lean.py", "tests/bridge/daemon/test_daemon_fastpath.py",
             "tests/bridge/daemon/test_daemon_trace.py", "tests/test_readonly_install.py",
             "tests/sitl/harness/test_harness_compare.py", "tests/sitl/harness/test_vehicle.py",
             "tests/sitl/harness/test_controller.py", "tests/sitl/harness/test_report.py")


@pytest.hookimpl(tryfirst=True)  # before `-m` selects by marker
def pytest_collection_modifyitems(config, items):
    for item in items:
        where = item.path.resolve().relative_to(ROOT).as_posix()
        if where.startswith(REALTIME) and not where.startswith(COMPUTING):
            item.add_marker(pytest.mark.realtime)
    if (SHARED / "data").is_dir():
        return
    skip = pytest.mark.skip(reason=f"{SHARED} is absent: this test needs the shared data")
    for item in items:
        if "shared" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session", autouse=True)
def _warm_estimator_kernels():
    """Compile (or load from the cache) the default estimator's kernels once, before any test starts a daemon:
    after a change in estimators/ the first daemon would otherwise compile them itself, which takes minutes
    on a busy 2-core machine, longer than a daemon test waits for its first sample (issue 12's warm-up)."""
    import estimators
    from bridge.daemon.warmup import compile_estimator

    compile_estimator(estimators.make(estimators.DEFAULT), batch=True)
