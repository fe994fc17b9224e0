"""SampleTimeFine unwrapping: the driver's streaming form (``TickUnwrapper``, inside ``SampleBuilder``) gives
the times the loader's batch form (``unwrap_ticks``) gives, on real recordings and on wraps, restarts and
garbage made here; both against the time a clean clock must read."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bridge.xsens import codec, mtdata2, stream
from bridge.xsens.messages import MTDATA2
from bridge.xsens.samples import SampleBuilder

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "xsens"
RECORDINGS = sorted(p.parent.name for p in FIXTURES.glob("*/output.bin"))


def _streaming(ticks, period_ticks: int) -> np.ndarray:
    unwrapper = stream.TickUnwrapper()
    t_s = np.array([unwrapper.seconds(int(t), period_ticks) for t in ticks])
    return t_s - t_s[0]


def _messages(folder: str) -> list[dict]:
    raw = (FIXTURES / folder / "output.bin").read_bytes()
    return [mtdata2.decode(f.data) for f in codec.parse_stream(raw) if f.mid == MTDATA2]


def test_there_are_recordings_to_compare_on():
    assert len(RECORDINGS) >= 3, f"expected the Xsens fixtures in {FIXTURES}"


@pytest.mark.parametrize("folder", RECORDINGS)
def test_streaming_form_matches_the_batch_form_on_a_recording(folder):
    ticks = [m["SampleTimeFine"] for m in _messages(folder) if "SampleTimeFine" in m]
    assert len(ticks) > 50, f"recording {folder}: too few SampleTimeFine values to compare"
    np.testing.assert_allclose(_streaming(ticks, 100), stream.unwrap_ticks(ticks, 100), rtol=0, atol=1e-9)


@pytest.mark.parametrize("folder", RECORDINGS)
def test_the_drivers_sample_times_are_the_loaders(folder):
    """SampleBuilder (the daemon) and unwrap_ticks (sitl.loaders.xsens) time the same samples alike."""
    messages = _messages(folder)
    if not any(stream.inertial(m) for m in messages):
        pytest.skip(f"recording {folder} carries no inertial packets (orientation, pressure, GNSS only)")
    builder = SampleBuilder(rate_hz=100)
    built = [(s.t_s, m["SampleTimeFine"]) for m in messages if (s := builder.build(m)) is not None]
    assert len(built) > 50, f"recording {folder}: too few samples to compare"
    t_s, ticks = np.array(built).T
    np.testing.assert_allclose(t_s - t_s[0], stream.unwrap_ticks(ticks.astype(np.int64)), rtol=0, atol=1e-9)


def test_a_clock_through_its_u32_wrap_reads_on_without_a_jump():
    period = 25  # 400 Hz
    start = stream.STF_MODULUS - 40 * period + 7
    ticks = (start + period * np.arange(200, dtype=np.int64)) % stream.STF_MODULUS
    assert (np.diff(ticks) < 0).any()  # the wrap is in there
    truth = period * np.arange(200) / stream.TICKS_PER_S
    np.testing.assert_allclose(stream.unwrap_ticks(ticks), truth, rtol=0, atol=1e-9)
    np.testing.assert_allclose(_streaming(ticks, period), truth, rtol=0, atol=1e-9)


def test_a_restart_is_bridged_by_one_period_in_both_forms():
    period = 10
    ticks = np.concatenate((5000 + period * np.arange(50), 3 + period * np.arange(50)))  # the clock starts again
    truth = period * np.arange(100) / stream.TICKS_PER_S
    np.testing.assert_allclose(stream.unwrap_ticks(ticks), truth, rtol=0, atol=1e-9)  # the median step
    np.testing.assert_allclose(_streaming(ticks, period), truth, rtol=0, atol=1e-9)
    unwrapper = stream.TickUnwrapper()
    for t in ticks:
        unwrapper.seconds(int(t), period)
    assert unwrapper.restarts == 1


def test_garbage_wraps_and_restarts_agree_between_the_forms():
    rng = np.random.default_rng(13)
    for trial in range(20):
        n = 300
        period = int(rng.integers(1, 200))
        ticks = (int(rng.integers(0, stream.STF_MODULUS)) + period * np.arange(n, dtype=np.int64))
        garbage = rng.random(n) < 0.05  # values out of nowhere: forward jumps, steps back
        ticks[garbage] = rng.integers(0, stream.STF_MODULUS, int(garbage.sum()))
        for k in rng.integers(1, n, 2):  # restarts: the clock starts again near zero
            ticks[k:] = rng.integers(0, 1000) + period * np.arange(n - k)
        ticks %= stream.STF_MODULUS
        np.testing.assert_allclose(_streaming(ticks, period), stream.unwrap_ticks(ticks, period), rtol=0,
                                   atol=1e-6, err_msg=f"trial {trial}")


def test_after_a_wakeup_time_continues_one_period_after_the_last_sample():
    unwrapper = stream.TickUnwrapper()
    last = [unwrapper.seconds(90_000 + 25 * k, 25) for k in range(10)][-1]
    unwrapper.bridge_next()
    assert unwrapper.seconds(12, 25) == pytest.approx(last + 25 / stream.TICKS_PER_S, abs=1e-12)
    assert unwrapper.seconds(37, 25) == pytest.approx(last + 50 / stream.TICKS_PER_S, abs=1e-12)
