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

import struct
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


def write_arrays(path: Path, arrays: dict) -> None:
    """The file ``np.savez(path, **arrays)`` writes (a zip of ``.npy`` members, stored, format 1.0 headers), each
    array written from its own memory.

    ``np.savez`` copies every array through ``tobytes`` on its way into the zip (for ``acf-bridge replay`` of a
    million samples, 88 MB of fresh memory, whose first touch is dear on this virtual machine); here a contiguous
    array goes to the file as it is, and a strided one (a column block of the estimator's output) a block of
    rows at a time. zipfile still computes each member's CRC-32, so ``np.load`` checks what it reads."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as z:
        for name, value in arrays.items():
            a = np.asanyarray(value)
            if a.dtype.hasobject:
                raise TypeError(f"write_arrays: {name!r} holds Python objects; give numbers or text")
            with z.open(f"{name}.npy", "w", force_zip64=True) as f:
                np.lib.format.write_array_header_1_0(f, np.lib.format.header_data_from_array_1_0(a))
                if a.flags.c_contiguous:
                    f.write(_bytes_of(a))
                else:
                    for start in range(0, a.shape[0], WRITE_BLOCK_ROWS):
                        f.write(_bytes_of(np.ascontiguousarray(a[start:start + WRITE_BLOCK_ROWS])))


def _bytes_of(a: np.ndarray) -> memoryview:
    """The bytes of a C-contiguous array, without a copy."""
    return memoryview(a.reshape(-1).view(np.uint8))
