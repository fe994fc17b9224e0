"""The daemon's compiled per-read path against its Python path: ``fastpath.plan`` against ``Daemon._sample_dt``,
``Telemetry.due`` and the sample clock's rules (clock_reference.py) sample by sample, and a daemon reading a stream through the block path against one reading the
same bytes sample by sample (the same messages with the same estimates, the same counts)."""
from __future__ import annotations

import argparse
import math
import os
import random
from types import SimpleNamespace

import numpy as np
import pytest

from bridge.daemon import config, fastpath
from bridge.daemon.clock import SampleClock
from bridge.daemon.main import Daemon
from bridge.daemon.telemetry import Decimator, Telemetry
from bridge.xsens import mtdata2
from clock_reference import ReferenceSampleClock
from daemon_support import ESTIMATOR


def _times(rng: random.Random, n: int) -> np.ndarray:
    """Device times at about 400 Hz with what a stream can hold: gaps, a second's outage, steps back, NaN."""
    t, out = 10.0, []
    for _ in range(n):
        r = rng.random()
        t += 0.0025 if r < 0.85 else (0.0075 if r < 0.9 else (1.5 if r < 0.92 else (-0.3 if r < 0.94 else 0.0)))
        out.append(math.nan if rng.random() < 0.02 else t)
    return np.array(out)


@pytest.mark.parametrize("seed", range(4))
def test_plan_gives_the_python_rules_intervals_and_outputs(seed):
    rng = random.Random(seed)
    t = _times(rng, 500)
    att_rate, odom_rate, odom_on = rng.choice((50.0, 30.0, 400.0)), rng.choice((50.0, 7.0)), seed % 2 == 0
    ref = SimpleNamespace(prev_t_s=None if seed < 2 else 9.99, dt_nominal_s=0.0025, attitude=Decimator(att_rate),
                          odometry_stream=Decimator(odom_rate), odometry_on=odom_on)
    plan = fastpath.Plan(len(t))
    # the clock: a history of reads first (the same for both), then this read's point, then the stamps
    sample_clock, ref_clock = SampleClock(), ReferenceSampleClock()
    for k in range(50):
        for c in (sample_clock, ref_clock):
            c.observe(5.0 + 0.02 * k, 1.0 + 0.02 * k + rng.uniform(2e-4, 2e-3) * (k % 3 == 0))
    read_s = 1.0 + 0.02 * 50 + 1e-3
    newest = float(t[np.isfinite(t)][-1]) if seed != 3 else math.nan  # (NaN: observed by the caller)
    m, prev, nominal, att_phase, odom_phase = plan.run(t, len(t), math.nan if ref.prev_t_s is None else ref.prev_t_s,
                                                        ref.dt_nominal_s, 1.0, att_rate, 1.0, odom_rate, odom_on,
                                                        sample_clock, newest, read_s)
    ref_clock.observe(newest, read_s)
    want_dts, want_sent, want_stamps = [], [], []
    for i, ti in enumerate(t):
        dt = Daemon._sample_dt(ref, float(ti))
        want_dts.append(dt)
        monitor, odom = Telemetry.due(ref, dt if ti == ti else ref.dt_nominal_s)
        if monitor or odom:
            want_sent.append((i, (fastpath.SENT_MONITOR if monitor else 0) | (fastpath.SENT_ODOMETRY if odom else 0)))
            want_stamps.append(ref_clock.stamp(float(ti), read_s))
    assert plan.dts.tolist() == want_dts  # bit for bit
    assert [tuple(x) for x in plan.sent[:m].tolist()] == want_sent
    assert plan.stamps[:m].tolist() == want_stamps and sample_clock.rate == ref_clock.rate
    assert (nominal, att_phase, odom_phase) == (ref.dt_nominal_s, ref.attitude.phase, ref.odometry_stream.phase)
    assert prev == ref.prev_t_s or (math.isnan(prev) and math.isnan(ref.prev_t_s))


def _stream(n: int, rate_hz: float, seed: int) -> bytes:
    """The frames of a moving MTi as the daemon configures it, with a lost sample now and then."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        if i % 97 == 50:
            continue  # lost: a gap the Python path reports
        a = 0.01 * i
        packets = [(mtdata2.PACKET_COUNTER, i % 65536), (mtdata2.SAMPLE_TIME_FINE, 123456 + i * round(1e4 / rate_hz)),
                   (mtdata2.STATUS_WORD, 3),
                   (mtdata2.ACCELERATION, (0.3 * math.sin(a), 0.2, 9.81 + rng.gauss(0, 0.05))),
                   (mtdata2.RATE_OF_TURN, (0.4 * math.cos(a), rng.gauss(0, 0.01), 0.1)),
                   (mtdata2.MAGNETIC_FIELD, (0.4, 0.05 * math.sin(a), 0.9))]
        out.append(mtdata2.encode_frame(packets))
    return b"".join(out)


def _daemon(tmp_path, name: str, fast: bool, rate_hz: float) -> Daemon:
    p = argparse.ArgumentParser()
    config.add_arguments(p)
    d = Daemon(config.load(p.parse_args(["--estimator", ESTIMATOR, "--device", str(tmp_path / "absent"),
                                         "--state-file", str(tmp_path / f"{name}.json"), "--sensor-rate",
                                         f"{rate_hz:g}", "--rate", "50", "--mavlink", "udpout:127.0.0.1:9"])))
    if not fast:
        d._block = None
    return d


def _run(d: Daemon, wire: bytes, cuts: list[int]) -> list:
    sent = []
    d.telemetry.send_values = lambda stamp, mon, odom, q, e, r, diag, mag: sent.append(
        (mon, odom, list(q), list(e), list(r), mag, diag()["initialised"]))  # (both paths send through it)
    r, w = os.pipe()
    os.set_blocking(r, False)
    d.session._ser, d.session._fd = object(), r
    try:
        i, k = 0, 0
        while i < len(wire):
            os.write(w, wire[i:i + cuts[k % len(cuts)]])
            i += cuts[k % len(cuts)]
            k += 1
            d._poll_device(0.0, True)
    finally:
        os.close(r)
        os.close(w)
        d.session._ser = d.session._fd = None
        d.links.close()
    return sent


@pytest.mark.parametrize("rate_hz", [400.0, 2000.0])
def test_the_block_path_sends_what_the_sample_by_sample_path_sends(tmp_path, rate_hz):
    wire = _stream(1200, rate_hz, seed=int(rate_hz))
    cuts = [7 * 69 + 3, 69, 1, 2000, 12 * 69 - 5, 138, 333]  # (a frame is 69 bytes: whole ones and cut ones)
    fast, slow = _daemon(tmp_path, "fast", True, rate_hz), _daemon(tmp_path, "slow", False, rate_hz)
    got, want = _run(fast, wire, cuts), _run(slow, wire, cuts)
    assert len(want) > 20 and got == want
    assert (fast.samples_received, fast.prev_t_s, fast.dt_nominal_s) == (slow.samples_received, slow.prev_t_s,
                                                                       slow.dt_nominal_s)
    assert fast.session.builder.gap_events == slow.session.builder.gap_events > 0
    assert fast.session.fast_samples > 0.8 * fast.samples_received  # the block path took most of them


def test_an_estimator_failure_in_the_block_path_skips_its_samples_and_is_counted(tmp_path):
    d = _daemon(tmp_path, "broken", True, 400.0)
    def broken(*args):
        raise FloatingPointError("kernel blew up")

    d.estimator._batch = broken  # the block path's call, and the sample-by-sample path's below
    d.estimator.update = broken
    sent = _run(d, _stream(100, 400.0, seed=5), [7 * 69, 69])
    assert sent == [] and d.session.fast_samples > 50  # nothing sent, nothing raised out of the loop
    assert d.estimator_errors == d.samples_received == d.session.builder.samples  # every sample counted
