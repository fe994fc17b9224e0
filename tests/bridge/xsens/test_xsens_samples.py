"""ImuSample building: body frame, time with wrap, packet-counter gaps reported, clipping, legacy time."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from bridge.xsens import codec, legacy, mtdata2
from bridge.xsens.samples import SampleBuilder
from estimators.rotations import IDENTITY, euler_to_quat, sensor_to_body

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "xsens"
ACC, GYR, MAG = mtdata2.data_id("Acceleration"), mtdata2.data_id("RateOfTurn"), mtdata2.data_id("MagneticField")
PC, STF, SW = 0x1020, 0x1060, 0xE020


def _frames(folder: str):
    return codec.FrameParser().feed((FIXTURES / folder / "output.bin").read_bytes())


def _build_all(builder, frames):
    out = []
    for f in frames:
        s = builder.build(mtdata2.decode(f.data))
        if s is not None:
            out.append(s)
    return out


def _msg(counter, ticks, acc=(0.0, 0.0, 9.81), gyr=(0.1, -0.2, 0.3), mag=None, status=0):
    pk = [(PC, counter), (STF, ticks), (SW, status), (ACC, acc), (GYR, gyr)]
    if mag is not None:
        pk.append((MAG, mag))
    return mtdata2.decode(mtdata2.encode_packets(pk))


def test_recording_gives_continuous_samples_in_the_z_up_body_frame():
    frames = _frames("1")
    builder = SampleBuilder(rate_hz=100)
    samples = _build_all(builder, frames)
    assert len(samples) == 96  # 4 of the 100 messages carry only GNSS data
    assert builder.missing == 0 and all(s.gap == 0 for s in samples)
    dt = np.diff([s.t_s for s in samples])
    assert np.all((dt > 0.0099) & (dt < 0.0301))  # 10 ms, 20 ms across a GNSS-only message
    first = mtdata2.decode(frames[0].data)
    ax, ay, az = first["Acceleration"]
    # MOUNTING_Z_UP is 180° about x: (x, y, z)_sensor -> (x, -y, -z)_body
    np.testing.assert_allclose(samples[0].acc_m_s2, (ax, -ay, -az), rtol=0, atol=1e-12)
    assert samples[0].t_s == first["SampleTimeFine"] / 10_000
    assert np.all(np.isnan(samples[0].mag))


def test_dropped_messages_are_reported_as_a_gap_of_that_size():
    frames = _frames("1")
    kept = frames[:10] + frames[13:50] + frames[57:]  # 3 then 7 messages lost
    builder = SampleBuilder(rate_hz=100)
    samples = _build_all(builder, kept)
    gaps = [(s.packet_counter, s.gap) for s in samples if s.gap]
    first = mtdata2.decode(frames[13].data)["PacketCounter"]
    assert [g for _, g in gaps] == [3, 7]
    assert gaps[0][0] == first
    assert builder.missing == 10 and builder.gap_events == 2


def test_counter_wrap_is_no_gap_and_time_wraps_with_sample_time_fine():
    builder = SampleBuilder(q_body_from_sensor=IDENTITY, rate_hz=100)
    ticks0 = (1 << 32) - 200
    out = [builder.build(_msg((65534 + k) % 65536, (ticks0 + 100 * k) % (1 << 32))) for k in range(5)]
    assert [s.gap for s in out] == [0] * 5
    t = np.array([s.t_s for s in out])
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-9)
    assert t[0] == ticks0 / 10_000


def test_time_gap_without_counter_is_estimated_from_the_rate():
    builder = SampleBuilder(q_body_from_sensor=IDENTITY, rate_hz=100)
    mk = lambda ticks: mtdata2.decode(mtdata2.encode_packets([(STF, ticks), (ACC, (0, 0, 9.8)), (GYR, (0, 0, 0))]))  # noqa: E731
    a, b = builder.build(mk(1000)), builder.build(mk(1400))
    assert (a.gap, b.gap) == (0, 3) and b.packet_counter is None


def test_clipping_and_magnetometer_and_identity_mounting():
    builder = SampleBuilder(q_body_from_sensor=IDENTITY)
    s = builder.build(_msg(1, 100, mag=(0.5, 0.25, -1.0), status=1 << 12))  # gyr y clipped
    assert s.clipping and s.status_word == 1 << 12
    np.testing.assert_array_equal(s.mag, (0.5, 0.25, -1.0))
    np.testing.assert_allclose(s.gyr_rad_s, (0.1, -0.2, 0.3), rtol=1e-7)
    assert not builder.build(_msg(2, 200, status=0x7)).clipping  # self test / filter / fix bits only


def test_device_restart_keeps_time_increasing_and_is_not_a_gap():
    builder = SampleBuilder(q_body_from_sensor=IDENTITY, rate_hz=100)
    a = builder.build(_msg(500, 900_000))
    b = builder.build(_msg(0, 30))  # counter and clock restarted
    assert b.t_s > a.t_s and b.gap == 0
    assert builder.counter_resets == 1 and builder.time_resets == 1


def test_legacy_samples_take_time_from_the_sample_counter():
    fmt = legacy.LegacyFormat(legacy.IMU_OUTPUT_MODE, legacy.IMU_OUTPUT_SETTINGS)
    builder = SampleBuilder(q_body_from_sensor=IDENTITY, rate_hz=50)
    values = {"Acceleration": (0.0, 0.0, 9.81), "RateOfTurn": (0.0, 0.0, 1.0), "MagneticField": (1.0, 0.0, 0.0),
              "StatusByte": 1}
    out = []
    for c in (65534, 65535, 0, 2):
        out.append(builder.build(fmt.decode(fmt.encode({**values, "PacketCounter": c}))))
    assert [s.gap for s in out] == [0, 0, 0, 1]
    np.testing.assert_allclose([s.t_s for s in out], [0.0, 0.02, 0.04, 0.08])
    assert out[0].status_word == 1 and not out[0].clipping


def test_any_mounting_rotates_like_sensor_to_body():
    q = euler_to_quat(np.deg2rad([30.0, -50.0, 120.0]))
    builder = SampleBuilder(q_body_from_sensor=q)
    s = builder.build(_msg(1, 100, acc=(1.0, 2.0, 3.0), gyr=(-0.5, 0.25, 4.0), mag=(0.3, -0.6, 0.9)))
    for got, sensor in ((s.acc_m_s2, (1.0, 2.0, 3.0)), (s.gyr_rad_s, (-0.5, 0.25, 4.0)), (s.mag, (0.3, -0.6, 0.9))):
        np.testing.assert_allclose(got, sensor_to_body(np.float32(sensor).astype(float), q), rtol=0, atol=1e-12)


# --- continuity: corrupt frames are not losses ------------------------------------------------------------
def _stream(counters_ticks, rate_hz=100):
    """Messages (counter, ticks) through the XBus codec and the parser, as the session sees them."""
    wire = b"".join(mtdata2.encode_frame([(PC, c), (STF, t), (SW, 0), (ACC, (0.0, 0.0, 9.81)), (GYR, (0.0, 0.0, 0.0))])
                    for c, t in counters_ticks)
    return [mtdata2.decode(f.data) for f in codec.parse_stream(wire)]


def test_a_frame_with_a_wrong_counter_is_corrupt_not_17900_samples_lost():
    # the case: a frame passing the 8-bit checksum by chance says 11418 after 29337
    good = [(29330 + k, 1_000_000 + 100 * k) for k in range(8)]  # ..29337
    bad = [(11418, 1_000_000 + 100 * 8)]  # it was 29338
    after = [(29339 + k, 1_000_000 + 100 * (9 + k)) for k in range(10)]
    builder = SampleBuilder(q_body_from_sensor=IDENTITY, rate_hz=100)
    samples = [s for m in _stream(good + bad + after) if (s := builder.build(m)) is not None]
    assert builder.missing == 0 and builder.gap_events == 0  # 29337 -> 29339: one corrupt, nothing lost
    assert builder.corrupt_frames == 1 and builder.counter_resets == 0
    assert len(samples) == 18 and all(s.gap == 0 for s in samples)
    assert np.all(np.diff([s.t_s for s in samples]) > 0)


def test_a_forward_jump_the_elapsed_time_cannot_hold_is_corrupt_and_a_real_gap_is_a_gap():
    builder = SampleBuilder(q_body_from_sensor=IDENTITY, rate_hz=100)
    msgs = ([(100 + k, 5000 + 100 * k) for k in range(5)]  # 100..104
            + [(104 + 17_900, 5000 + 100 * 5)]  # +17,900 counts in 10 ms: corrupt
            + [(105 + k, 5000 + 100 * (5 + k)) for k in range(3)]  # 105..107
            + [(113, 5000 + 100 * 13)])  # 5 lost, and the clock agrees: a real gap
    samples = [s for m in _stream(msgs) if (s := builder.build(m)) is not None]
    assert builder.corrupt_frames == 1
    assert builder.missing == 5 and builder.gap_events == 1 and samples[-1].gap == 5


def test_a_clock_jump_the_counter_does_not_explain_is_corrupt():
    builder = SampleBuilder(q_body_from_sensor=IDENTITY, rate_hz=100)
    msgs = [(k, 5000 + 100 * k) for k in range(5)] + [(5, 900_000_000)] + [(6 + k, 5600 + 100 * k) for k in range(3)]
    samples = [s for m in _stream(msgs) if (s := builder.build(m)) is not None]
    assert builder.corrupt_frames == 1 and builder.missing == 0
    assert max(np.diff([s.t_s for s in samples])) < 0.03  # the estimator never sees a 25-hour step


def test_without_a_clock_arrival_times_bound_the_counter():
    fmt = legacy.LegacyFormat(legacy.IMU_OUTPUT_MODE, legacy.IMU_OUTPUT_SETTINGS)
    builder = SampleBuilder(q_body_from_sensor=IDENTITY, rate_hz=100)
    values = {"Acceleration": (0.0, 0.0, 9.81), "RateOfTurn": (0.0, 0.0, 0.0), "MagneticField": (1.0, 0.0, 0.0),
              "StatusByte": 0}
    counters = [1, 2, 3, 40_000, 4, 5, 6, 30]  # 40,000 within 10 ms: corrupt; 6 -> 30 after 0.25 s: 23 lost
    arrivals = [0.01 * k for k in range(7)] + [0.06 + 0.25]
    for c, t in zip(counters, arrivals):
        builder.build(fmt.decode(fmt.encode({**values, "PacketCounter": c})), now_s=t)
    assert builder.corrupt_frames == 1 and builder.missing == 23


def test_a_wrong_reference_is_left_after_a_few_messages():
    # the first message is the corrupt one: the ones after it agree with each other, not with it
    builder = SampleBuilder(q_body_from_sensor=IDENTITY, rate_hz=100)
    msgs = [(60_000, 5000)] + [(10 + k, 5100 + 100 * k) for k in range(10)]
    samples = [s for m in _stream(msgs) if (s := builder.build(m)) is not None]
    assert len(samples) >= 9 and builder.missing == 0 and builder.corrupt_frames == 0


# --- plausibility: what no sensor measures never reaches the estimator -------------------------------------
def test_out_of_range_and_non_finite_samples_are_dropped_and_counted():
    builder = SampleBuilder(q_body_from_sensor=IDENTITY, rate_hz=100)
    assert builder.build(_msg(1, 100, acc=(1e38, 0.0, 0.0))) is None
    assert builder.build(_msg(2, 200, gyr=(0.0, float("nan"), 0.0))) is None
    assert builder.build(_msg(3, 300, gyr=(0.0, 0.0, 1e6))) is None
    kept = builder.build(_msg(4, 400, mag=(0.3, float("inf"), 0.1)))  # a bad field alone: 6D, sample kept
    assert kept is not None and np.isnan(kept.mag).all()
    assert builder.build(_msg(5, 500, acc=(150.0, 0.0, 0.0), gyr=(30.0, 0.0, 0.0))) is not None  # 15 g, 1700 °/s
    assert builder.implausible == 4 and builder.implausible_by_sensor == {"acc": 1, "gyr": 2, "mag": 1}
    assert builder.missing == 0  # dropped as implausible is not lost on the line


def test_limits_follow_the_product_code():
    from bridge.xsens.samples import SensorLimits, limits_for_product

    five_g = limits_for_product("MTi-10-2A5G4")  # ±5 g, ±450 °/s
    assert 5 * 9.8 < five_g.acc_m_s2 < 7 * 9.81 and np.radians(450) < five_g.gyr_rad_s < np.radians(600)
    assert limits_for_product("MTi-G-710-2A8G4").acc_m_s2 == SensorLimits().acc_m_s2  # unknown code: defaults
    assert limits_for_product(None) == SensorLimits()


def _recording_with_acc(bad: dict[int, tuple]) -> list[dict]:
    """Recording 1's messages, with Acceleration replaced in the messages given (index -> value)."""
    out = []
    for k, f in enumerate(codec.parse_stream((FIXTURES / "1" / "output.bin").read_bytes())):
        packets = mtdata2.parse(f.data)
        if k in bad:
            packets = [p._replace(value=bad[k]) if p.name == "Acceleration" else p for p in packets]
        out.append(mtdata2.decode(codec.decode(mtdata2.encode_frame(packets)).data))
    return out


def _tilt_deg(messages, check: bool) -> float:
    """Run the thesis's estimator on the samples the builder lets through (or, check=False, on every
    message as it came: what the estimator saw before) and return the final tilt angle."""
    import estimators
    from estimators.rotations import quat_to_euler

    builder = SampleBuilder(rate_hz=100, limits=None if check else _NoLimits())
    est = estimators.make("acf")
    prev = None
    att = None
    for m in messages:
        s = builder.build(m)
        if s is None:
            continue
        dt = 0.01 if prev is None else s.t_s - prev
        prev = s.t_s
        att = est.update(s.gyr_rad_s, s.acc_m_s2, None, dt)
    roll, pitch, _ = quat_to_euler(att.quat_wxyz)
    return float(np.degrees(np.arccos(np.cos(roll) * np.cos(pitch))))


class _NoLimits:
    acc_m_s2 = gyr_rad_s = mag = float("inf")


def test_one_absurd_acceleration_does_not_blind_the_estimator_nor_five_tilt_the_start():
    clean = _tilt_deg(_recording_with_acc({}), check=True)
    one = _recording_with_acc({30: (1e38, 0.0, 0.0)})
    first_five = _recording_with_acc({k: (1e38, 1e38, 0.0) for k in range(5)})
    assert abs(_tilt_deg(one, check=True) - clean) < 0.2
    assert abs(_tilt_deg(first_five, check=True) - clean) < 0.5
    # the same messages without the check: the start is tilted (the test would fail without it)
    assert abs(_tilt_deg(first_five, check=False) - clean) > 5  # 9.4° here
