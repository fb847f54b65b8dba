"""MAVLink 2 signing basics the GCS and the simulator share: keys, key files, timestamps, how a
link signs (:class:`SigningConfig`), and the signature check.

A key is 32 bytes. It comes from a key file (one line of 64 hex digits; blank and ``#`` lines
are ignored) or from a passphrase (``SHA-256(passphrase)``, what MAVProxy's ``signing setup``
does). The signing timestamp counts 10 microsecond units since 2015-01-01 00:00 UTC and must
never go backwards for a key, across restarts too: :class:`TimestampFile` keeps the last one.

:func:`check_signature` replaces pymavlink's ``MAVLink.check_signature`` (assign it on a
subclass): pymavlink records a stream's timestamp before it compares the signature, so a
single forged frame with a large timestamp would lock the real sender out ("old timestamp").
"""

from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from gcs.files import read_text
from planners.errors import ValidationError

__all__ = [
    "ACCEPT_UNSIGNED",
    "KEY_BYTES",
    "MAVLINK_EPOCH_UNIX_S",
    "SigningConfig",
    "SigningKeyError",
    "TimestampFile",
    "check_signature",
    "key_from_passphrase",
    "load_key_file",
    "signing_timestamp",
    "write_key_file",
]

KEY_BYTES = 32
MAVLINK_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01T00:00:00Z, the signing timestamps' origin
ACCEPT_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
NEW_STREAM_BEHIND = 6_000_000  # a new stream more than 60 s behind ours is refused [10 us]
_HEX_KEY = re.compile(r"^[0-9a-fA-F]{64}$")


class SigningKeyError(ValidationError):
    """A signing key or key file that cannot be used."""


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key of a passphrase: SHA-256 of its UTF-8 bytes (MAVProxy's way)."""
    if not passphrase:
        raise SigningKeyError("a signing passphrase must not be empty")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_key_file(path: str | os.PathLike[str]) -> bytes:
    """Read a key file: one line of 64 hex digits (blank and ``#`` lines ignored)."""
    p = Path(path)
    text = read_text(p, "signing key file", SigningKeyError)
    lines = [ln.strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln and not ln.startswith("#")]
    if len(lines) != 1 or not _HEX_KEY.match(lines[0]):
        # what is wrong, never the line itself: it may be a secret in another format
        if not lines:
            found = "no key line (the file is empty or only comments)"
        elif len(lines) > 1:
            found = f"{len(lines)} lines that are not blank or comments"
        elif re.fullmatch(r"[0-9a-fA-F]*", lines[0]):
            found = f"{len(lines[0])} hex digits ({len(lines[0]) / 2:g} bytes)"
        else:
            found = f"a line of {len(lines[0])} characters that are not all hex digits"
        raise SigningKeyError(
            f"{p}: a signing key file holds one line of 64 hex digits (a 32-byte key), "
            f"found {found}"
        )
    return bytes.fromhex(lines[0])


def write_key_file(path: str | os.PathLike[str], key: bytes) -> Path:
    """Write ``key`` as a key file readable only by its owner."""
    if len(key) != KEY_BYTES:
        raise SigningKeyError(f"a signing key is {KEY_BYTES} bytes, got {len(key)}")
    p = Path(path)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write("# MAVLink 2 signing key (32 bytes, hex)\n" + key.hex() + "\n")
    return p


@dataclass(frozen=True)
class SigningConfig:
    """How one link signs (the GCS's links and a simulated vehicle's alike).

    key : the 32-byte secret key (all zeros: signing off, as ArduPilot reads it; see
        :attr:`enabled`).
    timestamp_file : where the last timestamp used persists across runs (None: in memory only;
        the simulator keeps one file for all its vehicles, ``SimConfig.signing_timestamp_file``).
    accept_unsigned : message ids accepted unsigned (HEARTBEAT and RADIO_STATUS by default).
    sign_outgoing : sign what is sent (else only check what arrives).
    link_id : the link id written into outgoing signatures.
    initial_timestamp : the first timestamp to sign with (the clock moves it forward).
    """

    key: bytes
    timestamp_file: Path | None = None
    accept_unsigned: frozenset[int] = ACCEPT_UNSIGNED
    sign_outgoing: bool = True
    link_id: int = 0
    initial_timestamp: int = 0

    def __post_init__(self) -> None:
        if len(self.key) != KEY_BYTES:
            raise SigningKeyError(f"a signing key is {KEY_BYTES} bytes, got {len(self.key)}")
        if not 0 <= self.link_id <= 255:
            raise SigningKeyError(f"signing link_id must be 0..255, got {self.link_id}")

    @property
    def enabled(self) -> bool:
        """False for an all-zero key (a SETUP_SIGNING that turns signing off)."""
        return any(self.key)

    @classmethod
    def from_key_file(
        cls, path: str | os.PathLike[str], *, timestamp_file: str | os.PathLike[str] | None = None
    ) -> SigningConfig:
        """The key of a key file; its timestamp kept beside it (``<keyfile>.timestamp``)."""
        p = Path(path)
        ts = p.with_name(p.name + ".timestamp") if timestamp_file is None else Path(timestamp_file)
        return cls(load_key_file(p), ts)


def signing_timestamp(unix_s: float) -> int:
    """MAVLink signing timestamp (10 us units since 2015-01-01 UTC) of a Unix time."""
    return max(0, int((unix_s - MAVLINK_EPOCH_UNIX_S) * 100_000))


class TimestampFile:
    """The last signing timestamp used with a key, kept in ``path`` (one decimal integer) so a
    restart never signs with an older one. Written atomically (a ``.part`` file renamed)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    def load(self) -> int:
        """The stored timestamp (0 when there is no file)."""
        try:
            text = self.path.read_text(encoding="utf-8").strip()
        except FileNotFoundError:
            return 0
        except OSError as exc:
            raise SigningKeyError(f"{self.path}: cannot read signing timestamp ({exc})") from None
        if not text.isdigit():
            raise SigningKeyError(f"{self.path}: a signing timestamp file holds one integer")
        return int(text)

    def save(self, timestamp: int) -> None:
        """Store ``timestamp``, or the stored one if that is later (never backwards)."""
        try:
            old = self.load()
        except SigningKeyError:
            old = 0
        tmp = self.path.with_suffix(self.path.suffix + ".part")
        tmp.write_text(f"{max(old, int(timestamp))}\n", encoding="utf-8")
        tmp.replace(self.path)


def check_signature(self: Any, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
    """``MAVLink.check_signature`` with the signature compared before the stream's timestamp is
    recorded; a replayed or reordered frame (timestamp not above the stream's last) and a new
    stream more than a minute behind ours are refused."""
    signing = self.signing
    if signing.secret_key is None:
        return False
    h = hashlib.sha256()
    h.update(signing.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
    timestamp = tlow + (thigh << 32)
    key = (msgbuf[-13], srcSystem, srcComponent)  # (link id, system, component)
    last = signing.stream_timestamps.get(key)
    if last is not None:
        if timestamp <= last:
            return False
    elif timestamp + NEW_STREAM_BEHIND < signing.timestamp:
        return False
    signing.stream_timestamps[key] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True
