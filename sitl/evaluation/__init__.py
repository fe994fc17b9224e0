"""Evaluation of the estimators (issue 6): the BROAD benchmark, the thesis's chapter-6 experiments, the
complementary-filter design and the identification of sensor models.

Modules: ``broad`` (BROAD metrics per trial and group, the TAGP grid search), ``thesis`` (the chapter-6 rows),
``peers`` (VQF, Fusion, Madgwick and Mahony behind the project's batch interface), ``runner`` (local processes
or a Dask cluster), ``identify`` (frequency responses and chapter-3 fits), ``report`` (PNG and Markdown), and the
command-line modules ``cli``, ``design_cli`` and ``identify_cli``.
"""
