"""MAVLink 2 message signing (MAVLink guide, "Message signing"), verified before anything is stored.

With a key configured every outgoing message is signed, and incoming messages are checked here, not by
pymavlink: pymavlink stores a new stream's timestamp *before* it checks the signature, so one forged datagram
(wrong key, timestamp 2⁴⁸−1) on a ground station's stream (link id, system, component) made every later
legitimately signed message from it "old". The parser runs without the key; ``SigningPolicy.accept`` then:

1. a signed message: the signature (SHA-256 over key, frame and link id/timestamp, first 6 bytes) must match
   — a mismatch is rejected and changes nothing;
2. its timestamp must be newer than the last one accepted on its stream; a stream never seen must not be more
   than one minute behind the bridge's own timestamp (the guide's rule for new streams);
3. only then the stream's timestamp is stored, and the bridge's own timestamp moves up to it.

The timestamps survive restarts: the streams' last timestamps and the bridge's own are kept in a small JSON
file (replaced atomically), written before a state-changing message (PARAM_SET, COMMAND_LONG, COMMAND_INT)
is acted on and every few seconds otherwise, so a signed PARAM_SET captured before a restart and replayed
after it is refused, and the bridge's outgoing timestamps keep increasing across reboots of a board without
a real-time clock (the guide: "the timestamp ... should be stored to non-volatile storage"); at start the
bridge's timestamp is the larger of the clock's and the stored one plus the time the file may lag behind.

An unsigned or wrongly signed state-changing message is dropped and counted; other unsigned messages
(HEARTBEAT, parameter reads, TIMESYNC) are accepted: they change nothing.

The key file holds the 32-byte secret either as 64 hexadecimal digits (whitespace ignored) or as 32 raw
bytes. Make one with ``head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \\n' > signing.key``.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import stat
import struct
import time
from pathlib import Path

from .durable import write_durably

log = logging.getLogger(__name__)

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z: the signing timestamp's origin
TICKS_PER_S = 100_000  # the signing timestamp counts 10 µs
NEW_STREAM_WINDOW = 60 * TICKS_PER_S  # a new stream may lag the bridge's timestamp by one minute
PERSIST_INTERVAL_S = 5.0
SIGNATURE_LEN = 13  # link id (1), timestamp (6), signature (6)
IFLAG_SIGNED = 0x01
STATE_FORMAT = 1


class SigningKeyError(ValueError):
    pass


def load_key(path: str | os.PathLike) -> bytes:
    """The 32-byte secret from ``path`` (64 hex digits or 32 raw bytes)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(
            f"signing key file {p}: {exc.strerror or exc} — create it with "
            f"'head -c 32 /dev/urandom | od -An -tx1 | tr -d \" \\n\" > {p}' or fix mavlink.signing_key_file"
        ) from exc
    text = raw.decode("ascii", "ignore").strip().replace(" ", "").replace("\n", "")
    if len(text) == 64 and all(c in "0123456789abcdefABCDEF" for c in text):
        key = bytes.fromhex(text)
    elif len(raw) == 32:
        key = raw
    else:
        raise SigningKeyError(
            f"signing key file {p} holds {len(raw)} bytes: it must hold 64 hexadecimal digits or 32 raw bytes"
            " (the MAVLink 2 secret key)"
        )
    try:
        mode = p.stat().st_mode
        if mode & (stat.S_IROTH | stat.S_IWOTH):
            log.warning("signing key file %s is readable by others: chmod 600 %s", p, p)
    except OSError:
        pass
    return key


def initial_timestamp() -> int:
    """Now, in the signing timestamp's units: 10 µs since 2015-01-01 (48 bits)."""
    return int((max(time.time(), SIGNING_EPOCH_UNIX_S) - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)


def signature(key: bytes, frame_without_signature: bytes, link_id: int, timestamp: int) -> bytes:
    """The 6-byte signature of a frame (header to CRC), as the MAVLink guide defines it."""
    tail = struct.pack("<BQ", link_id & 0xFF, timestamp)[:7]
    return hashlib.sha256(key + frame_without_signature + tail).digest()[:6]


class TimestampStore:
    """The bridge's own signing timestamp and each stream's last accepted one, in a JSON file."""

    def __init__(self, path: Path | None):
        self.path = Path(path) if path else None

    def read(self) -> tuple[int, dict[tuple[int, int, int], int]]:
        if self.path is None:
            return 0, {}
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            own = int(data.get("own", 0))
            streams = {tuple(int(x) for x in k.split(",")): int(v) for k, v in data.get("streams", {}).items()}
            return own, streams  # type: ignore[return-value]
        except FileNotFoundError:
            return 0, {}
        except (OSError, ValueError, AttributeError, TypeError) as exc:
            log.warning("signing timestamps file %s unreadable (%s): replay protection starts from the clock",
                        self.path, exc)
            return 0, {}

    def write(self, own: int, streams: dict[tuple[int, int, int], int]) -> None:
        if self.path is None:
            return
        text = json.dumps({"format": STATE_FORMAT, "own": own,
                           "streams": {f"{a},{b},{c}": t for (a, b, c), t in streams.items()}})
        write_durably(self.path, text, ".signing-")


class SigningPolicy:
    """Signs the links' outgoing messages and decides which incoming ones to accept."""

    def __init__(self, key: bytes | None, store: TimestampStore | None = None,
                 protected_ids: frozenset[int] = frozenset()):
        self.key = key
        self.store = store or TimestampStore(None)
        self.protected_ids = protected_ids
        self.rejected = 0  # state-changing messages dropped for want of a valid signature
        self.rejected_by_id: dict[int, int] = {}
        self.forged = 0  # signed messages whose signature did not match
        self.replayed = 0  # correctly signed, but not newer than their stream's last
        self._signings: list = []  # the links' pymavlink MAVLinkSigning objects (own timestamps)
        self.streams: dict[tuple[int, int, int], int] = {}
        self._own_floor = 0
        self._dirty = False
        self._next_persist_s = 0.0
        if key is not None:
            stored_own, self.streams = self.store.read()
            # the file may lag the last timestamp sent by up to PERSIST_INTERVAL_S of sending
            self._own_floor = max(initial_timestamp(), stored_own + int(2 * PERSIST_INTERVAL_S * TICKS_PER_S) + 1,
                                  max(self.streams.values(), default=0) + 1)

    @property
    def enabled(self) -> bool:
        return self.key is not None

    def apply(self, signing_obj, link_id: int) -> None:
        """Sign with ``signing_obj`` (a pymavlink ``MAVLinkSigning`` shared by a link's sources)."""
        if self.key is None:
            return
        signing_obj.secret_key = self.key
        signing_obj.sign_outgoing = True
        signing_obj.link_id = link_id & 0xFF
        signing_obj.timestamp = self._own_floor
        self._signings.append(signing_obj)

    def own_timestamp(self) -> int:
        return max((s.timestamp for s in self._signings), default=self._own_floor)

    # --- incoming ---
    def accept(self, msg, now_s: float | None = None) -> bool:
        """Whether to act on ``msg`` (parsed without the key); counts and logs what it refuses."""
        if self.key is None:
            return True
        buf = msg.get_msgbuf()
        msg_id = msg.get_msgId()
        signed = len(buf) > SIGNATURE_LEN + 12 and buf[0] == 0xFD and buf[2] & IFLAG_SIGNED
        if not signed:
            if msg_id in self.protected_ids:
                self._refuse(msg_id, "unsigned")
                return False
            return True
        frame = bytes(buf[:-SIGNATURE_LEN])
        link_id = buf[-SIGNATURE_LEN]
        timestamp = int.from_bytes(buf[-12:-6], "little")
        if signature(self.key, frame, link_id, timestamp) != bytes(buf[-6:]):
            self.forged += 1
            if msg_id in self.protected_ids:
                self._refuse(msg_id, "wrongly signed")
                return False
            return False
        stream = (link_id, msg.get_srcSystem(), msg.get_srcComponent())
        last = self.streams.get(stream)
        if last is not None:
            fresh = timestamp > last
        else:
            fresh = timestamp + NEW_STREAM_WINDOW >= self.own_timestamp()
        if not fresh:
            self.replayed += 1
            if msg_id in self.protected_ids:
                self._refuse(msg_id, "replayed (old signing timestamp)")
            return False
        self.streams[stream] = timestamp
        for s in self._signings:
            if s.timestamp < timestamp:
                s.timestamp = timestamp
        self._dirty = True
        if msg_id in self.protected_ids:
            self.persist()  # before the change is made: a crash must not reopen the replay window
        return True

    def _refuse(self, msg_id: int, why: str) -> None:
        self.rejected += 1
        self.rejected_by_id[msg_id] = self.rejected_by_id.get(msg_id, 0) + 1
        log.warning("ignored a %s message id %d: signing is on", why, msg_id)

    # --- persistence ---
    def persist(self) -> None:
        if self.key is None:
            return
        try:
            self.store.write(self.own_timestamp(), self.streams)
            self._dirty = False
        except OSError as exc:
            log.warning("cannot store the signing timestamps in %s: %s — replay protection across restarts "
                        "needs a writable state directory", self.store.path, exc)

    def tick(self, now_s: float) -> None:
        """Persist every PERSIST_INTERVAL_S (the own timestamp moves with every message sent)."""
        if self.key is None or now_s < self._next_persist_s:
            return
        self._next_persist_s = now_s + PERSIST_INTERVAL_S
        self.persist()

    def next_due_s(self) -> float | None:
        return self._next_persist_s if self.key is not None else None
