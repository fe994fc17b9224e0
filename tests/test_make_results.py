"""scripts/make_results.py: the README's BROAD line says when BROAD ran (issue 13: figures that are true)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "make_results.py"


def _script():
    spec = importlib.util.spec_from_file_location("make_results", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_broad_line_keeps_broads_time_when_only_the_thesis_is_rerun():
    mr = _script()
    broad = "docs/results/broad.json"
    records = {broad: ["acf-bridge evaluate broad ...", 529.0, "a209406", broad, "2026-12-16 21:24 UTC"],
               "docs/results/thesis.json": ["acf-bridge evaluate thesis ...", 38.0, "2666be0",
                                            "docs/results/thesis.json", "2026-12-17 00:25 UTC"]}
    # this run (--only thesis) started at 00:25; BROAD ran at 21:24
    assert mr.measured_at(records, broad, "2026-12-17 00:25 UTC") == "2026-12-16 21:24 UTC"
    # a record from before start times were kept: the last full run's start, as before
    records[broad] = records[broad][:4]
    assert mr.measured_at(records, broad, "2026-12-16 21:24 UTC") == "2026-12-16 21:24 UTC"
    line = mr.readme_summary(
        {"groups": {"all_trials": {"acf": {"total_rmse_deg": 6.18}}}}, None,
        {"estimators": [], "rows": {}}, {"estimators": [], "rows": {}}, "2026-12-16 21:24 UTC", 12)[0]
    assert "measured 2026-12-16 21:24 UTC" in line
