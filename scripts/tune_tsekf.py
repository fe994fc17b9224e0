"""Choose tsekf's magnetometer parameters by cross-validation over the BROAD trials, and print in-sample and
held-out figures beside VQF's (defaults) from the same run.

The same splits as ``scripts/tune_acf_plus.py`` (its docstring): two folds by group (A: rotation, tapping,
attached magnet; B: translation, combined, vibration, stationary magnet), each trial scored with the point
chosen on the other fold, and leave one motion group out. The grid is the heading update's noise and the
field test's (module docstring of ``estimators/tsekf.py``): how fast the field corrects the heading, how much
a disturbed field still counts, how long a field must pass after a rejection, and the norm's noise model.

Usage (the small grid, 24 points: a few minutes here on 2 shared cores, plus numba's first compile)::

    .venv/bin/python scripts/tune_tsekf.py [--data ../shared/data/broad] [--grid small] [--json out.json]
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from tune_acf_plus import cross_validate  # noqa: E402

GRIDS = {
    "small": {
        "heading_noise_rad": [0.3, 0.5, 1.0],
        "mag_weight_power": [2.0, 50.0],          # 50: practically a hard cut
        "mag_min_ok_s": [0.5, 2.0],
        "mag_norm_sd": [0.027, 0.04],
    },
}


def _defaults(points):
    """The grid point equal to tsekf's defaults on the grid's parameters, if the grid holds it."""
    from estimators.tsekf import TSEKF

    d = TSEKF.Params()
    return {k: getattr(d, k) for k in points[0]}


if __name__ == "__main__":
    raise SystemExit(cross_validate("tsekf", GRIDS, _defaults, __doc__))
