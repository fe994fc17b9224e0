"""The device session against the emulated MTi on a real pseudo-terminal."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

from bridge.xsens import messages as xm
from bridge.xsens.samples import ImuSample
from bridge.xsens.session import DeviceErrorReply, Event, MtiSession, NoResponse, PortError, imu_outputs
from estimators.rotations import MOUNTING_Z_UP, sensor_to_body
from sitl.emulator import DeviceProfile, Emulator
from sitl.loaders import Recording

pytestmark = pytest.mark.timeout(60)


def _recording(n=3000, rate_hz=100.0) -> Recording:
    t = np.arange(n) / rate_hz
    gyr = np.column_stack([0.1 * np.sin(t), 0.2 * np.cos(t), np.full(n, 0.3)])
    acc = np.column_stack([np.full(n, 0.5), np.full(n, -0.25), np.full(n, 9.81)])
    mag = np.column_stack([np.full(n, 0.4), np.full(n, 0.1), np.full(n, -0.9)])
    return Recording(name="synthetic", t_s=t, gyr_rad_s=gyr, acc_m_s2=acc, mag=mag, mag_unit="a.u.",
                     q_body_from_sensor=MOUNTING_Z_UP, rate_hz=rate_hz)


@pytest.fixture
def link(tmp_path):
    return str(tmp_path / "ttyMTi")


def _collect(session, seconds, until=None):
    samples, events = [], []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for item in session.poll(0.02):
            (samples if isinstance(item, ImuSample) else events).append(item)
        if until is not None and until(samples, events):
            break
    return samples, events


def test_configure_flow_identifies_configures_and_streams_body_frame_samples(link):
    rec = _recording()
    with Emulator(rec, link, speed=1.0) as emu:
        session = MtiSession(link, rate_hz=50)
        info = session.connect()
        assert (info.product_code, info.device_id, info.legacy, info.baudrate) == \
            ("MTi-680G", 0x03782A5B, False, 115200)
        assert info.firmware.startswith("1.8.2")
        asked = [f.mid for f in emu.received]
        assert asked[-5:] == [xm.REQ_DID, xm.REQ_PRODUCT_CODE, xm.REQ_FW_REV, xm.SET_OUTPUT_CONFIGURATION,
                              xm.GO_TO_MEASUREMENT]
        assert xm.GO_TO_CONFIG in asked[:-5]
        assert xm.decode_output_configuration(emu.received[-2].data) == imu_outputs(50)
        samples, events = _collect(session, 3.0, until=lambda s, e: len(s) >= 30)
        session.close()
    assert len(samples) >= 30 and not [e for e in events if e.kind in ("gap", "lost", "error")]
    assert all(s.gap == 0 for s in samples)
    # 50 Hz out of a 100 Hz recording: consecutive samples 20 ms apart on the device clock
    np.testing.assert_allclose(np.diff([s.t_s for s in samples]), 0.02, atol=1e-9)
    # each sample is a recording row (as float32) rotated into the body frame
    idx = emu.write_log().sample_index
    k = list(idx).index(idx[0])  # samples arrive in write order
    for s, i in zip(samples, idx[k:]):
        want_acc = sensor_to_body(rec.acc_m_s2[i].astype(np.float32).astype(float), MOUNTING_Z_UP)
        want_gyr = sensor_to_body(rec.gyr_rad_s[i].astype(np.float32).astype(float), MOUNTING_Z_UP)
        np.testing.assert_allclose(s.acc_m_s2, want_acc, rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.gyr_rad_s, want_gyr, rtol=0, atol=1e-12)
        assert np.isfinite(s.mag).all()


def test_error_reply_is_raised_with_its_meaning_and_reported_by_poll(link):
    with Emulator(_recording(), link) as emu:
        emu.answer_error(xm.SET_OUTPUT_CONFIGURATION, 0x21)
        session = MtiSession(link, rate_hz=100)
        with pytest.raises(DeviceErrorReply) as err:
            session.connect()
        assert err.value.code == 0x21
        assert "ParameterInvalid" in str(err.value) and "SetOutputConfiguration" in str(err.value)
        assert not session.is_open
        # the daemon's way: poll reports the error, retries, and connects once the device accepts
        emu.answer_error(xm.SET_OUTPUT_CONFIGURATION, 0x1E)
        session = MtiSession(link, rate_hz=100, backoff_s=(0.05, 0.2))
        _, events = _collect(session, 5.0, until=lambda s, e: any(x.kind == "connected" for x in e))
        session.close()
    kinds = [e.kind for e in events]
    assert kinds[0] == "error" and "TimerOverflow" in events[0].message and "lower the output rate" in events[0].message
    assert "connected" in kinds


def test_device_refuses_a_rate_it_cannot_do(link):
    with Emulator(_recording(), link):
        with pytest.raises(DeviceErrorReply, match="0x21"):
            MtiSession(link, rate_hz=1000).connect()


def test_wrong_baud_rate_is_found_and_reported(link):
    with Emulator(_recording(), link, baudrate=921600):
        with pytest.raises(NoResponse, match="at 115200 baud"):
            MtiSession(link, baud_search=False, timeout_s=0.2, retries=1).connect()
        session = MtiSession(link, baudrate=115200, timeout_s=0.2)
        samples, events = _collect(session, 8.0, until=lambda s, e: len(s) >= 10)
        session.close()
    assert [e.kind for e in events] == ["connected", "baudrate"]
    assert session.info.baudrate == 921600
    assert "set the device baud rate to 921600" in events[1].message
    assert len(samples) >= 10


def test_baud_rate_change_is_followed_through_the_reset(link):
    with Emulator(_recording(), link, baudrate=115200) as emu:
        session = MtiSession(link, baudrate=115200, target_baudrate=460800)
        info = session.connect()
        samples, _ = _collect(session, 3.0, until=lambda s, e: len(s) >= 10)
        session.close()
        assert emu.baudrate == 460800
    assert info.baudrate == 460800 and len(samples) >= 10


def test_port_that_vanishes_and_comes_back_is_reconnected(link):
    with Emulator(_recording(), link, speed=1.0) as emu:
        session = MtiSession(link, rate_hz=100, backoff_s=(0.05, 0.3))
        before, first = _collect(session, 4.0, until=lambda s, e: len(s) >= 20)
        assert [e.kind for e in first] == ["connected"]
        emu.vanish(1.0)
        _, lost = _collect(session, 3.0, until=lambda s, e: any(x.kind == "lost" for x in e))
        assert not os.path.exists(link) or any(x.kind == "lost" for x in lost)
        after, events = _collect(session, 6.0, until=lambda s, e: len(s) >= 20)
        session.close()
    kinds = [e.kind for e in lost + events]
    assert "lost" in kinds and "connected" in kinds
    assert kinds.index("lost") < kinds.index("connected")
    assert len(before) >= 20 and len(after) >= 20
    assert after[-1].t_s > before[-1].t_s  # time keeps increasing across the device's restart
    assert session.connects == 2


def test_dropped_and_corrupted_frames_become_gap_and_corrupt_events(link):
    with Emulator(_recording(), link, speed=2.0) as emu:
        session = MtiSession(link, rate_hz=100)
        session.connect()
        _collect(session, 1.0, until=lambda s, e: len(s) >= 10)
        emu.drop(4)
        emu.corrupt(2)
        samples, events = _collect(session, 3.0, until=lambda s, e: len(s) >= 40)
        session.close()
    gaps = [e for e in events if e.kind == "gap"]
    # 4 frames dropped + 2 corrupted frames rejected by the checksum = 6 samples missing in total
    assert sum(e.data["missing"] for e in gaps) == 6 == sum(s.gap for s in samples)
    assert any(e.kind == "corrupt" for e in events)


def test_legacy_device_is_configured_with_output_mode_and_settings(link):
    with Emulator(_recording(), link, device=DeviceProfile.legacy_mti()) as emu:
        session = MtiSession(link, rate_hz=100)
        info = session.connect()
        samples, events = _collect(session, 3.0, until=lambda s, e: len(s) >= 20)
        session.close()
        asked = [f.mid for f in emu.received]
    assert info.legacy and info.product_code == "MTi-28A53G35"
    assert {xm.SET_OUTPUT_MODE, xm.SET_OUTPUT_SETTINGS, xm.SET_PERIOD} <= set(asked)
    assert xm.SET_OUTPUT_CONFIGURATION not in asked
    assert len(samples) >= 20 and all(s.gap == 0 for s in samples[1:])
    np.testing.assert_allclose(np.diff([s.t_s for s in samples]), 0.01, atol=1e-9)  # from the sample counter
    np.testing.assert_allclose(samples[0].acc_m_s2, (0.5, 0.25, -9.81), rtol=1e-6)  # z up -> FRD


def test_missing_port_says_what_to_check(tmp_path):
    with pytest.raises(PortError, match="does not exist .* /dev/serial/by-id"):
        MtiSession(str(tmp_path / "nothing")).connect()


def test_silent_device_times_out_cleanly():
    master, slave = os.openpty()
    try:
        t0 = time.monotonic()
        with pytest.raises(NoResponse, match="no answer from an MTi"):
            MtiSession(os.ttyname(slave), timeout_s=0.1, retries=2, baud_search=False).connect()
        assert time.monotonic() - t0 < 2.0
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.skipif(os.geteuid() == 0, reason="root may open any file")
def test_permission_denied_names_the_dialout_group(tmp_path):
    path = tmp_path / "ttyLocked"
    path.write_bytes(b"")
    path.chmod(0)
    with pytest.raises(PortError, match="dialout"):
        MtiSession(str(path)).connect()


def test_poll_reports_an_absent_device_once_and_keeps_trying(tmp_path):
    session = MtiSession(str(tmp_path / "later"), backoff_s=(0.02, 0.05))
    events = []
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        events += session.poll(0.01)
    assert [e.kind for e in events] == ["error"]
    assert isinstance(events[0], Event) and "does not exist" in events[0].message
    assert session._failures > 3


def test_device_restart_mid_stream_is_reported_and_configured_again(link):
    with Emulator(_recording(), link) as emu:
        session = MtiSession(link, rate_hz=50)
        session.connect()
        before, _ = _collect(session, 2.0, until=lambda s, e: len(s) >= 10)
        emu.restart()
        after, events = _collect(session, 4.0, until=lambda s, e: len(s) >= 10)
        session.close()
        configured = [e for e in emu.events() if e["kind"] == "configured"]
    kinds = [e.kind for e in events]
    assert "restarted" in kinds and "lost" not in kinds
    assert len(configured) == 2 and configured[-1]["rate_hz"] == 50  # configured again after the WakeUp
    assert len(after) >= 10 and after[0].t_s > before[-1].t_s
    assert not [e for e in events if e.kind == "gap"]  # a restart is not a gap


def test_a_stall_is_reported_and_a_long_silence_reconnects(link):
    with Emulator(_recording(), link) as emu:
        session = MtiSession(link, rate_hz=100, stall_timeout_s=0.3, reconnect_after_stall_s=1.0,
                             backoff_s=(0.05, 0.2))
        session.connect()
        _collect(session, 1.0, until=lambda s, e: len(s) >= 5)
        emu.stall(0.6)
        _, events = _collect(session, 3.0, until=lambda s, e: any(x.kind == "resumed" for x in e))
        assert [e.kind for e in events if e.kind != "gap"] == ["stalled", "resumed"]
        emu.stall(2.5)
        _, events = _collect(session, 6.0, until=lambda s, e: any(x.kind == "connected" for x in e))
        session.close()
    kinds = [e.kind for e in events]
    assert kinds[:2] == ["stalled", "lost"] and "connected" in kinds


def test_poll_never_blocks_on_a_slow_connection_attempt():
    master, slave = os.openpty()  # a port where nobody answers: each attempt takes a while
    try:
        session = MtiSession(os.ttyname(slave), timeout_s=0.3, retries=3, baud_search=True)
        t0 = time.monotonic()
        longest = 0.0
        while time.monotonic() - t0 < 1.0:
            t = time.monotonic()
            session.poll(0.0)
            longest = max(longest, time.monotonic() - t)
        assert session.connecting and session.fileno() is None and not session.is_open
        assert longest < 0.1
        t = time.monotonic()
        session.close()  # ends the attempt promptly
        assert time.monotonic() - t < 2.0 and not session.connecting
    finally:
        os.close(master)
        os.close(slave)


def test_the_read_time_is_taken_after_the_read_even_when_the_process_stalls_before_it(link):
    """``read_s`` bounds every read byte's arrival from above (the daemon's sample clock takes it as a late
    point): a stall between poll's start and its read (a preempted process) must not make it early."""
    with Emulator(_recording(), link) as emu:
        session = MtiSession(link, rate_hz=100)
        session.connect()
        _collect(session, 1.0, until=lambda s, e: len(s) >= 5)
        real_read = session._read_chunk
        before_read = []

        def stalled_read(timeout_s, readable=False):
            time.sleep(0.05)  # preempted: five more frames arrive meanwhile
            before_read.append(time.monotonic())
            return real_read(timeout_s, readable)

        session._read_chunk = stalled_read
        for _ in range(5):
            samples = [x for x in session.poll(0.0) if isinstance(x, ImuSample)]
            assert len(samples) >= 4
            assert session.read_s >= before_read[-1]
        session.close()
    assert emu.write_log().sample_index.size > 0
