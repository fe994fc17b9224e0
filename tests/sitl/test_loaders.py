"""sitl.loaders: every input becomes one Recording, in the sensor frame, with a NED reference."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from estimators.rotations import (
    MOUNTING_Z_UP,
    ned_to_enu_quat,
    quat_angle,
    quat_conj,
    quat_from_axis_angle,
    quat_rotate,
)
from sitl.loaders import DEFAULT_RECORDING, Recording, RecordingError, load
from sitl.loaders.csvfile import write_csv
from sitl.loaders.ulog import hold_onto, slerp_onto

G = 9.81
BROAD_NPZ = "broad/07_excerpt.npz"


def gravity_from_ref(rec: Recording, idx: np.ndarray) -> np.ndarray:
    """The specific force the reference predicts at rest, in the sensor frame: R_ns^T (0, 0, −g)."""
    return quat_rotate(quat_conj(rec.ref_quat_wxyz[idx]), np.array([0.0, 0.0, -G]))


def rest_rows(rec: Recording, max_rate_rad_s: float = 0.05) -> np.ndarray:
    ok = np.isfinite(rec.ref_quat_wxyz[:, 0]) & (np.linalg.norm(rec.gyr_rad_s, axis=1) < max_rate_rad_s)
    return np.flatnonzero(ok)


# ------------------------------------------------------------------------------------------------ BROAD
def test_broad_npz_is_sensor_frame_with_z_up_mounting_and_ned_reference(fixtures_dir):
    rec = load(str(fixtures_dir / BROAD_NPZ))
    assert len(rec) == 1429 and rec.rate_hz == pytest.approx(285.714, abs=1e-3)
    np.testing.assert_array_equal(rec.q_body_from_sensor, MOUNTING_Z_UP)
    assert rec.mag_unit == "uT" and rec.movement is not None and 0 < rec.movement.sum() < len(rec)
    np.testing.assert_allclose(np.diff(rec.t_s), 1 / rec.rate_hz, rtol=1e-9)
    # raw arrays unchanged: the sensor reads +g on its up axis at rest
    with np.load(fixtures_dir / BROAD_NPZ) as raw:
        np.testing.assert_array_equal(rec.acc_m_s2, raw["imu_acc"])
        np.testing.assert_allclose(ned_to_enu_quat(rec.ref_quat_wxyz), raw["opt_quat"], atol=1e-15)
    # the NED reference predicts the accelerometer at rest (a frame mix-up would be off by ~2 g)
    rows = rest_rows(rec)
    assert rows.size > 200
    err = np.linalg.norm(gravity_from_ref(rec, rows) - rec.acc_m_s2[rows], axis=1)
    assert np.median(err) < 0.3


@pytest.mark.parametrize("container", ["hdf5", "mat"])
def test_broad_original_containers_load_the_same_arrays(fixtures_dir, container):
    a = load(str(fixtures_dir / BROAD_NPZ))
    b = load(str(fixtures_dir / f"broad/07_excerpt.{container}"))
    for name in ("t_s", "gyr_rad_s", "acc_m_s2", "mag", "ref_quat_wxyz", "movement"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert b.rate_hz == a.rate_hz and b.meta["info"] == a.meta["info"]


def test_bundled_demo_recording_is_small_licensed_and_loads():
    assert DEFAULT_RECORDING.stat().st_size < 1_000_000
    assert (DEFAULT_RECORDING.parent / "LICENSE-CC-BY-4.0.txt").is_file()
    assert "CC BY 4.0" in (DEFAULT_RECORDING.parent / "README.md").read_text()
    rec = load("default")
    assert 25 < rec.duration_s < 35
    assert rec.movement[0] == np.False_ and rec.movement.mean() > 0.5  # rest first, then motion
    assert np.isfinite(rec.ref_quat_wxyz[rec.movement]).all()


@pytest.mark.shared
def test_every_shared_broad_trial_loads_consistently(shared_dir):
    trials = sorted((shared_dir / "data" / "broad").glob("*.npz"))
    assert len(trials) >= 12
    listed = json.loads((shared_dir / "data" / "broad" / "trials.json").read_text())["trials"]
    for path in trials:
        rec = load(str(path))
        assert rec.name in listed
        rows = rest_rows(rec)
        err = np.linalg.norm(gravity_from_ref(rec, rows) - rec.acc_m_s2[rows], axis=1)
        assert np.median(err) < 0.5, rec.name


# ------------------------------------------------------------------------------------------------ CSV
def test_csv_fixture_reads_header_settings_and_converts_enu_reference(fixtures_dir):
    rec = load(str(fixtures_dir / "csv/broad_07_excerpt.csv"))
    broad = load(str(fixtures_dir / BROAD_NPZ))
    n = len(rec)
    assert n == 400 and rec.name == "broad_07_excerpt" and rec.mag_unit == "uT"
    np.testing.assert_array_equal(rec.q_body_from_sensor, MOUNTING_Z_UP)
    np.testing.assert_array_equal(rec.gyr_rad_s, broad.gyr_rad_s[:n])  # %.17g round-trips float64
    np.testing.assert_array_equal(rec.mag, broad.mag[:n])
    assert np.nanmax(quat_angle(rec.ref_quat_wxyz, broad.ref_quat_wxyz[:n])) < 1e-12
    np.testing.assert_array_equal(rec.movement, broad.movement[:n])


def test_csv_round_trip_without_optional_columns(tmp_path):
    t = np.arange(50) * 0.01 + 12.0
    rec = Recording(
        name="plain", t_s=t - t[0], gyr_rad_s=np.random.default_rng(1).normal(size=(50, 3)),
        acc_m_s2=np.tile([0.0, 0.0, -G], (50, 1)), mag=np.full((50, 3), np.nan), mag_unit="",
        q_body_from_sensor=np.array([1.0, 0, 0, 0]),
    )
    write_csv(rec, tmp_path / "plain.csv")
    back = load(str(tmp_path / "plain.csv"))
    np.testing.assert_array_equal(back.gyr_rad_s, rec.gyr_rad_s)
    assert back.ref_quat_wxyz is None and back.movement is None and not back.has_mag
    assert np.isnan(back.mag).all()


def _csv(tmp_path: Path, text: str) -> str:
    p = tmp_path / "bad.csv"
    p.write_text(text)
    return str(p)


HEAD = "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2\n"


@pytest.mark.parametrize(
    "body, message",
    [
        ("0,0,0,0,0,0,-9.8\n0.01,0,0,0,0,0,-9.8\n0.005,0,0,0,0,0,-9.8\n", "sort the rows by time"),
        ("0,0,0,0,0,0,-9.8\n0.01,0,0,0,0,0,-9.8\n0.01,0,0,0,0,0,-9.8\n", "drop duplicates"),
        ("0,0,0,0,0,0,-9.8\n,0,0,0,0,0,-9.8\n", "time is NaN"),
        ("0,0,0,0,0,0,-9.8\n0.01,0,0,0,0,-9.8\n", "as wide as the header"),
        ("0,0,0,0,0,0,abc\n", "not a number"),
    ],
)
def test_csv_errors_say_what_to_fix(tmp_path, body, message):
    with pytest.raises(RecordingError, match=message):
        load(_csv(tmp_path, HEAD + body))


def test_csv_missing_column_is_named(tmp_path):
    with pytest.raises(RecordingError, match=r"missing column\(s\) acc_z_m_s2.*required columns"):
        load(_csv(tmp_path, "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2\n0,0,0,0,0,0\n"))


def test_csv_partial_reference_is_refused(tmp_path):
    with pytest.raises(RecordingError, match="q_w, q_x, q_y, q_z"):
        load(_csv(tmp_path, HEAD.strip() + ",q_w,q_x\n0,0,0,0,0,0,-9.8,1,0\n"))


# ------------------------------------------------------------------------------------------------ errors
def test_unknown_suffix_lists_accepted_inputs(tmp_path):
    p = tmp_path / "log.txt"
    p.write_text("x")
    with pytest.raises(RecordingError, match=r"unknown input type '\.txt'.*\.npz.*\.ulg.*\.bin.*\.csv.*scenario:"):
        load(str(p))


def test_missing_file_is_reported(tmp_path):
    with pytest.raises(RecordingError, match="no such file"):
        load(str(tmp_path / "absent.npz"))


def test_broad_missing_key_is_named(tmp_path, fixtures_dir):
    with np.load(fixtures_dir / BROAD_NPZ) as d:
        arrays = {k: d[k] for k in d.files if k != "imu_mag"}
    np.savez(tmp_path / "nomag.npz", **arrays)
    with pytest.raises(RecordingError, match=r"missing 'imu_mag'.*BROAD trial needs"):
        load(str(tmp_path / "nomag.npz"))


def test_broad_mismatched_lengths_are_refused(tmp_path, fixtures_dir):
    with np.load(fixtures_dir / BROAD_NPZ) as d:
        arrays = {k: d[k] for k in d.files}
    arrays["imu_acc"] = arrays["imu_acc"][:-5]
    np.savez(tmp_path / "short.npz", **arrays)
    with pytest.raises(RecordingError, match=r"'acc_m_s2' has 1424 samples but time has 1429"):
        load(str(tmp_path / "short.npz"))


# ------------------------------------------------------------------------------------------------ ULog
def test_ulog_excerpt_old_layout_magnetometer_in_sensor_combined(fixtures_dir):
    rec = load(str(fixtures_dir / "ulog/sample_excerpt.ulg"))
    assert rec.meta["mag_source"] == "sensor_combined" and rec.mag_unit == "gauss"
    np.testing.assert_array_equal(rec.q_body_from_sensor, [1.0, 0, 0, 0])
    assert 240 < rec.rate_hz < 260 and 5.9 < rec.duration_s < 6.0
    assert np.isfinite(rec.mag).all()
    # EKF2's attitude predicts the accelerometer in flight (hover: small linear acceleration)
    ok = np.isfinite(rec.ref_quat_wxyz[:, 0])
    assert ok.mean() > 0.99
    err = np.linalg.norm(gravity_from_ref(rec, np.flatnonzero(ok)) - rec.acc_m_s2[ok], axis=1)
    assert np.median(err) < 1.0


def test_ulog_new_layout_holds_vehicle_magnetometer_onto_imu_times(fixtures_dir):
    from pyulog import ULog

    path = fixtures_dir / "ulog/sample_excerpt_vehicle_magnetometer.ulg"
    rec = load(str(path))
    assert rec.meta["mag_source"] == "vehicle_magnetometer"
    ulog = ULog(str(path), ["vehicle_magnetometer", "sensor_combined"])
    vm = next(d for d in ulog.data_list if d.name == "vehicle_magnetometer").data
    t_imu_us = next(d for d in ulog.data_list if d.name == "sensor_combined").data["timestamp"]
    mag = np.column_stack([vm[f"magnetometer_ga[{k}]"] for k in range(3)])
    # each IMU row holds the latest magnetometer sample at or before it
    last = np.searchsorted(vm["timestamp"], t_imu_us, side="right") - 1
    np.testing.assert_array_equal(rec.mag, mag[last])
    assert len(vm["timestamp"]) < len(rec) / 3  # the slower topic really is held over several rows


def test_ulog_reference_is_slerped_vehicle_attitude(fixtures_dir):
    from pyulog import ULog

    path = fixtures_dir / "ulog/sample_excerpt.ulg"
    rec = load(str(path))
    va = next(d for d in ULog(str(path), ["vehicle_attitude"]).data_list).data
    q = np.column_stack([va[f"q[{k}]"] for k in range(4)])
    t_att = (va["timestamp"] - rec.meta["t0_s"] * 1e6) * 1e-6
    # between two attitude samples the reference lies on the arc: angles to both ends add up
    i = np.searchsorted(t_att, rec.t_s, side="right") - 1
    inside = (i >= 0) & (i < len(t_att) - 1)
    a = quat_angle(rec.ref_quat_wxyz[inside], q[i[inside]])
    b = quat_angle(rec.ref_quat_wxyz[inside], q[i[inside] + 1])
    np.testing.assert_allclose(a + b, quat_angle(q[i[inside]], q[i[inside] + 1]), atol=1e-6)
    u = (rec.t_s[inside] - t_att[i[inside]]) / np.diff(t_att)[i[inside]]
    np.testing.assert_allclose(a, u * quat_angle(q[i[inside]], q[i[inside] + 1]), atol=1e-6)


@pytest.mark.shared
def test_shared_ulog_loads_whole_flight(shared_dir):
    rec = load(str(shared_dir / "data" / "ulog" / "sample.ulg"))
    assert rec.duration_s > 60 and len(rec) > 15000
    assert rec.meta["mag_source"] == "sensor_combined"


def test_slerp_and_hold_helpers():
    z = np.array([0.0, 0.0, 1.0])
    q = quat_from_axis_angle(np.stack([z, z]), np.array([0.0, 1.0]))
    out = slerp_onto(np.array([0.0, 1.0]), q, np.array([-0.1, 0.0, 0.25, 1.0, 1.5]))
    assert np.isnan(out[0]).all() and np.isnan(out[-1]).all()
    np.testing.assert_allclose(out[1:4], quat_from_axis_angle(np.stack([z] * 3), np.array([0.0, 0.25, 1.0])), atol=1e-12)
    held = hold_onto(np.array([1.0, 2.0]), np.array([[1.0], [2.0]]), np.array([0.5, 1.0, 1.9, 2.0, 3.0]))
    np.testing.assert_array_equal(held[:, 0], [np.nan, 1.0, 1.0, 2.0, 2.0])


# ------------------------------------------------------------------------------------------------ Xsens
def _golden_first_sample(golden: Path) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    name = None
    for line in golden.read_text().splitlines():
        if not line.strip():
            if out:
                return out
            continue
        if not line.startswith(" "):
            name = line.split("(")[0].rstrip(":")
            out[name] = []
        else:
            value = line.strip().split(":")[-1]
            try:
                out[name].append(float(value))
            except ValueError:
                pass
    return out


@pytest.mark.shared
def test_xsens_bin_decodes_as_the_golden_file_and_keeps_the_bytes(shared_dir):
    folder = shared_dir / "data" / "xsens" / "1"
    rec = load(str(folder / "output.bin"))
    golden = _golden_first_sample(folder / "output.golden")
    np.testing.assert_array_equal(rec.acc_m_s2[0], golden["Acceleration"])
    np.testing.assert_array_equal(rec.gyr_rad_s[0], golden["RateOfTurn"])
    assert rec.raw_bytes == (folder / "output.bin").read_bytes()
    np.testing.assert_array_equal(rec.q_body_from_sensor, MOUNTING_Z_UP)
    assert rec.rate_hz == 100.0
    np.testing.assert_allclose(np.diff(rec.t_s), 0.01, atol=1e-9)
    # the MTi's own EulerAngles (ENU) become a NED reference consistent with its accelerometer
    rows = rest_rows(rec, max_rate_rad_s=0.02)
    err = np.linalg.norm(gravity_from_ref(rec, rows) - rec.acc_m_s2[rows], axis=1)
    assert rows.size > 50 and np.median(err) < 0.2


def test_xsens_bin_sample_time_fine_wraps_and_orientation_converts(tmp_path):
    from bridge.xsens import mtdata2

    tick0 = (1 << 32) - 250  # wraps after 2.5 frames of 100 ticks
    q_enu = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.3)
    frames = b""
    for k in range(6):
        frames += mtdata2.encode_frame([
            (mtdata2.data_id("PacketCounter"), k),
            (mtdata2.data_id("SampleTimeFine"), (tick0 + 100 * k) % (1 << 32)),
            (mtdata2.data_id("Quaternion", "float64", "ENU"), tuple(q_enu)),
            (mtdata2.data_id("Acceleration", "float64"), (0.0, 0.0, G)),
            (mtdata2.data_id("RateOfTurn", "float64"), (0.01 * k, 0.0, 0.0)),
        ])
    frames += b"\x00garbage"
    (tmp_path / "s.bin").write_bytes(frames)
    rec = load(str(tmp_path / "s.bin"))
    np.testing.assert_allclose(rec.t_s, np.arange(6) * 0.01, atol=1e-12)
    np.testing.assert_allclose(rec.gyr_rad_s[:, 0], 0.01 * np.arange(6))
    assert np.isnan(rec.mag).all() and rec.meta["packet_counter_gaps"] == 0
    # yaw 0.3 rad about ENU up is yaw −0.3 rad about NED down, from north instead of east: a sensor
    # heading east-ish in ENU terms; check through a vector: sensor x in NED
    x_ned = quat_rotate(rec.ref_quat_wxyz[0], np.array([1.0, 0, 0]))
    np.testing.assert_allclose(x_ned, [np.sin(0.3), np.cos(0.3), 0.0], atol=1e-12)


def test_xsens_bin_without_imu_packets_names_the_fix(tmp_path):
    from bridge.xsens import mtdata2

    (tmp_path / "q.bin").write_bytes(mtdata2.encode_frame([(mtdata2.data_id("PacketCounter"), 1)]))
    with pytest.raises(RecordingError, match="configure the MTi to output"):
        load(str(tmp_path / "q.bin"))


# ------------------------------------------------------------------------------------------------ properties
@settings(max_examples=25, deadline=None)
@given(
    dt=hnp.arrays(np.float64, st.integers(2, 40), elements=st.floats(1e-4, 1.0)),
    seed=st.integers(0, 2**31 - 1),
    with_mag=st.booleans(),
    with_ref=st.booleans(),
)
def test_csv_round_trip_is_exact_for_any_recording(tmp_path_factory, dt, seed, with_mag, with_ref):
    rng = np.random.default_rng(seed)
    n = dt.shape[0]
    t = np.concatenate(([0.0], np.cumsum(dt[1:])))
    mag = rng.normal(size=(n, 3)) if with_mag else np.full((n, 3), np.nan)
    if with_mag:
        mag[rng.random(n) < 0.2] = np.nan  # a slower magnetometer: missing on some rows
    ref = rng.normal(size=(n, 4)) if with_ref else None
    if ref is not None:
        ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    rec = Recording(name="p", t_s=t, gyr_rad_s=rng.normal(size=(n, 3)), acc_m_s2=rng.normal(size=(n, 3)) * 1e3,
                    mag=mag, mag_unit="uT" if with_mag else "", q_body_from_sensor=MOUNTING_Z_UP,
                    ref_quat_wxyz=ref, movement=rng.random(n) < 0.5)
    path = tmp_path_factory.mktemp("csv") / "p.csv"
    write_csv(rec, path)
    back = load(str(path))
    for name in ("t_s", "gyr_rad_s", "acc_m_s2", "movement"):
        np.testing.assert_array_equal(getattr(back, name), getattr(rec, name), err_msg=name)
    if with_mag and rec.has_mag:
        np.testing.assert_array_equal(back.mag, rec.mag)
    if with_ref:
        np.testing.assert_array_equal(back.ref_quat_wxyz, rec.ref_quat_wxyz)
    np.testing.assert_allclose(back.q_body_from_sensor, MOUNTING_Z_UP, atol=1e-15)


def test_slice_restarts_time_and_keeps_streams_aligned(fixtures_dir):
    rec = load(str(fixtures_dir / BROAD_NPZ))
    part = rec.slice(1.0, 2.0)
    i0 = int(np.searchsorted(rec.t_s, 1.0))
    assert part.t_s[0] == 0.0 and part.meta["t0_s"] == pytest.approx(rec.t_s[i0])
    np.testing.assert_array_equal(part.gyr_rad_s, rec.gyr_rad_s[i0:i0 + len(part)])
    np.testing.assert_array_equal(part.movement, rec.movement[i0:i0 + len(part)])
    with pytest.raises(RecordingError, match="fewer than 2 samples"):
        rec.slice(100.0, 200.0)


def _ulog_without(src: Path, dst: Path, topic: str) -> None:
    from pyulog import ULog

    ulog = ULog(str(src))
    ulog._data_list = [d for d in ulog.data_list if d.name != topic]
    ulog.write_ulog(str(dst))


def test_ulog_without_attitude_has_no_reference(fixtures_dir, tmp_path):
    _ulog_without(fixtures_dir / "ulog/sample_excerpt.ulg", tmp_path / "noatt.ulg", "vehicle_attitude")
    rec = load(str(tmp_path / "noatt.ulg"))
    assert rec.ref_quat_wxyz is None and len(rec) == 1491


def test_ulog_without_imu_topic_names_the_fix(fixtures_dir, tmp_path):
    _ulog_without(fixtures_dir / "ulog/sample_excerpt.ulg", tmp_path / "noimu.ulg", "sensor_combined")
    with pytest.raises(RecordingError, match="no sensor_combined topic.*vehicle_attitude"):
        load(str(tmp_path / "noimu.ulg"))


def test_truncated_or_foreign_file_is_reported(tmp_path):
    (tmp_path / "x.ulg").write_bytes(b"not a ulog at all")
    with pytest.raises(RecordingError, match=r"x\.ulg"):
        load(str(tmp_path / "x.ulg"))
    (tmp_path / "x.hdf5").write_bytes(b"garbage")
    with pytest.raises(RecordingError, match="cannot read as a BROAD .hdf5"):
        load(str(tmp_path / "x.hdf5"))


def test_slice_of_an_xsens_stream_keeps_the_bytes_of_its_window(tmp_path):
    from bridge.xsens import mtdata2

    frames = []
    for k in range(20):
        frames.append(mtdata2.encode_frame([
            (mtdata2.data_id("PacketCounter"), k),
            (mtdata2.data_id("SampleTimeFine"), 1000 + 100 * k),
            (mtdata2.data_id("Acceleration"), (0.0, 0.0, G)),
            (mtdata2.data_id("RateOfTurn"), (0.001 * k, 0.0, 0.0)),
        ]))
        if k % 5 == 0:  # a frame without IMU data in between (as GNSS frames are)
            frames.append(mtdata2.encode_frame([(mtdata2.data_id("PacketCounter"), 999)]))
    (tmp_path / "s.bin").write_bytes(b"".join(frames))
    rec = load(str(tmp_path / "s.bin"))
    part = rec.slice(0.05, 0.10)  # samples 5..9
    assert len(part) == 5
    again_path = tmp_path / "part.bin"
    again_path.write_bytes(part.raw_bytes)
    again = load(str(again_path))
    np.testing.assert_array_equal(again.gyr_rad_s, part.gyr_rad_s)
    np.testing.assert_array_equal(again.meta["packet_counter"], np.arange(5, 10))
    np.testing.assert_array_equal(part.meta["packet_counter"], np.arange(5, 10))


def test_broad_mat_v73_is_read_through_hdf5(fixtures_dir, tmp_path):
    import h5py

    a = load(str(fixtures_dir / BROAD_NPZ))
    path = tmp_path / "v73.mat"
    with np.load(fixtures_dir / BROAD_NPZ) as d, h5py.File(path, "w", userblock_size=512) as f:
        for k in ("imu_gyr", "imu_acc", "imu_mag", "opt_quat", "movement"):
            f.create_dataset(k, data=np.asarray(d[k], dtype=np.float64).reshape(len(a), -1).T)  # column-major
        f.create_dataset("sampling_rate", data=np.array([[float(d["sampling_rate"])]]))
        info = f.create_dataset("info", data=np.frombuffer(b"BROAD v7.3", dtype=np.uint8).astype(np.uint16)[:, None])
        info.attrs["MATLAB_class"] = np.bytes_(b"char")
    with open(path, "r+b") as fh:  # MATLAB's 128-byte text header in the user block
        fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Dec 14 2026 HDF5 schema 1.00 .".ljust(116)
                 + b"\x00" * 8 + b"\x00\x02IM")
    b = load(str(path))
    for name in ("gyr_rad_s", "acc_m_s2", "mag", "ref_quat_wxyz", "movement"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert b.meta["info"] == "BROAD v7.3"


def test_xsens_legacy_mtdata_decoded_with_the_configuration_in_the_stream(tmp_path):
    from bridge.xsens import codec, legacy
    from bridge.xsens.messages import CONFIGURATION

    mode = legacy.MODE_CALIBRATED | legacy.MODE_ORIENTATION | legacy.MODE_STATUS
    settings = legacy.SETTINGS_SAMPLE_COUNTER  # quaternion, float32, legacy earth frame (X north, Y west, Z up)
    fmt = legacy.LegacyFormat(mode, settings)
    period = legacy.period_ticks(100.0)
    stream = codec.encode(CONFIGURATION, legacy.encode_configuration(0x00500123, period, mode, settings,
                                                                     fmt.data_length))
    q_nwu = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.4)  # 0.4 rad left of north, about up
    for k in range(6):
        stream += fmt.encode_frame({
            "Acceleration": (0.0, 0.0, G), "RateOfTurn": (0.0, 0.0, 0.1 * k), "MagneticField": (0.5, 0.0, -0.8),
            "Quaternion": tuple(q_nwu), "StatusByte": 1, "PacketCounter": (65533 + k) % 65536,
        })
    (tmp_path / "legacy.bin").write_bytes(stream)
    rec = load(str(tmp_path / "legacy.bin"))
    assert rec.meta["message"] == "MTData" and rec.meta["time_source"].startswith("sample counter")
    np.testing.assert_allclose(rec.t_s, np.arange(6) * period / 115200.0, atol=1e-12)  # across the u16 wrap
    np.testing.assert_allclose(rec.gyr_rad_s[:, 2], 0.1 * np.arange(6), rtol=1e-6)
    assert rec.meta["packet_counter_gaps"] == 0
    # NWU yaw +0.4 (towards west) is NED yaw −0.4: the sensor's x points north-west
    x_ned = quat_rotate(rec.ref_quat_wxyz[0], np.array([1.0, 0, 0]))
    np.testing.assert_allclose(x_ned, [np.cos(0.4), -np.sin(0.4), 0.0], atol=1e-6)


def test_xsens_legacy_without_configuration_names_the_fix(tmp_path):
    from bridge.xsens import legacy

    fmt = legacy.LegacyFormat(legacy.IMU_OUTPUT_MODE, legacy.IMU_OUTPUT_SETTINGS)
    frame = fmt.encode_frame({"Acceleration": (0, 0, G), "RateOfTurn": (0, 0, 0), "MagneticField": (1, 0, 0),
                              "StatusByte": 0, "PacketCounter": 1})
    (tmp_path / "l.bin").write_bytes(frame * 3)
    with pytest.raises(RecordingError, match="no Configuration .* record from the daemon's start"):
        load(str(tmp_path / "l.bin"))


def test_xsens_device_restart_keeps_time_increasing(tmp_path):
    from bridge.xsens import mtdata2

    stf = [5000, 5100, 5200, 10, 110]  # the clock starts again after the third frame
    stream = b"".join(mtdata2.encode_frame([
        (mtdata2.data_id("SampleTimeFine"), s), (mtdata2.data_id("Acceleration"), (0.0, 0.0, G)),
        (mtdata2.data_id("RateOfTurn"), (0.0, 0.0, 0.0)),
    ]) for s in stf)
    (tmp_path / "r.bin").write_bytes(stream)
    rec = load(str(tmp_path / "r.bin"))
    np.testing.assert_allclose(rec.t_s, [0.0, 0.01, 0.02, 0.03, 0.04], atol=1e-12)
