"""acf-plus against VQF (defaults, the same run) on every BROAD trial in ../shared/data/broad: issue 10's
acceptance, measured. Skipped without ../shared or without the ``vqf`` package (pip install 'acf-bridge[bench]')."""
from __future__ import annotations

import functools

import numpy as np
import pytest

pytestmark = pytest.mark.shared


@functools.lru_cache(maxsize=1)
def _scores(data_dir: str):
    from sitl.evaluation import broad

    rows = {}
    for path in broad.list_trials(data_dir):
        rows[broad.trial_name(path)] = {est: broad.run_trial(broad.TrialTask(str(path), est))
                                        for est in ("acf-plus", "vqf")}
    mean = {est: {k: float(np.mean([r[est][k] for r in rows.values()])) for k in broad.METRICS}
            for est in ("acf-plus", "vqf")}
    return rows, mean


def _report(rows, mean):
    return "\n".join(f"{n}: acf-plus {r['acf-plus']['total_rmse_deg']:.2f}° vqf {r['vqf']['total_rmse_deg']:.2f}°"
                     for n, r in rows.items()) + f"\nmeans {mean}"


def test_acf_plus_total_below_vqf_and_no_trial_1_5_deg_worse(shared_dir):
    pytest.importorskip("vqf")
    rows, mean = _scores(str(shared_dir / "data" / "broad"))
    assert mean["acf-plus"]["total_rmse_deg"] < mean["vqf"]["total_rmse_deg"], _report(rows, mean)
    for r in rows.values():
        assert r["acf-plus"]["total_rmse_deg"] <= r["vqf"]["total_rmse_deg"] + 1.5, _report(rows, mean)


def test_acf_plus_inclination_below_vqf(shared_dir):
    """Measured 2026-12-16 with the tilt lead (step 3a): mean inclination 0.675° against VQF's 0.699° (−0.024°,
    most of it on the fast trials 21 and 30); the bound keeps half that margin."""
    pytest.importorskip("vqf")
    rows, mean = _scores(str(shared_dir / "data" / "broad"))
    assert mean["acf-plus"]["inclination_rmse_deg"] < mean["vqf"]["inclination_rmse_deg"] - 0.012, _report(rows, mean)
