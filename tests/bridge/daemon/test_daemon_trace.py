"""The daemon's slow-output line (DEBUG) as the latency benchmark reads it: ``bench_daemon_latency.py --trace`` joins
each output's wake, read and send times from that line with the frame's write and the datagram's receipt, so a
change of the line's wording must not leave the benchmark splitting nothing (issue 12 item 6's tail analysis)."""
from __future__ import annotations

import importlib
import logging
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from bridge.daemon import main as daemon_main

BENCHMARKS = Path(__file__).resolve().parents[3] / "benchmarks"


def _bench():
    if str(BENCHMARKS) not in sys.path:
        sys.path.insert(0, str(BENCHMARKS))
    return importlib.import_module("bench_daemon_latency")


@pytest.mark.parametrize("parked", [True, False])
def test_the_benchmark_reads_the_wake_read_and_send_times_of_a_slow_output(parked, caplog, monkeypatch):
    bench = _bench()
    t0 = 1000.0
    wake_s, read_s = t0 + 5.0031, t0 + 5.0032
    daemon = SimpleNamespace(t0=t0, _wake_s=wake_s, _wake_deadline_s=wake_s - 0.0012, _woke_parked=parked,
                             _wake_samples=8, session=SimpleNamespace(read_s=read_s, read_bytes=552))
    monkeypatch.setattr(daemon_main.time, "monotonic", lambda: t0 + 5.0036)
    with caplog.at_level(logging.DEBUG, logger="bridge.daemon"):
        # stamped 3 ms before the send: slower than SLOW_OUTPUT_S, so logged
        daemon_main.Daemon._trace_output(daemon, 5.0006, 1005.0, 8)
    (match,) = list(bench._TRACE_LINE.finditer(caplog.text))
    t_device, late_ms, kind, wake, read, sent = match.groups()
    assert (float(t_device), kind == "a parked wake") == (1005.0, parked)
    assert float(late_ms) == pytest.approx(1.2, abs=0.01)
    assert np.allclose([float(wake), float(read), float(sent)], [wake_s, read_s, t0 + 5.0036], atol=1e-6)
    # the benchmark's split of that output: written 0.5 ms before the wake, received 0.1 ms after the send
    parts = bench._decompose(caplog.text, np.array([wake_s - 5e-4]), [t0 + 5.0037], 1, 0)
    assert parts["wait_ms"]["p50"] == pytest.approx(0.5, abs=1e-3)
    assert parts["work_ms"]["p50"] == pytest.approx(0.5, abs=1e-3)
    assert parts["delivery_ms"]["p50"] == pytest.approx(0.1, abs=1e-3)


def _slow_line(caplog, monkeypatch, t0: float, wake_s: float, sent_s: float, parked: bool) -> None:
    """The daemon's slow-output line for an output woken at ``wake_s`` and sent at ``sent_s`` (monotonic)."""
    daemon = SimpleNamespace(t0=t0, _wake_s=wake_s, _wake_deadline_s=wake_s, _woke_parked=parked, _wake_samples=1,
                             session=SimpleNamespace(read_s=wake_s + 1e-5, read_bytes=69))
    monkeypatch.setattr(daemon_main.time, "monotonic", lambda: sent_s)
    with caplog.at_level(logging.DEBUG, logger="bridge.daemon"):
        daemon_main.Daemon._trace_output(daemon, wake_s - t0 - 0.01, 1000.0, None)  # (stamped 10 ms before: logged)


def test_the_benchmark_names_an_output_held_for_the_next_frame_apart_from_a_late_wake(caplog, monkeypatch):
    """Frames written every 2.5 ms (400 Hz), every second one sent. The first output's wake came 0.2 ms after the
    next frame's write (the parser held its frame for the look-ahead that frame's bytes decide); the second's came
    2.2 ms after its own write but before the next frame's (a late readiness wake). Both take over 2 ms."""
    bench = _bench()
    t0, w0 = 1000.0, 1005.0
    writes = w0 + 2.5e-3 * np.arange(4)
    _slow_line(caplog, monkeypatch, t0, writes[1] + 2e-4, writes[1] + 5e-4, parked=False)
    _slow_line(caplog, monkeypatch, t0, writes[2] + 2.2e-3, writes[2] + 2.5e-3, parked=False)
    parts = bench._decompose(caplog.text, writes, [writes[1] + 6e-4, writes[2] + 2.6e-3], 2, 0)
    assert parts["over_2ms"] == 2
    causes = parts["causes"]
    assert causes["held for the next frame (the XBus parser's look-ahead)"] == 1
    assert causes["late readiness wake (> 1 ms after the write)"] == 1
    assert sum(causes.values()) == 2


@pytest.mark.realtime  # (a real pty paced by the emulator's clock: with the real-time tests, not beside a worker)
def test_the_parked_relay_floor_sends_once_per_output_for_the_frame_the_daemon_sends(tmp_path):
    """The design's floor (a relay woken once per output): one datagram per 8 frames at 400 Hz / 50 Hz, for
    frames 0, 8, 16, ... as the daemon's decimation picks them: joined to those frames' writes, the datagrams
    come within a sample period (2.5 ms) of them (with the relay made to send for frames 7, 15, ... or 1, 9, ...
    instead, the median came out 19.8 ms: checked by hand)."""
    bench = _bench()
    parked = bench.run_relay(2.0, 400.0, tmp_path, parked_every=8)
    assert parked["received"] == parked["expected"] == len(range(0, parked["written"], 8))
    lat, first = parked["latency"]
    assert first == 0
    assert np.median(lat) < 2.5


def test_the_benchmark_s_in_process_stages_run_the_daemon_s_kernels_as_it_calls_them():
    """The per-stage figures the benchmark prints beside its totals call the daemon's kernels directly
    (``fastread``, ``fastpath.plan`` with the sample clock, the estimator's batch, the pair packer): a change of
    their signatures must fail here, not in the benchmark's next run. Small runs; every figure positive."""
    from daemon_support import ESTIMATOR

    bench = _bench()
    compiled = bench.compiled_stage_costs_us(400.0, 50.0, ESTIMATOR, n=160)
    assert set(compiled) == {"fastread", "plan", "estimator", "pair_pack_us"} and min(compiled.values()) > 0
    stages = bench.stage_costs_us(400.0, 50.0, ESTIMATOR, n=160)
    assert set(stages) == {"read", "parse", "build", "estimator", "pack", "send"} and min(stages.values()) > 0
