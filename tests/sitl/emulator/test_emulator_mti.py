"""The emulated MTi on a pseudo-terminal, seen from a plain serial client (not the driver under test)."""
from __future__ import annotations

import dataclasses
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import serial

from bridge.xsens import codec, legacy, messages as xm, mtdata2
from estimators.rotations import MOUNTING_Z_UP
from sitl.emulator import DeviceProfile, Emulator, Faults
from sitl.loaders import Recording

pytestmark = pytest.mark.timeout(60)
ROOT = Path(__file__).resolve().parents[3]
RECORDING_1 = ROOT / "tests" / "fixtures" / "xsens" / "1" / "output.bin"


def _recording(n=400, rate_hz=100.0) -> Recording:
    t = np.arange(n) / rate_hz
    gyr = np.column_stack([np.arange(n) * 1e-3, np.full(n, -0.2), np.full(n, 0.3)])
    acc = np.tile([0.5, -0.25, 9.81], (n, 1))
    mag = np.tile([0.4, 0.1, -0.9], (n, 1))
    return Recording(name="synthetic", t_s=t, gyr_rad_s=gyr, acc_m_s2=acc, mag=mag, mag_unit="a.u.",
                     q_body_from_sensor=MOUNTING_Z_UP, rate_hz=rate_hz)


class Client:
    """A bare XBus client over pyserial."""

    def __init__(self, path, baud=115200):
        self.port = serial.Serial(path, baud, timeout=0)
        self.parser = codec.FrameParser()
        self.frames: list[codec.Frame] = []
        self.raw = bytearray()

    def read(self, seconds, until=None):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                chunk = self.port.read(65536)
            except serial.SerialException:  # the emulator closed the port
                return False
            if chunk:
                self.raw += chunk
                self.frames += self.parser.feed(chunk)
                if until is not None and until(self.frames):
                    return True
            else:
                time.sleep(0.005)
        return False

    def ask(self, mid, data=b"", seconds=1.0):
        self.frames.clear()
        self.port.write(codec.encode(mid, data))
        self.read(seconds, until=lambda fs: any(f.mid in (mid + 1, xm.ERROR) for f in fs))
        return next(f for f in self.frames if f.mid in (mid + 1, xm.ERROR))

    def close(self):
        self.port.close()


@pytest.fixture
def link(tmp_path):
    return str(tmp_path / "ttyMTi")


def test_raw_recording_is_replayed_byte_for_byte(link):
    from sitl.loaders import load

    rec = load(str(RECORDING_1))
    with Emulator(rec, link, speed=4.0) as emu:
        client = Client(link)
        assert emu.finished.wait(10)
        client.read(0.3)
        client.close()
        log = emu.write_log()
    recorded = codec.FrameParser().feed(RECORDING_1.read_bytes())
    got = [f for f in client.frames if f.mid == xm.MTDATA2]
    assert got == recorded
    # one write-log row per recording sample, in order, on an increasing clock
    np.testing.assert_array_equal(log.sample_index, np.arange(len(rec.t_s)))
    assert np.all(np.diff(log.t_write_s) >= 0)


def test_config_mode_answers_and_refuses_like_a_device(link):
    with Emulator(_recording(), link, device=DeviceProfile(device_id=0x0123ABCD)):
        c = Client(link)
        assert c.ask(xm.GO_TO_CONFIG).mid == xm.GO_TO_CONFIG_ACK
        assert struct.unpack(">I", c.ask(xm.REQ_DID).data)[0] == 0x0123ABCD
        assert xm.decode_product_code(c.ask(xm.REQ_PRODUCT_CODE).data) == "MTi-680G"
        assert xm.decode_firmware(c.ask(xm.REQ_FW_REV).data).startswith("1.8.2")
        # errors a device gives: unknown message, unknown data id, invalid baud code
        assert c.ask(0x77).data == b"\x04"
        bad_id = xm.encode_output_configuration([(0x9990, 100)])
        assert c.ask(xm.SET_OUTPUT_CONFIGURATION, bad_id).data == b"\x21"
        assert c.ask(xm.SET_BAUDRATE, b"\x55").data == b"\x20"
        # an empty request reads back the current setting
        good = xm.encode_output_configuration([(0x1020, 0xFFFF), (0x4020, 50), (0x8020, 50)])
        assert c.ask(xm.SET_OUTPUT_CONFIGURATION, good).data == good
        assert c.ask(xm.SET_OUTPUT_CONFIGURATION).data == good
        assert c.ask(xm.SET_BAUDRATE).data == bytes((xm.BAUD_TO_CODE[115200],))
        assert c.ask(xm.GO_TO_MEASUREMENT).mid == xm.GO_TO_MEASUREMENT_ACK
        assert c.ask(xm.REQ_DID).data == b"\x04"  # not in measurement mode
        c.close()


def _measure(link, outputs, n_frames: int) -> list:
    """Configure the outputs, go to measurement, and return the MTData2 frames read (at least ``n_frames``)."""
    c = Client(link)
    c.ask(xm.GO_TO_CONFIG)
    c.ask(xm.SET_OUTPUT_CONFIGURATION, xm.encode_output_configuration(outputs))
    c.ask(xm.GO_TO_MEASUREMENT)
    c.read(5, until=lambda fs: sum(f.mid == xm.MTDATA2 for f in fs) >= n_frames)
    c.close()
    return [f for f in c.frames if f.mid == xm.MTDATA2]


def test_stream_follows_the_configured_outputs_rate_and_formats(link):
    rec = _recording()
    outputs = [(0x1020, 0xFFFF), (0x1060, 0xFFFF), (0x4022, 50), (0x8021, 50), (0xC023, 50)]
    with Emulator(rec, link, speed=2.0) as emu:
        data = _measure(link, outputs, n_frames=20)[:20]
        log = emu.write_log()
    parsed = [mtdata2.parse(f.data) for f in data]
    assert [p.data_id for p in parsed[0]] == [d for d, _ in outputs]
    counters = [p[0].value for p in parsed]
    assert np.all(np.diff(counters) == 1)
    ticks = np.array([p[1].value for p in parsed])
    assert np.all(np.diff(ticks) == 200)  # 50 Hz on the 10 kHz clock
    assert np.all(np.diff(log.sample_index[-10:]) == 2)  # every other sample of the 100 Hz recording
    # the packet counter numbers the frames written (from 0, none dropped here), so the first frame received
    # carries the sample of the log's entry of that number (the emulator may write more after the client
    # stopped reading: counting back from the log's end is off on a loaded machine)
    i = log.sample_index[counters[0]]
    values = {p.name: p.value for p in parsed[0]}
    np.testing.assert_allclose(values["Acceleration"], rec.acc_m_s2[i], atol=2**-31)  # 16.32 fixed point
    np.testing.assert_allclose(values["RateOfTurn"], rec.gyr_rad_s[i], atol=2**-20)  # 12.20 fixed point
    np.testing.assert_array_equal(values["MagneticField"], rec.mag[i])  # float64


def test_a_field_in_microtesla_goes_out_in_the_mtis_arbitrary_units(link):
    """A recording in µT (BROAD, the scenarios) is sent as an MTi would report it, normalised to its local field
    (49 µT reads 1 a.u.), not as 49 a.u., which the driver rightly drops as beyond an MTi's ±8 G range."""
    rec = _recording()
    field_ut = np.array([21.0, 3.0, -44.0])  # |B| = 48.8 µT, the field's down component beyond 40 a.u. if sent raw
    rec = dataclasses.replace(rec, mag=np.tile(field_ut, (len(rec.t_s), 1)), mag_unit="uT")
    with Emulator(rec, link):
        frames = _measure(link, [(0x1020, 0xFFFF), (0xC023, 100)], n_frames=5)
    fields = [{p.name: p.value for p in mtdata2.parse(f.data)}["MagneticField"] for f in frames][:5]
    assert len(fields) == 5
    np.testing.assert_allclose(fields, np.tile(field_ut / np.linalg.norm(field_ut), (5, 1)), rtol=1e-12)


def test_wrong_line_speed_gives_noise_and_no_answer(link):
    with Emulator(_recording(), link, baudrate=460800):
        c = Client(link, baud=115200)
        c.port.write(codec.encode(xm.GO_TO_CONFIG))
        c.read(1.0)
        assert len(c.raw) > 0 and c.frames == []  # bytes arrive, but never a frame
        c.port.baudrate = 460800
        assert c.ask(xm.GO_TO_CONFIG).mid == xm.GO_TO_CONFIG_ACK
        c.close()


def test_faults_drop_corrupt_and_stall_frames(link):
    faults = Faults(stall_at_s=1.0, stall_s=0.5)
    with Emulator(_recording(), link, speed=2.0, faults=faults) as emu:
        c = Client(link)
        c.read(0.6)
        emu.drop(3)
        emu.corrupt(2)
        c.read(2.0)
        c.close()
        events = [e["kind"] for e in emu.events()]
    counters = [mtdata2.decode(f.data)["PacketCounter"] for f in c.frames if f.mid == xm.MTDATA2]
    jumps = np.diff(counters) - 1
    assert events.count("dropped") == 3 and events.count("corrupted") == 2
    assert "stall" in events and "stall_end" in events
    # 3 dropped + 2 corrupted (rejected by their checksum) + ~0.5 s × 100 Hz stalled
    assert jumps.sum() >= 5 + 40 and jumps.max() >= 40
    assert c.parser.bad_checksums >= 1


def test_sign_fault_negates_one_axis_of_one_sensor_in_every_frame(link):
    rec = _recording(n=100)
    with Emulator(rec, link, speed=4.0, faults=Faults(flip_axes=("gyr_y", "acc_x"))) as emu:
        c = Client(link)
        assert emu.finished.wait(10)
        c.read(0.3)
        c.close()
    data = [mtdata2.decode(f.data) for f in c.frames if f.mid == xm.MTDATA2]
    assert len(data) >= 90
    gyr = np.array([d["RateOfTurn"] for d in data])
    acc = np.array([d["Acceleration"] for d in data])
    mag = np.array([d["MagneticField"] for d in data])
    np.testing.assert_allclose(gyr[:, 1], 0.2, atol=1e-6)  # recorded −0.2
    np.testing.assert_allclose(gyr[:, 2], 0.3, atol=1e-6)  # other axes untouched
    np.testing.assert_allclose(acc, np.tile([-0.5, -0.25, 9.81], (len(data), 1)), atol=1e-5)
    np.testing.assert_allclose(mag, np.tile([0.4, 0.1, -0.9], (len(data), 1)), atol=1e-6)


def test_sign_fault_is_put_into_a_recorded_mtdata2_stream_and_refuses_a_bad_axis(link):
    from sitl.loaders import load

    with pytest.raises(ValueError, match="gyr, acc, mag"):
        Faults(flip_axes=("gyro_q",))
    rec = load(str(RECORDING_1))
    with Emulator(rec, link, speed=4.0, faults=Faults(flip_axes="gyr_z")) as emu:
        client = Client(link)
        assert emu.finished.wait(10)
        client.read(0.3)
        client.close()
    recorded = [mtdata2.decode(f.data) for f in codec.FrameParser().feed(RECORDING_1.read_bytes())
                if f.mid == xm.MTDATA2 and "RateOfTurn" in mtdata2.decode(f.data)]
    got = [mtdata2.decode(f.data) for f in client.frames if f.mid == xm.MTDATA2 and "RateOfTurn" in mtdata2.decode(f.data)]
    assert len(got) == len(recorded) > 0
    want = np.array([r["RateOfTurn"] for r in recorded]) * [1, 1, -1]
    np.testing.assert_allclose(np.array([g["RateOfTurn"] for g in got]), want, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose([g["Acceleration"] for g in got], [r["Acceleration"] for r in recorded])


def test_vanished_port_comes_back_with_a_wakeup(link):
    with Emulator(_recording(), link) as emu:
        first_target = os.readlink(link)
        emu.vanish(0.4)
        deadline = time.monotonic() + 2
        while os.path.exists(link) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not os.path.exists(link)
        while not os.path.exists(link) and time.monotonic() < deadline + 2:
            time.sleep(0.01)
        assert os.path.islink(link)
        c = Client(link)
        c.read(1.0, until=lambda fs: any(f.mid == xm.WAKEUP for f in fs))
        c.close()
        assert any(f.mid == xm.WAKEUP for f in c.frames)
        kinds = [e["kind"] for e in emu.events()]
        assert kinds.index("vanished") < kinds.index("reappeared")
        assert first_target  # a pty name, possibly reused by the new one


def test_closed_loop_feed_writes_each_sample_at_once(link):
    with Emulator(None, link) as emu:
        c = Client(link)
        c.ask(xm.GO_TO_CONFIG)
        c.ask(xm.GO_TO_MEASUREMENT)
        for k in range(5):
            emu.feed(0.01 * k, (0.1 * k, 0.0, 0.0), (0.0, 0.0, 9.81), (1.0, 0.0, 0.0))
        c.read(2.0, until=lambda fs: sum(f.mid == xm.MTDATA2 for f in fs) >= 5)
        c.close()
        log = emu.write_log()
    data = [mtdata2.decode(f.data) for f in c.frames if f.mid == xm.MTDATA2]
    assert [round(d["RateOfTurn"][0], 6) for d in data] == [0.0, 0.1, 0.2, 0.3, 0.4]
    assert list(log.sample_index) == [0, 1, 2, 3, 4]


def test_legacy_device_streams_mtdata_in_the_configured_layout(link):
    with Emulator(_recording(), link, device=DeviceProfile.legacy_mti()):
        c = Client(link)
        c.ask(xm.GO_TO_CONFIG)
        assert c.ask(xm.SET_OUTPUT_CONFIGURATION, xm.encode_output_configuration([(0x4020, 100)])).data == b"\x04"
        mode = legacy.MODE_CALIBRATED | legacy.MODE_ORIENTATION | legacy.MODE_STATUS
        settings = legacy.SETTINGS_SAMPLE_COUNTER | (1 << legacy.SETTINGS_ORIENTATION_SHIFT)
        assert c.ask(xm.SET_OUTPUT_MODE, mode.to_bytes(2, "big")).mid == xm.SET_OUTPUT_MODE_ACK
        assert c.ask(xm.SET_OUTPUT_SETTINGS, settings.to_bytes(4, "big")).mid == xm.SET_OUTPUT_SETTINGS_ACK
        assert c.ask(xm.SET_PERIOD, (100).to_bytes(2, "big")).data == b"\x03"  # 1152 Hz: out of range
        cfg = legacy.decode_configuration(c.ask(xm.CONFIGURATION_REQ).data)
        assert (cfg["output_mode"], cfg["output_settings"]) == (mode, settings)
        c.ask(xm.GO_TO_MEASUREMENT)
        c.read(3, until=lambda fs: sum(f.mid == xm.MTDATA for f in fs) >= 3)
        c.close()
    fmt = legacy.LegacyFormat(mode, settings)
    assert cfg["data_length"] == fmt.data_length
    values = [fmt.decode(f.data) for f in c.frames if f.mid == xm.MTDATA]
    assert len(values) >= 3 and set(values[0]) == {"Acceleration", "RateOfTurn", "MagneticField", "EulerAngles",
                                                   "StatusByte", "PacketCounter"}
    np.testing.assert_allclose(values[0]["Acceleration"], (0.5, -0.25, 9.81), rtol=1e-6)


def _emulate_command(link: str, *options: str) -> subprocess.Popen:
    """``acf-bridge emulate`` of the bundled recording on ``link``, once its port is there (20 s at most)."""
    proc = subprocess.Popen([sys.executable, "-m", "bridge.cli", "emulate", str(RECORDING_1), "--link", link,
                             *options], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 20
    while not os.path.exists(link) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    return proc


def test_emulate_command_plays_a_recording_and_saves_its_write_log(tmp_path):
    link = str(tmp_path / "ttyCLI")
    wl = tmp_path / "wl.npz"
    proc = _emulate_command(link, "--speed", "2", "--write-log", str(wl), "--linger", "0.1")
    try:
        c = Client(link)
        c.read(15, until=lambda fs: sum(f.mid == xm.MTDATA2 for f in fs) >= 100)
        c.close()
        assert proc.wait(timeout=20) == 0, proc.stderr.read().decode()
    finally:
        proc.kill()
    err = proc.stderr.read().decode()
    assert sum(f.mid == xm.MTDATA2 for f in c.frames) == 100, err
    saved = np.load(wl)
    assert len(saved["sample_index"]) == 96 and not os.path.exists(link), err


def test_emulate_command_stops_on_sigterm_and_still_saves_its_write_log(tmp_path):
    import signal

    link = str(tmp_path / "ttySIG")
    wl = tmp_path / "wl.npz"
    proc = _emulate_command(link, "--loop", "--write-log", str(wl))
    try:
        c = Client(link)
        c.read(15, until=lambda fs: sum(f.mid == xm.MTDATA2 for f in fs) >= 20)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0, proc.stderr.read().decode()
        c.close()
    finally:
        proc.kill()
    # what it wrote up to the signal is in the log, at least the frames read; the port is gone
    assert len(np.load(wl)["sample_index"]) >= 20 and not os.path.exists(link)


def test_looped_raw_replay_keeps_counter_and_time_continuous(link):
    from sitl.loaders import load

    with Emulator(load(str(RECORDING_1)), link, speed=8.0, loop=True):
        c = Client(link)
        c.read(5, until=lambda fs: sum(f.mid == xm.MTDATA2 for f in fs) >= 250)
        c.close()
    data = [mtdata2.decode(f.data) for f in c.frames if f.mid == xm.MTDATA2][:250]
    assert np.all(np.diff([d["PacketCounter"] for d in data]) == 1)
    imu_ticks = [d["SampleTimeFine"] for d in data if "Acceleration" in d]
    assert np.all(np.diff(imu_ticks) > 0)
    assert set(np.diff(imu_ticks)) <= {100, 200}  # 10 ms, 20 ms across a GNSS-only message


def test_reference_orientation_is_sent_in_the_coordinate_system_asked_for(link):
    from estimators.rotations import euler_to_quat, ned_to_enu_quat

    rec = _recording(n=100)
    q_ned = euler_to_quat(np.deg2rad(np.column_stack([np.full(100, 10.0), np.full(100, -20.0),
                                                      np.linspace(0, 90, 100)])))
    rec.ref_quat_wxyz = q_ned
    outputs = [(0x1020, 0xFFFF), (0x2014, 100), (0x2013, 100), (0x4020, 100), (0x8020, 100)]  # NED f32, ENU f64
    with Emulator(rec, link, speed=2.0) as emu:
        c = Client(link)
        c.ask(xm.GO_TO_CONFIG)
        c.ask(xm.SET_OUTPUT_CONFIGURATION, xm.encode_output_configuration(outputs))
        c.ask(xm.GO_TO_MEASUREMENT)
        c.read(5, until=lambda fs: sum(f.mid == xm.MTDATA2 for f in fs) >= 5)
        c.close()
        log = emu.write_log()
    data = [mtdata2.parse(f.data) for f in c.frames if f.mid == xm.MTDATA2]
    i = log.sample_index[0]
    ned, enu = data[0][1], data[0][2]
    assert (ned.data_id, enu.data_id) == (0x2014, 0x2013)
    np.testing.assert_allclose(ned.value, q_ned[i], atol=1e-7)
    np.testing.assert_allclose(enu.value, ned_to_enu_quat(q_ned[i]), atol=1e-15)


def test_legacy_raw_stream_is_replayed_and_the_emulator_answers_as_that_device(link, tmp_path):
    from sitl.loaders import load

    mode, settings = legacy.MODE_CALIBRATED | legacy.MODE_STATUS, legacy.SETTINGS_SAMPLE_COUNTER
    fmt = legacy.LegacyFormat(mode, settings)
    cfg = legacy.encode_configuration(0x00501234, 1152, mode, settings, fmt.data_length)  # 100 Hz
    frames = [codec.encode(xm.CONFIGURATION, cfg)] + [
        fmt.encode_frame({"Acceleration": (0.0, 0.0, 9.81), "RateOfTurn": (0.01 * k, 0.0, 0.0),
                          "MagneticField": (1.0, 0.0, 0.0), "StatusByte": 1, "PacketCounter": 100 + k})
        for k in range(50)]
    path = tmp_path / "legacy.bin"
    path.write_bytes(b"".join(frames))
    rec = load(str(path))
    with Emulator(rec, link, speed=4.0) as emu:
        c = Client(link)
        assert emu.finished.wait(10)
        c.read(0.3)
        streamed = list(c.frames)
        assert c.ask(xm.GO_TO_CONFIG).mid == xm.GO_TO_CONFIG_ACK
        assert struct.unpack(">I", c.ask(xm.REQ_DID).data)[0] == 0x00501234
        back = legacy.decode_configuration(c.ask(xm.CONFIGURATION_REQ).data)
        c.close()
        log = emu.write_log()
    assert (back["output_mode"], back["output_settings"], back["period_ticks"]) == (mode, settings, 1152)
    got = [codec.encode_frame(f) for f in streamed if f.mid in (xm.MTDATA, xm.CONFIGURATION)]
    assert got == frames
    np.testing.assert_array_equal(log.sample_index, np.arange(50))


def test_emulate_command_fault_flags(tmp_path):
    link = str(tmp_path / "ttyF")
    events = tmp_path / "events.jsonl"
    proc = _emulate_command(link, "--speed", "2", "--drop", "0.2", "--seed", "3", "--events", str(events),
                            "--linger", "0.1")
    try:
        c = Client(link)
        c.read(15, until=lambda fs: proc.poll() is not None)
        c.close()
        assert proc.wait(timeout=20) == 0, proc.stderr.read().decode()
    finally:
        proc.kill()
    import json

    kinds = [json.loads(line)["kind"] for line in events.read_text().splitlines()]
    counters = [mtdata2.decode(f.data)["PacketCounter"] for f in c.frames if f.mid == xm.MTDATA2]
    dropped = kinds.count("dropped")
    assert 5 <= dropped <= 40 and len(counters) == 100 - dropped
    assert int((np.diff(counters) - 1).sum()) == dropped - (counters[0] - 43398)


def test_slower_packets_come_on_every_nth_frame_and_saturation_sets_clipping(link):
    rec = _recording(n=200)
    rec.acc_m_s2[:, 2] = 200.0  # beyond ±16 g
    outputs = [(0x1020, 0xFFFF), (0xE020, 0xFFFF), (0x4020, 100), (0x8020, 100), (0xC020, 25)]
    with Emulator(rec, link, speed=2.0):
        c = Client(link)
        c.ask(xm.GO_TO_CONFIG)
        c.ask(xm.SET_OUTPUT_CONFIGURATION, xm.encode_output_configuration(outputs))
        c.ask(xm.GO_TO_MEASUREMENT)
        c.read(5, until=lambda fs: sum(f.mid == xm.MTDATA2 for f in fs) >= 12)
        c.close()
    data = [mtdata2.decode(f.data) for f in c.frames if f.mid == xm.MTDATA2][:12]
    with_mag = [d["PacketCounter"] % 4 for d in data if "MagneticField" in d]
    assert len(with_mag) == 3 and len(set(with_mag)) == 1  # 25 Hz in a 100 Hz stream
    assert all(d["Acceleration"][2] == 160.0 and d["StatusWord"] & (1 << 10) for d in data)


def test_each_recorded_sample_goes_out_once_at_its_own_recorded_time(link):
    rec = _recording(n=120)
    rng = np.random.default_rng(0)
    rec.t_s = np.arange(120) / 100.0 + rng.uniform(-0.002, 0.002, 120)  # a logger's jitter
    rec.t_s[60:] += 0.05  # and a 50 ms hole
    rec.rate_hz = 100.0
    with Emulator(rec, link, speed=2.0, stf_start_ticks=0) as emu:
        c = Client(link)
        assert emu.finished.wait(10)
        c.read(0.3)
        c.close()
        log = emu.write_log()
    np.testing.assert_array_equal(log.sample_index, np.arange(120))
    ticks = np.array([mtdata2.decode(f.data)["SampleTimeFine"] for f in c.frames if f.mid == xm.MTDATA2])
    np.testing.assert_array_equal(ticks, np.round((rec.t_s - rec.t_s[0]) * 10_000).astype(int))
