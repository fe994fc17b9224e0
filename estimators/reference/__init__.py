"""Plain numpy reference implementations of the estimators' steps: slow, readable, one screen per step, and
tested sample by sample against the compiled kernels (tests/estimators/test_*_reference.py)."""
