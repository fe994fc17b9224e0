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
import itertools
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
    rows at a time through one buffer. Each member's CRC-32 is computed on the way, with fastcrc (zipfile's
    zlib CRC was half of this write's CPU time, 0.07 s of 88 MB), so that ``np.load`` checks what it reads."""
    entries = []
    with open(path, "wb") as f:
        for name, value in arrays.items():
            a = np.asanyarray(value)
            if a.dtype.hasobject:
                raise TypeError(f"write_arrays: {name!r} holds Python objects; give numbers or text")
            header = io.BytesIO()
            np.lib.format.write_array_header_1_0(header, np.lib.format.header_data_from_array_1_0(a))
            # chained lazily: a block's buffer is the next block's, so each is written before the next is made
            chunks = itertools.chain([header.getvalue()], _blocks(a))
            entries.append(_write_member(f, f"{name}.npy".encode("ascii"), chunks))
        _write_directory(f, entries)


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


def _local_header(name: bytes, crc: int, size: int, when: tuple[int, int]) -> bytes:
    """A stored member's local header with the zip64 extra field (sizes in it, 0xFFFFFFFF in the fixed fields)."""
    extra = struct.pack("<HHQQ", 1, 16, size, size)
    return _LOCAL_HEADER.pack(_LOCAL_MAGIC, _ZIP64_VERSION, 0, zipfile.ZIP_STORED, when[0], when[1], crc,
                              0xFFFFFFFF, 0xFFFFFFFF, len(name), len(extra)) + name + extra


def _write_member(f, name: bytes, chunks) -> tuple:
    """One stored member: its local header, its bytes, the header again with the CRC and size now known."""
    offset, when = f.tell(), _dos_time()
    f.write(_local_header(name, 0, 0, when))
    crc, size = 0, 0
    for chunk in chunks:
        crc = _crc32(chunk, crc)
        size += len(chunk) if isinstance(chunk, bytes) else chunk.nbytes
        f.write(chunk)
    end = f.tell()
    f.seek(offset)
    f.write(_local_header(name, crc, size, when))
    f.seek(end)
    return name, crc, size, offset, when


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
