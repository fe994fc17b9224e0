"""Run independent evaluation tasks: in this process, on the local cores, or on a Dask cluster.

Every task is a top-level function applied to a small picklable argument, so the three paths run the same
code on the same inputs and give the same numbers; only where it runs differs. The results come back in
the order of the tasks.
"""
from __future__ import annotations

import logging
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Callable, Sequence

from sitl.evaluation.progress import Progress

log = logging.getLogger(__name__)

#: How long to wait for a Dask scheduler before giving up, s.
CONNECT_TIMEOUT_S = 10.0


def default_jobs() -> int:
    """The cores this process may use."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not Linux
        return max(os.cpu_count() or 1, 1)


def run_tasks(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    *,
    jobs: int | None = None,
    scheduler: str | None = None,
    label: str = "tasks",
) -> list[Any]:
    """``[fn(t) for t in tasks]``, in parallel: on the Dask scheduler at ``scheduler`` (``tcp://host:port``)
    when given, else on ``jobs`` local processes (default: every core; 1 runs in this process)."""
    tasks = list(tasks)
    if scheduler:
        return _run_dask(fn, tasks, scheduler, label)
    jobs = default_jobs() if jobs is None else int(jobs)
    if jobs < 1:
        raise ValueError(f"jobs={jobs}: give at least 1 (1 runs in this process)")
    if jobs == 1 or len(tasks) <= 1:
        results = []
        with Progress(len(tasks), label) as bar:
            for task in tasks:
                results.append(fn(task))
                bar.advance()
        return results
    results: list[Any] = [None] * len(tasks)
    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks))) as pool, Progress(len(tasks), label) as bar:
        futures = {pool.submit(fn, task): i for i, task in enumerate(tasks)}
        for future in as_completed(futures):
            results[futures[future]] = future.result()
            bar.advance()
    return results


def _run_dask(fn: Callable[[Any], Any], tasks: list[Any], address: str, label: str) -> list[Any]:
    try:
        from distributed import Client, as_completed as dask_as_completed
    except ImportError as exc:  # the optional extra
        raise RuntimeError(
            "--scheduler needs Dask distributed: pip install 'acf-bridge[dask]'"
        ) from exc
    log.info("running %d %s on the Dask scheduler at %s", len(tasks), label, address)
    try:
        client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
    except (OSError, ValueError, TypeError) as exc:  # no scheduler there, or not an address at all
        raise RuntimeError(
            f"--scheduler {address}: cannot connect ({exc}) — start one with 'dask scheduler' and "
            "'dask worker ADDRESS' and give its tcp://HOST:PORT, or drop --scheduler to run on the local cores"
        ) from exc
    try:
        futures = client.map(fn, tasks, pure=False)
        index = {future.key: i for i, future in enumerate(futures)}
        results: list[Any] = [None] * len(tasks)
        with Progress(len(tasks), label) as bar:
            for future in dask_as_completed(futures):
                results[index[future.key]] = future.result()
                bar.advance()
        return results
    finally:
        client.close()
