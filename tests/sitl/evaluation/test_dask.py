"""`--scheduler`: the same tasks on a Dask distributed cluster give the same numbers as the local path."""
from __future__ import annotations

import shutil

import pytest

from sitl.evaluation import broad, peers
from sitl.evaluation.runner import run_tasks
from sitl.loaders import DEFAULT_RECORDING

distributed = pytest.importorskip("distributed", reason="Dask distributed absent: pip install 'acf-bridge[dask]'")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as c:
        yield c


def _square(x: int) -> int:
    return x * x


def test_runner_keeps_task_order_on_dask(cluster):
    assert run_tasks(_square, list(range(20)), scheduler=cluster.scheduler_address) == [x * x for x in range(20)]


def test_broad_on_dask_equals_local(cluster, tmp_path):
    shutil.copy(DEFAULT_RECORDING, tmp_path / DEFAULT_RECORDING.name)
    names = ["acf"] + (["vqf"] if peers.available("vqf") else [])
    grid = {"acf": {}} if not peers.available("vqf") else {"vqf": {"tau_acc_s": [1.0, 3.0]}}
    local = broad.evaluate(tmp_path, names, grid=grid, jobs=1)
    remote = broad.evaluate(tmp_path, names, grid=grid, scheduler=cluster.scheduler_address)
    assert remote["trials"] == local["trials"]
    assert remote["groups"] == local["groups"]
    assert remote["params"] == local["params"]


def test_unreachable_scheduler_says_how_to_fix(monkeypatch):
    from sitl.evaluation import runner

    monkeypatch.setattr(runner, "CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(RuntimeError, match="dask scheduler"):
        run_tasks(_square, [1, 2], scheduler="tcp://127.0.0.1:9")


def test_thesis_on_dask_equals_local(cluster):
    from sitl.evaluation import thesis

    rows = ["sine-y-1hz", "steps-y"]
    local = thesis.evaluate(["acf"], rows=rows, jobs=1)
    remote = thesis.evaluate(["acf"], rows=rows, scheduler=cluster.scheduler_address)
    assert remote["rows"] == local["rows"]
