"""ArduPilot DataFlash (.BIN) logs, read through pymavlink's DFReader.

The fixture carries the 6 s of real PX4 flight of ``tests/fixtures/ulog/sample_excerpt.ulg`` written as
ArduPilot records (``tests/fixtures/dataflash/make_fixtures.py``): the two loaders, through two readers
(pyulog, DFReader), must give the same IMU, magnetometer and attitude sample by sample.
"""
from __future__ import annotations

import logging

import numpy as np
import pytest

from estimators.rotations import quat_angle
from sitl.loaders import RecordingError, load
from sitl.loaders.dataflash import is_dataflash, load_dataflash


@pytest.fixture(scope="module")
def both(fixtures_dir):
    return (load(str(fixtures_dir / "dataflash" / "px4_sample_excerpt.BIN")),
            load(str(fixtures_dir / "ulog" / "sample_excerpt.ulg")))


def test_the_fixture_is_small_and_recognised_by_its_first_record(fixtures_dir):
    path = fixtures_dir / "dataflash" / "px4_sample_excerpt.BIN"
    assert path.stat().st_size < 200_000
    assert is_dataflash(path)
    assert not is_dataflash(fixtures_dir / "ulog" / "sample_excerpt.ulg")


def test_imu_is_frd_body_in_si_units_as_the_same_flight_from_the_ulog(both):
    bin_rec, ulg = both
    assert bin_rec.meta["format"] == "dataflash" and len(bin_rec) == len(ulg) == 1491
    np.testing.assert_allclose(bin_rec.t_s, ulg.t_s, atol=1e-6)
    assert bin_rec.meta["t0_s"] == pytest.approx(ulg.meta["t0_s"], abs=1e-6)
    np.testing.assert_allclose(bin_rec.gyr_rad_s, ulg.gyr_rad_s, atol=1e-6)  # float32 in both formats
    np.testing.assert_allclose(bin_rec.acc_m_s2, ulg.acc_m_s2, atol=1e-5)
    np.testing.assert_array_equal(bin_rec.q_body_from_sensor, [1.0, 0.0, 0.0, 0.0])
    # a multicopter hovering: the specific force points up, i.e. negative along FRD's z
    assert np.mean(bin_rec.acc_m_s2[:, 2]) == pytest.approx(-9.8, abs=0.3)


def test_mag_milligauss_becomes_gauss_held_between_its_samples(both):
    bin_rec, ulg = both
    assert bin_rec.mag_unit == "gauss"
    # MAG is logged at every 4th IMU sample (int16 milligauss): equal there within the rounding, held between
    np.testing.assert_allclose(bin_rec.mag[::4], ulg.mag[::4], atol=0.5e-3 + 1e-9)
    np.testing.assert_array_equal(bin_rec.mag[1::4][:100], bin_rec.mag[0::4][:100])


def test_att_euler_degrees_become_the_ned_from_frd_reference(both):
    bin_rec, ulg = both
    ok = np.isfinite(bin_rec.ref_quat_wxyz[:, 0]) & np.isfinite(ulg.ref_quat_wxyz[:, 0])
    assert ok.sum() > 1400
    err_deg = np.degrees(quat_angle(bin_rec.ref_quat_wxyz[ok], ulg.ref_quat_wxyz[ok]))
    assert err_deg.max() < 0.01


def test_a_truncated_log_says_how_much_was_read_and_that_the_tail_was_cut(fixtures_dir, tmp_path, caplog):
    data = (fixtures_dir / "dataflash" / "px4_sample_excerpt.BIN").read_bytes()
    cut = tmp_path / "cut.BIN"
    cut.write_bytes(data[: len(data) // 2 + 7])  # mid-record
    with caplog.at_level(logging.WARNING, logger="sitl.loaders.dataflash"):
        rec = load(str(cut))
    whole = load_dataflash(fixtures_dir / "dataflash" / "px4_sample_excerpt.BIN")
    assert 0.4 * len(whole) < len(rec) < 0.6 * len(whole)
    np.testing.assert_array_equal(rec.gyr_rad_s, whole.gyr_rad_s[: len(rec)])
    note = rec.meta["truncated"]
    assert note is not None and f"of {len(data) // 2 + 7} bytes" in note and "the tail was cut" in note
    assert rec.meta["bytes_read"] < rec.meta["bytes_total"] == len(data) // 2 + 7
    assert any("the tail was cut" in r.getMessage() for r in caplog.records)
    assert whole.meta["truncated"] is None


def test_a_log_without_imu_records_names_the_fix(fixtures_dir, tmp_path):
    data = (fixtures_dir / "dataflash" / "px4_sample_excerpt.BIN").read_bytes()
    head = tmp_path / "head.BIN"
    head.write_bytes(data[:400])  # the FMT records and at most a few IMU ones
    with pytest.raises(RecordingError, match="LOG_BITMASK"):
        load(str(head))


def test_an_xsens_bin_is_still_read_as_an_xsens_stream(fixtures_dir):
    xsens_bins = sorted((fixtures_dir / "xsens").rglob("*.bin"))
    assert xsens_bins, "the Xsens fixtures are missing"
    assert not any(is_dataflash(p) for p in xsens_bins)
