"""The daemon's memory: LLVM's pages are given back once the kernels are loaded (bridge/daemon/lean.py)."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]

# In a fresh process: load the acf kernel as the daemon does, run it, release LLVM's pages, run a fresh
# estimator on the same samples; libllvmlite's resident and private-clean kB at each step.
_CHILD = textwrap.dedent("""
    import json, numpy as np
    import estimators
    from bridge.daemon.lean import release_compiler_pages
    from bridge.daemon.warmup import compile_estimator
    def llvm_kb():
        rss = clean = 0
        mine = False
        for line in open("/proc/self/smaps"):
            f = line.split()
            if not f[0].endswith(":"):
                mine = len(f) > 5 and "libllvmlite" in f[5]
            elif mine and f[0] == "Rss:":
                rss += int(f[1])
            elif mine and f[0] == "Private_Clean:":
                clean += int(f[1])
        return rss, clean
    rng = np.random.default_rng(12)
    gyr, acc = rng.normal(0, 0.3, (200, 3)), rng.normal(0, 0.5, (200, 3)) + [0.0, 0.0, -9.81]
    def run():
        est = estimators.make("acf")
        return [est.update(g, a, np.full(3, np.nan), 0.0025).quat_wxyz.tolist() for g, a in zip(gyr, acc)]
    compile_estimator(estimators.make("acf"))
    before = run()
    loaded = llvm_kb()
    advised = release_compiler_pages()
    released = llvm_kb()
    after = run()
    print(json.dumps({"loaded": loaded, "advised": advised, "released": released, "after": llvm_kb(),
                      "same": before == after}))
""")


@pytest.mark.skipif(not Path("/proc/self/smaps").exists(), reason="needs Linux's /proc")
def test_llvm_pages_are_released_and_the_kernel_runs_on_unchanged():
    out = subprocess.run([sys.executable, "-c", _CHILD], cwd=ROOT, capture_output=True, text=True, timeout=300,
                         check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["same"], "the kernel's output changed after LLVM's pages were released"
    if got["advised"] == 0:
        pytest.skip("this kernel refuses madvise(MADV_PAGEOUT) (Linux < 5.4 or a sandbox): nothing to release")
    (rss0, clean0), (rss1, clean1), (rss2, _) = got["loaded"], got["released"], got["after"]
    # The unmodified pages this process alone maps are given back (~70 MB when it is the only user of LLVM, as
    # the daemon is; under pytest the runner maps LLVM too and those shared pages stay); running the kernel
    # does not bring them back.
    assert clean1 <= 0.1 * clean0 + 1024, got
    assert rss2 - rss1 < 10 * 1024, got
