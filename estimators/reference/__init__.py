"""Plain numpy reference implementations of the estimators, one screen per step, written from the thesis's math.

Each module here restates one estimator's step with rotation matrices and plain numpy, in the order the thesis
(../shared/docs/system.md) and the estimator's module docstring give it, with no speed trick: no Taylor series,
no cached coefficients, no flat state array, no fastmath. The compiled kernels in ``estimators`` are held to these
sample by sample (tests/estimators/test_reference.py, 1e-12 on BROAD excerpts and on degenerate input), so a
speed trick in a kernel that changes a result fails that test.

Each module exposes ``run(params, gyr_rad_s, acc_m_s2, mag, dt_s) -> Series`` (FRD body frame, the same inputs
as ``Estimator.batch``) and its per-sample ``step``. ``_so3`` holds the few rotation helpers they share.
"""
