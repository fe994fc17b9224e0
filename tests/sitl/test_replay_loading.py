"""How ``acf-bridge replay`` reads its input: the .npz reader (sitl/loaders/npz.py) and the load without the reference."""
from __future__ import annotations

import numpy as np
import pytest

from sitl.loaders import load, npz
from sitl.recording import RecordingError


def test_npz_reader_gives_what_np_load_gives_for_stored_compressed_and_fortran_members(tmp_path):
    rng = np.random.default_rng(3)
    arrays = {"rows": rng.normal(size=(500, 3)), "fortran": np.asfortranarray(rng.normal(size=(40, 4))),
              "flags": rng.random(500) > 0.5, "scalar": np.float64(285.714), "text": np.array("a trial")}
    stored, deflated = tmp_path / "stored.npz", tmp_path / "deflated.npz"
    np.savez(stored, **arrays)
    np.savez_compressed(deflated, **arrays)
    for path in (stored, deflated):
        got = npz.read_arrays(path, [*arrays, "absent"])
        assert sorted(got) == sorted(arrays)
        with np.load(path) as want:
            for name in arrays:
                assert got[name].dtype == want[name].dtype and got[name].shape == want[name].shape
                assert np.array_equal(got[name], want[name]), (path.name, name)


def test_a_cut_npz_is_refused_with_the_fix(tmp_path, fixtures_dir):
    whole = (fixtures_dir / "broad" / "07_excerpt.npz").read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(whole[: len(whole) // 2])
    with pytest.raises(RecordingError, match="copy it again in full"):
        load(str(cut))


def test_without_the_reference_the_imu_is_the_same_and_the_reference_is_only_named(fixtures_dir):
    path = str(fixtures_dir / "broad" / "07_excerpt.npz")
    full, lean = load(path), load(path, reference=False)
    assert full.ref_quat_wxyz is not None and full.movement is not None
    assert lean.ref_quat_wxyz is None and lean.movement is None and lean.meta["reference_not_loaded"]
    for name in ("t_s", "gyr_rad_s", "acc_m_s2", "mag", "q_body_from_sensor"):
        assert np.array_equal(getattr(full, name), getattr(lean, name)), name


def test_npz_writer_gives_np_savez_file_contents_without_copying_first(tmp_path):
    rng = np.random.default_rng(4)
    block = rng.normal(size=(70000, 10))  # more rows than one write block, columns strided like the output's
    arrays = {"t_s": np.arange(70000) / 285.7, "euler": block[:, 4:7], "q": np.array([0.0, 1.0, 0.0, 0.0]),
              "info": np.array('{"estimator": "acf-plus"}'), "flags": rng.random(9) > 0.5}
    ours, theirs = tmp_path / "ours.npz", tmp_path / "theirs.npz"
    ours.write_bytes(b"an older, longer output " * 100000)  # written over in place, then cut to length
    npz.write_arrays(ours, arrays)
    np.savez(theirs, **arrays)
    with np.load(ours) as a, np.load(theirs) as b:
        assert a.files == b.files
        for name in a.files:
            assert a[name].dtype == b[name].dtype and np.array_equal(a[name], b[name]), name
    assert ours.stat().st_size == theirs.stat().st_size  # stored, not deflated, the same headers


def test_body_samples_in_place_rotate_the_recordings_own_arrays_to_the_same_values(fixtures_dir):
    from sitl.run_estimator import body_samples

    path = str(fixtures_dir / "broad" / "07_excerpt.npz")
    copied = body_samples(load(path, reference=False))
    rec = load(path, reference=False)
    rotated = body_samples(rec, in_place=True)
    assert rotated.gyr_rad_s is rec.gyr_rad_s and rotated.mag is rec.mag
    for name in ("gyr_rad_s", "acc_m_s2", "mag", "dt_s"):
        assert np.array_equal(getattr(copied, name), getattr(rotated, name), equal_nan=True), name


def test_npz_writer_beyond_zip64_limits_is_read_back_by_zipfile_and_numpy(tmp_path, monkeypatch):
    """Sizes and offsets past the 32-bit fields (a replay of tens of millions of samples) go into zip64 fields as
    zipfile writes them: the limit is lowered here so that a small file takes that path."""
    import zipfile

    monkeypatch.setattr(npz, "_ZIP64_LIMIT", 1000)
    rng = np.random.default_rng(5)
    arrays = {"big": rng.normal(size=(300, 4)), "strided": rng.normal(size=(500, 10))[:, 4:7], "t": np.arange(3.0)}
    path = tmp_path / "zip64.npz"
    npz.write_arrays(path, arrays)
    with zipfile.ZipFile(path) as z:
        assert z.testzip() is None  # every member's CRC-32 checks
        assert [i.filename for i in z.infolist()] == ["big.npy", "strided.npy", "t.npy"]
    with np.load(path) as d:
        for name, a in arrays.items():
            assert np.array_equal(d[name], a), name


def test_npz_writer_refuses_a_member_left_short_and_leaves_no_old_bytes(tmp_path):
    path = tmp_path / "out.npz"
    npz.write_arrays(path, {"a": np.arange(10.0)})  # a whole older file at the same path
    with pytest.raises(ValueError, match="not filled"):
        with npz.NpzWriter(path, {"a": ((10,), np.float64)}) as out:
            out.write("a", np.arange(5.0))
    assert path.stat().st_size == 0  # neither the old file nor a cut new one that looks whole
