"""Named arrays of an ``.npz`` file, read straight from the file where it allows it.

An ``.npz`` is a zip archive of ``.npy`` files. ``np.load`` reads a member through ``zipfile``: the bytes are copied
through Python in chunks and checked against the member's CRC-32 on the way (measured on a one-million-sample
BROAD-format recording: 0.18–0.27 s of CPU for the 72 MB of gyro, accelerometer and field). A member *stored*
uncompressed (``np.savez``; BROAD's files in ../shared are) is a plain ``.npy`` at a known offset of the file, so
here it is read with one ``np.fromfile`` into its final array (0.04–0.12 s for the same 72 MB; numpy reads it
without the GIL, so a thread can load while another imports). The CRC is not checked on that path; a member
shorter than its header says (a cut or damaged file) is refused with the fix. A compressed member, or an ``.npy``
header this reader does not know, goes through ``np.load`` as before.

Only the members asked for are read: a replay that does not score never reads the reference.
"""
from __future__ import annotations

import io
import os
import struct
import time
import zipfile
from pathlib import Path
from typing import Iterable

import numpy as np

from sitl.recording import RecordingError

_LOCAL_HEADER = struct.Struct("<4sHHHHHIIIHH")  # zip local file header: 30 bytes, APPNOTE 4.3.7
_LOCAL_MAGIC = b"PK\x03\x04"


def members(path: Path) -> list[str]:
    """The array names in ``path`` (member names without ``.npy``)."""
    with zipfile.ZipFile(path) as z:
        return [n[:-4] if n.endswith(".npy") else n for n in z.namelist()]


def read_arrays(path: Path, names: Iterable[str]) -> dict[str, np.ndarray]:
    """The arrays ``names`` of the ``.npz`` at ``path`` (names missing from the file are left out)."""
    out: dict[str, np.ndarray] = {}
    with open(path, "rb") as f, zipfile.ZipFile(f) as z:
        infos = {i.filename: i for i in z.infolist()}
        fallback = []
        for name in names:
            info = infos.get(f"{name}.npy")
            if info is None:
                continue
            arr = _read_stored(f, info, path) if info.compress_type == zipfile.ZIP_STORED else None
            if arr is None:
                fallback.append(name)
            else:
                out[name] = arr
    if fallback:
        with np.load(path, allow_pickle=False) as data:
            for name in fallback:
                out[name] = data[name]
    return out


def _read_stored(f, info: zipfile.ZipInfo, path: Path) -> np.ndarray | None:
    """One stored member read in place, or None when its header is not a plain ``.npy`` this reader knows."""
    f.seek(info.header_offset)
    head = f.read(_LOCAL_HEADER.size)
    if len(head) != _LOCAL_HEADER.size or head[:4] != _LOCAL_MAGIC:
        return None
    *_, name_len, extra_len = _LOCAL_HEADER.unpack(head)
    start = info.header_offset + _LOCAL_HEADER.size + name_len + extra_len
    f.seek(start)
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            return None
    except ValueError:
        return None
    if dtype.hasobject:
        return None  # pickled objects: np.load refuses them with its own message
    count = int(np.prod(shape, dtype=np.int64))
    data_bytes = info.file_size - (f.tell() - start)
    if data_bytes != count * dtype.itemsize:
        return None  # not what the header says: let np.load judge it
    arr = np.fromfile(f, dtype=dtype, count=count)
    if arr.size != count:
        raise RecordingError(f"{path}: member {info.filename!r} is cut short ({arr.size * dtype.itemsize} of "
                             f"{count * dtype.itemsize} bytes); the file is incomplete: copy it again in full")
    return arr.reshape(shape, order="F" if fortran else "C")


WRITE_BLOCK_ROWS = 65536  # rows of a non-contiguous array made contiguous at a time while writing
_ZIP64_LIMIT = (1 << 31) - 1  # zipfile's: beyond it, sizes and offsets go into the zip64 extra field
_ZIP64_VERSION = 45           # the version needed to extract a zip64 member (APPNOTE 4.4.3)
_CENTRAL = struct.Struct("<4s4B4HL2L5H2L")  # central directory file header, APPNOTE 4.3.12
_END = struct.Struct("<4s4H2LH")             # end of central directory record, 4.3.16
_END64 = struct.Struct("<4sqhhllqqqq")       # zip64 end of central directory record, 4.3.14
_END64_LOCATOR = struct.Struct("<4slql")     # its locator, 4.3.15

try:  # CRC-32 (ISO-HDLC, zlib's) in native code: five times zlib's speed here, 0.07 s less per million samples
    from fastcrc.crc32 import iso_hdlc as _crc32
except ImportError:  # pragma: no cover - fastcrc is a dependency; zlib's is the same checksum
    from zlib import crc32 as _crc32


def write_arrays(path: Path, arrays: dict) -> None:
    """The file ``np.savez(path, **arrays)`` writes (a zip of ``.npy`` members, stored, format 1.0 headers, the
    layout of zipfile's ``open(name, "w", force_zip64=True)``), each array written from its own memory.

    ``np.savez`` copies every array through ``tobytes`` on its way into the zip (for ``acf-bridge replay`` of a
    million samples, 88 MB of fresh memory, whose first touch is dear on this virtual machine); here a contiguous
    array goes to the file as it is, and a strided one (a column block of the estimator's output) a block of
    rows at a time through one buffer (``NpzWriter``)."""
    arrays = {name: np.asanyarray(value) for name, value in arrays.items()}
    with NpzWriter(path, {name: (a.shape, a.dtype) for name, a in arrays.items()}) as out:
        for name, a in arrays.items():
            out.write(name, a)


class NpzWriter:
    """An ``np.savez`` file (``write_arrays``'s layout) whose members are declared first, by shape and dtype, and
    then filled row block by row block, in order, as they are computed: ``acf-bridge replay`` writes the output of
    each chunk of samples while the estimator runs the next (sitl/replay.py).

    Every member's place in the file follows from the shapes, so each block goes straight to its offset
    (``os.pwrite``: no seek, and the GIL released for the copy into the page cache). Each member's CRC-32 is
    computed on the way, with fastcrc (zipfile's zlib CRC was half of this write's CPU time, 0.07 s of 88 MB), in
    row order, so that ``np.load`` checks what it reads; ``close`` writes the CRCs into the local headers and the
    central directory after the last member. A member left incomplete at ``close`` is an error, not a short file.

        with NpzWriter(path, {"t_s": ((n,), np.float64), "quat_wxyz": ((n, 4), np.float64)}) as out:
            out.write("t_s", t_s)
            for block in blocks: out.write("quat_wxyz", block)
    """

    def __init__(self, path: Path, members: dict) -> None:
        # An existing file is written over in place and cut to the new length at ``close``, not truncated first:
        # truncating a just-written 88 MB output (a replay run again into the same file) took 0.06–0.07 s here,
        # and writing into its cached pages is faster than into new ones (0.025–0.047 s against 0.047–0.072 s).
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o666)
        self._when = _dos_time()
        self._members: dict[str, _Member] = {}
        offset = 0
        for name, (shape, dtype) in members.items():
            dtype = np.dtype(dtype)
            if dtype.hasobject:
                os.close(self._fd)
                raise TypeError(f"NpzWriter: {name!r} holds Python objects; give numbers or text")
            header = io.BytesIO()
            np.lib.format.write_array_header_1_0(header, {"descr": np.lib.format.dtype_to_descr(dtype),
                                                          "fortran_order": False, "shape": tuple(shape)})
            m = _Member(f"{name}.npy".encode("ascii"), tuple(shape), dtype, offset, header.getvalue())
            os.pwrite(self._fd, _local_header(m.zip_name, 0, m.size, self._when), offset)
            m.crc = _crc32(m.npy_header, 0)
            os.pwrite(self._fd, m.npy_header, m.data_offset - len(m.npy_header))
            self._members[name] = m
            offset = m.data_offset + m.data_bytes
        self._end = offset

    def write(self, name: str, block: np.ndarray) -> None:
        """The next rows of member ``name`` (its first axis; a 0-d member in one write), in order."""
        m = self._members[name]
        a = np.asanyarray(block)
        if a.dtype != m.dtype or a.shape[1:] != m.shape[1:] or a.ndim != len(m.shape):
            raise ValueError(f"NpzWriter: {name!r} takes blocks of {m.dtype} (rows, {m.shape[1:]}), got {a.dtype} "
                             f"{a.shape}")
        for part in _blocks(a):
            if m.written + part.nbytes > m.data_bytes:
                raise ValueError(f"NpzWriter: more rows for {name!r} than its declared shape {m.shape}")
            m.crc = _crc32(part, m.crc)
            os.pwrite(self._fd, part, m.data_offset + m.written)
            m.written += part.nbytes

    def close(self) -> None:
        """The CRCs into the local headers, the central directory after the members; the file closed."""
        if self._fd < 0:
            return
        try:
            short = [n for n, m in self._members.items() if m.written != m.data_bytes]
            if short:
                os.ftruncate(self._fd, 0)  # no file that looks whole: neither the old one nor a cut new one
                raise ValueError(f"NpzWriter: member(s) {short} not filled to their declared shape: the file would "
                                 "be cut short")
            for m in self._members.values():
                os.pwrite(self._fd, _local_header(m.zip_name, m.crc, m.size, self._when), m.offset)
            with os.fdopen(os.dup(self._fd), "wb") as f:
                f.seek(self._end)
                _write_directory(f, [(m.zip_name, m.crc, m.size, m.offset, self._when)
                                     for m in self._members.values()])
                end = f.tell()
            os.ftruncate(self._fd, end)  # what an older, longer file had beyond this one
        finally:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> "NpzWriter":
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if kind is None:
            self.close()
        else:  # an error while filling: the file is emptied (no mix of old and new bytes), the error goes on
            try:
                os.ftruncate(self._fd, 0)
            finally:
                os.close(self._fd)
                self._fd = -1


class _Member:
    """One declared member of an ``NpzWriter``: where it sits and how far it is written."""

    __slots__ = ("zip_name", "shape", "dtype", "offset", "npy_header", "data_offset", "data_bytes", "size",
                 "written", "crc")

    def __init__(self, zip_name: bytes, shape: tuple, dtype: np.dtype, offset: int, npy_header: bytes) -> None:
        self.zip_name, self.shape, self.dtype, self.offset, self.npy_header = zip_name, shape, dtype, offset, npy_header
        local = _LOCAL_HEADER.size + len(zip_name) + _ZIP64_EXTRA_SIZE
        self.data_offset = offset + local + len(npy_header)
        self.data_bytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        self.size = len(npy_header) + self.data_bytes  # the member's bytes: the .npy header and the data
        self.written = 0
        self.crc = 0


def _blocks(a: np.ndarray):
    """The bytes of ``a`` in C order: itself when contiguous, else blocks of rows copied into one buffer (each block
    is consumed before the next is made)."""
    if a.flags.c_contiguous:
        yield _bytes_of(a)
        return
    buf = np.empty((min(WRITE_BLOCK_ROWS, a.shape[0]),) + a.shape[1:], dtype=a.dtype)
    for start in range(0, a.shape[0], WRITE_BLOCK_ROWS):
        part = a[start:start + WRITE_BLOCK_ROWS]
        block = buf[:part.shape[0]]
        np.copyto(block, part)
        yield _bytes_of(block)


def _dos_time() -> tuple[int, int]:
    t = time.localtime()
    return t.tm_hour << 11 | t.tm_min << 5 | t.tm_sec // 2, (t.tm_year - 1980) << 9 | t.tm_mon << 5 | t.tm_mday


_ZIP64_EXTRA_SIZE = 20  # the local header's zip64 extra field: tag, size, and the two 8-byte sizes


def _local_header(name: bytes, crc: int, size: int, when: tuple[int, int]) -> bytes:
    """A stored member's local header with the zip64 extra field (sizes in it, 0xFFFFFFFF in the fixed fields)."""
    extra = struct.pack("<HHQQ", 1, 16, size, size)
    return _LOCAL_HEADER.pack(_LOCAL_MAGIC, _ZIP64_VERSION, 0, zipfile.ZIP_STORED, when[0], when[1], crc,
                              0xFFFFFFFF, 0xFFFFFFFF, len(name), len(extra)) + name + extra


def _write_directory(f, entries: list[tuple]) -> None:
    """The central directory and its end records, as zipfile writes them (zip64 fields only where needed)."""
    start = f.tell()
    for name, crc, size, offset, when in entries:
        extra_values = ([size, size] if size > _ZIP64_LIMIT else []) + ([offset] if offset > _ZIP64_LIMIT else [])
        extra = struct.pack("<HH" + "Q" * len(extra_values), 1, 8 * len(extra_values), *extra_values) \
            if extra_values else b""
        stored_size = 0xFFFFFFFF if size > _ZIP64_LIMIT else size
        f.write(_CENTRAL.pack(b"PK\x01\x02", _ZIP64_VERSION, 3, _ZIP64_VERSION, 0, 0, zipfile.ZIP_STORED, when[0],
                              when[1], crc, stored_size, stored_size, len(name), len(extra), 0, 0, 0, 0o600 << 16,
                              0xFFFFFFFF if offset > _ZIP64_LIMIT else offset) + name + extra)
    end = f.tell()
    count, dir_size = len(entries), end - start
    if count > 0xFFFF or start > _ZIP64_LIMIT or dir_size > _ZIP64_LIMIT:
        f.write(_END64.pack(b"PK\x06\x06", 44, _ZIP64_VERSION, _ZIP64_VERSION, 0, 0, count, count, dir_size, start))
        f.write(_END64_LOCATOR.pack(b"PK\x06\x07", 0, end, 1))
        count, dir_size, start = min(count, 0xFFFF), min(dir_size, 0xFFFFFFFF), min(start, 0xFFFFFFFF)
    f.write(_END.pack(b"PK\x05\x06", 0, 0, count, count, dir_size, start, 0))


def _bytes_of(a: np.ndarray) -> memoryview:
    """The bytes of a C-contiguous array, without a copy."""
    return memoryview(a.reshape(-1).view(np.uint8))
