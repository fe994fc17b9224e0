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
