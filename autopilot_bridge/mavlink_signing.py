"""MAVLink 2 message signing (https://mavlink.io/en/guide/message_signing.html), the receiving side.

Outgoing packets are signed by pymavlink (`MAVLink.signing.sign_outgoing`), whose signature is the
spec's: the first 6 bytes of SHA-256(key + header + payload + CRC + link id + timestamp). Incoming
packets are checked here rather than by pymavlink's parser, because pymavlink's `check_signature`
records a stream's timestamp before it checks the signature: a packet signed with the wrong key
could push a stream's timestamp ahead and lock the real sender out. Here, as the spec says, a
timestamp is remembered only once its signature is good: per (link id, system, component) it must
increase strictly, and a stream not seen before must be no more than one minute behind our clock.
"""

from __future__ import annotations

import hashlib
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

EPOCH_2015 = 1420070400  # the signing timestamp counts 10 us units since 2015-01-01 00:00 UTC
NEW_STREAM_WINDOW = 6_000_000  # 60 s in 10 us units
SIGNATURE_LEN = 13  # link id (1) + timestamp (6) + signature (6)
INCOMPAT_FLAG_SIGNED = 0x01
KEY_LEN = 32


def load_key(path: Path) -> bytes:
    """The 32-byte secret from a file of 64 hex digits (surrounding whitespace allowed)."""
    try:
        text = path.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"signing key file {path}: cannot read it ({exc})") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ValueError(f"signing key file {path}: expected 64 hex digits, found non-hex text") from None
    if len(key) != KEY_LEN:
        raise ValueError(f"signing key file {path}: expected 64 hex digits (32 bytes), found {len(text)}")
    return key


def timestamp_now(wall: float | None = None) -> int:
    """The signing clock: 10 us units since 2015-01-01."""
    seconds = (time.time() if wall is None else wall) - EPOCH_2015
    return max(int(seconds * 100_000), 0)


def signature(key: bytes, signed_part: bytes) -> bytes:
    """The 6-byte signature of everything before it (header .. link id + timestamp)."""
    return hashlib.sha256(key + signed_part).digest()[:6]


@dataclass
class SignatureCheck:
    """Accepts only packets signed with `key`, in order per stream; `timestamp` is our own clock."""

    key: bytes
    timestamp: int = field(default_factory=timestamp_now)
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    rejected: int = 0
    last_reason: str = ""

    def accept(self, packet: bytes, system: int, component: int) -> bool:
        """Whether one raw MAVLink packet (as received, signature included) may be acted upon."""
        reason = self._problem(bytes(packet), system, component)
        if reason:
            self.rejected += 1
            self.last_reason = reason
        return not reason

    def _problem(self, packet: bytes, system: int, component: int) -> str:
        """Why the packet is not acceptable, or "" if it is."""
        if len(packet) < 10 + SIGNATURE_LEN or packet[0] != 0xFD or not packet[2] & INCOMPAT_FLAG_SIGNED:
            return "not signed"
        self.timestamp = max(self.timestamp, timestamp_now())
        link_id = packet[-SIGNATURE_LEN]
        low, high = struct.unpack("<IH", packet[-12:-6])
        stamp = low + (high << 32)
        if signature(self.key, packet[:-6]) != packet[-6:]:
            return "signed with another key"
        stream = (link_id, system, component)
        last = self.streams.get(stream)
        if last is not None and stamp <= last:
            return "timestamp not newer than the last of its stream (a replay)"
        if last is None and stamp + NEW_STREAM_WINDOW < self.timestamp:
            return "new stream more than a minute old"
        self.streams[stream] = stamp
        self.timestamp = max(self.timestamp, stamp)
        return ""


def sign_outgoing(mav: object, key: bytes | None, link_id: int) -> None:
    """Make a pymavlink MAVLink object sign every packet it packs (key None: stop signing)."""
    signing = mav.signing  # type: ignore[attr-defined]
    signing.secret_key = key
    signing.sign_outgoing = key is not None
    signing.link_id = link_id
    signing.timestamp = max(signing.timestamp, timestamp_now())
