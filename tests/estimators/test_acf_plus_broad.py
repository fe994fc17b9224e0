"""acf-plus against VQF (defaults, the same run) on every BROAD trial in ../shared/data/broad: issue 10's
acceptance, measured. Skipped without ../shared or without the ``vqf`` package (pip install 'acf-bridge[bench]')."""
from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.shared


def test_acf_plus_beats_vqf_on_broad(shared_dir):
    pytest.importorskip("vqf")
    from sitl.evaluation import broad

    paths = broad.list_trials(shared_dir / "data" / "broad")
    rows = {}
    for path in paths:
        rows[broad.trial_name(path)] = {est: broad.run_trial(broad.TrialTask(str(path), est))
                                        for est in ("acf-plus", "vqf")}
    mean = {est: {k: np.mean([r[est][k] for r in rows.values()]) for k in broad.METRICS}
            for est in ("acf-plus", "vqf")}
    report = "\n".join(f"{n}: acf-plus {r['acf-plus']['total_rmse_deg']:.2f}° vqf {r['vqf']['total_rmse_deg']:.2f}°"
                       for n, r in rows.items()) + f"\nmeans {mean}"
    assert mean["acf-plus"]["total_rmse_deg"] < mean["vqf"]["total_rmse_deg"], report
    assert mean["acf-plus"]["inclination_rmse_deg"] <= mean["vqf"]["inclination_rmse_deg"] + 0.01, report
    for name, r in rows.items():
        assert r["acf-plus"]["total_rmse_deg"] <= r["vqf"]["total_rmse_deg"] + 1.5, report
