"""``--record DIR``: the raw byte stream from the MTi and the estimates, written as they happen.

Two kinds of file, each rotated by size and numbered within a session (a session = one daemon start,
named by its UTC start time):

- ``SESSION-NNN.bin``: the bytes exactly as read from the serial port (replayable with
  ``acf-bridge replay FILE.bin`` or ``acf-bridge emulate``);
- ``SESSION-NNN.csv``: one line per sample: device time, receive time, packet counter, gap, the attitude
  quaternion (NED from FRD), roll/pitch/yaw, body rates;
- ``SESSION-NNN.tlog``: every MAVLink frame the daemon sent, as ground stations write telemetry logs
  (QGroundControl's and MAVProxy's format): per frame an 8-byte big-endian time stamp (µs since the Unix
  epoch, when it was sent) followed by the frame's bytes as they went out (signed when signing is on). Open it
  with pymavlink (``mavutil.mavlink_connection("X.tlog")``, ``mavlogdump.py X.tlog``) or MAVExplorer. With
  several ``--mavlink`` links each frame is logged once per link it went out on; the link (0–3, the link's
  position in the configuration, modulo 4) is in the time stamp's two low bits, which pymavlink reads back as
  ``_link`` (the frames of each link carry their own sequence numbers).

Crash safety: every write goes to the kernel at once (unbuffered ``os.write``), so a killed daemon loses
nothing it had written; ``fdatasync`` runs at least once a second (``sync_interval_s``), so a power loss
costs at most the last second. A new file starts with a header written and synced before any data. The
oldest files are deleted beyond ``max_files`` of each kind.
"""
from __future__ import annotations

import logging
import os
import threading
import struct
import time
from pathlib import Path

log = logging.getLogger(__name__)

TLOG_STAMP = struct.Struct(">Q")  # µs since the Unix epoch, big-endian, before every frame
CSV_HEADER = ("t_s,time_boot_ms,packet_counter,gap,qw,qx,qy,qz,roll_rad,pitch_rad,yaw_rad,"
              "p_rad_s,q_rad_s,r_rad_s\n")


class _RotatingFile:
    def __init__(self, directory: Path, session: str, suffix: str, max_bytes: int, max_files: int,
                 header: bytes = b""):
        self.directory = directory
        self.session = session
        self.suffix = suffix
        self.max_bytes = max_bytes
        self.max_files = max_files
        self.header = header
        self.index = 0
        self.fd: int | None = None
        self.size = 0
        self.dirty = False
        self.path: Path | None = None
        self._open_next()

    def _open_next(self) -> None:
        self.close()
        self.index += 1
        self.path = self.directory / f"{self.session}-{self.index:03d}{self.suffix}"
        self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_CLOEXEC, 0o640)
        self.size = os.fstat(self.fd).st_size
        if self.header and self.size == 0:
            os.write(self.fd, self.header)
            self.size += len(self.header)
        os.fdatasync(self.fd)
        _fsync_dir(self.directory)
        self._prune()

    def _prune(self) -> None:
        files = sorted(self.directory.glob(f"*{self.suffix}"), key=lambda p: (p.stat().st_mtime, p.name))
        for old in files[: max(0, len(files) - self.max_files)]:
            if old != self.path:
                try:
                    old.unlink()
                    log.info("recording: removed %s (more than %d %s files)", old, self.max_files, self.suffix)
                except OSError:
                    pass

    def write(self, data: bytes) -> None:
        if self.fd is None:
            return
        if self.size + len(data) > self.max_bytes and self.size > len(self.header):
            self._open_next()
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]
        self.size += len(data)
        self.dirty = True

    def sync(self) -> None:
        if self.fd is not None and self.dirty:
            os.fdatasync(self.fd)
            self.dirty = False

    def close(self) -> None:
        if self.fd is not None:
            try:
                os.fdatasync(self.fd)
            finally:
                os.close(self.fd)
            self.fd = None


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


class Recorder:
    """Writes raw chunks and estimates; call ``tick(now)`` from the main loop to keep the sync promise."""

    def __init__(self, directory: str | os.PathLike, max_file_bytes: int = 64 << 20, max_files: int = 50,
                 sync_interval_s: float = 1.0):
        self.directory = Path(directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OSError(exc.errno, f"cannot create the recording directory {self.directory}: {exc.strerror} —"
                          " choose a writable --record DIR (under systemd: StateDirectory= or ReadWritePaths=)")
        session = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        self.raw = _RotatingFile(self.directory, session, ".bin", max_file_bytes, max_files)
        self.est = _RotatingFile(self.directory, session, ".csv", max_file_bytes, max_files,
                                 header=CSV_HEADER.encode())
        self.tlog = _RotatingFile(self.directory, session, ".tlog", max_file_bytes, max_files)
        self.sync_interval_s = sync_interval_s
        self._last_sync_s = time.monotonic()
        self.failed = False
        # raw bytes can come from the device session's connect thread while the loop syncs
        self._lock = threading.Lock()
        log.info("recording raw bytes to %s, estimates to %s and MAVLink telemetry to %s", self.raw.path,
                 self.est.path, self.tlog.path)

    def _guard(self, fn, *args) -> None:
        if self.failed:
            return
        try:
            with self._lock:
                fn(*args)
        except OSError as exc:
            self.failed = True
            log.error("recording stopped: %s — free space in %s or fix its permissions", exc, self.directory)

    def raw_bytes(self, chunk: bytes) -> None:
        if chunk:
            self._guard(self.raw.write, bytes(chunk))

    def estimate(self, t_s: float, time_boot_ms: int, packet_counter, gap: int, att) -> None:
        q, e, w = att.quat_wxyz, att.euler_rpy_rad, att.rates_rad_s
        line = (f"{t_s:.6f},{time_boot_ms},{'' if packet_counter is None else packet_counter},{gap},"
                f"{q[0]:.9f},{q[1]:.9f},{q[2]:.9f},{q[3]:.9f},{e[0]:.7f},{e[1]:.7f},{e[2]:.7f},"
                f"{w[0]:.7f},{w[1]:.7f},{w[2]:.7f}\n")
        self._guard(self.est.write, line.encode())

    def mavlink_sent(self, frame: bytes, link: int = 0, unix_time_s: float | None = None) -> None:
        """One MAVLink frame as it went out on ``link`` (the telemetry log's entry: stamp, then frame)."""
        if not frame:
            return
        usec = int((time.time() if unix_time_s is None else unix_time_s) * 1e6)
        # one write per entry: a rotation or a crash never splits a stamp from its frame
        self._guard(self.tlog.write, TLOG_STAMP.pack((usec & ~3) | (link & 3)) + bytes(frame))

    def due_s(self) -> float:
        return self._last_sync_s + self.sync_interval_s

    def tick(self, now_s: float) -> None:
        if now_s >= self.due_s():
            self._last_sync_s = now_s
            self._guard(self.raw.sync)
            self._guard(self.est.sync)
            self._guard(self.tlog.sync)

    def close(self) -> None:
        for f in (self.raw, self.est, self.tlog):
            try:
                with self._lock:
                    f.close()
            except OSError as exc:
                log.error("recording: closing %s failed: %s", f.path, exc)
