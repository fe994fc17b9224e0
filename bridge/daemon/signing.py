"""MAVLink 2 message signing (MAVLink guide, "Message signing").

With a key configured every outgoing message is signed (pymavlink signs in ``MAVLink.send``), and an
incoming PARAM_SET or COMMAND_LONG that is unsigned — or signed with another key — is dropped by the parser
and counted here. Other unsigned messages (HEARTBEAT, parameter reads) are accepted: they change nothing.

The key file holds the 32-byte secret either as 64 hexadecimal digits (whitespace ignored) or as 32 raw
bytes. Make one with ``head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \\n' > signing.key``.
"""
from __future__ import annotations

import logging
import os
import stat
import time
from pathlib import Path

log = logging.getLogger(__name__)

# Messages that change the bridge's state: only accepted signed when a key is configured.
PROTECTED_MESSAGE_IDS = frozenset({23, 76})  # PARAM_SET, COMMAND_LONG
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z: the signing timestamp's origin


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
    return int((max(time.time(), SIGNING_EPOCH_UNIX_S) - SIGNING_EPOCH_UNIX_S) * 100_000)


class SigningPolicy:
    """Configures each link's pymavlink ``MAVLink`` object and counts what it rejected."""

    def __init__(self, key: bytes | None):
        self.key = key
        self.rejected = 0  # protected messages dropped for want of a valid signature
        self.rejected_by_id: dict[int, int] = {}

    @property
    def enabled(self) -> bool:
        return self.key is not None

    def _allow_unsigned(self, mav, msg_id: int) -> bool:
        if msg_id in PROTECTED_MESSAGE_IDS:
            self.rejected += 1
            self.rejected_by_id[msg_id] = self.rejected_by_id.get(msg_id, 0) + 1
            log.warning("ignored an unsigned (or wrongly signed) message id %d: signing is on", msg_id)
            return False
        return True

    def apply(self, mav, link_id: int) -> None:
        """Sign ``mav``'s outgoing messages and filter its incoming ones (no-op without a key)."""
        if self.key is None:
            return
        mav.signing.secret_key = self.key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id & 0xFF
        mav.signing.timestamp = initial_timestamp()
        mav.signing.allow_unsigned_callback = self._allow_unsigned
