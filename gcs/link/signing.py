"""MAVLink 2 message signing on the GCS side: one session per key, keeping its timestamps.

How a link signs (:class:`SigningConfig`: the key, its timestamp file, the unsigned whitelist)
and the basics under it (key files, passphrases, timestamps) are :mod:`gcs.wire.signing`,
shared with the simulator. The signing timestamp counts 10 microsecond units since 2015-01-01
00:00 UTC; the spec wants it never to go backwards for a key, across restarts too, so the last
one used is kept in a sidecar file (``<keyfile>.timestamp`` unless given) and the next run
starts past it.

Incoming packets on a signed link must carry a good signature; unsigned (or badly signed)
packets are refused, except HEARTBEAT and RADIO_STATUS (a radio injects those unsigned), which
pymavlink accepts and counts; the fleet (:class:`gcs.link.fleet.MavlinkFleet`) then uses none
of them either -- an unsigned heartbeat could claim a vehicle or change its mode and armed
state -- and only notes who sent them, to name a vehicle whose key is not the fleet's.
pymavlink does the cryptography (``MAVLink.signing``); this module configures it and reads its
counters.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from gcs.clock import Clock, UnixClock
from gcs.wire.signing import (
    ACCEPT_UNSIGNED,
    KEY_BYTES,
    MAVLINK_EPOCH_UNIX_S,
    SigningConfig,
    SigningKeyError,
    TimestampFile,
    key_from_passphrase,
    load_key_file,
    signing_timestamp,
    write_key_file,
)

# SigningConfig is re-exported: the link layer's users (gcs.cli, gcs.live) take it from here

__all__ = [
    "ACCEPT_UNSIGNED",
    "KEY_BYTES",
    "MAVLINK_EPOCH_UNIX_S",
    "SigningConfig",
    "SigningCounters",
    "SigningSession",
    "key_from_passphrase",
    "load_key_file",
    "signing_timestamp",
    "write_key_file",
]

log = logging.getLogger(__name__)


@dataclass
class SigningCounters:
    """What signing did on the receive side (summed over a link's peers)."""

    good: int = 0  # signed, verified
    bad_signature: int = 0  # signed, but wrong key or replayed timestamp
    unsigned_accepted: int = 0  # unsigned or bad, but on the whitelist (HEARTBEAT, RADIO_STATUS)
    rejected: int = 0  # refused: unsigned or bad signature, not on the whitelist

    def add(self, other: SigningCounters) -> None:
        self.good += other.good
        self.bad_signature += other.bad_signature
        self.unsigned_accepted += other.unsigned_accepted
        self.rejected += other.rejected


@dataclass
class SigningSession:
    """The signing state of one GCS process for one key: configures each peer's codec and keeps
    the timestamp monotonic across codecs and restarts. ``link_id`` None: the config's."""

    config: SigningConfig
    link_id: int | None = None
    clock: Clock = field(default_factory=UnixClock)
    _codecs: list[mavlink.MAVLink] = field(default_factory=list)
    _floor: int = 0

    def __post_init__(self) -> None:
        if self.link_id is None:
            self.link_id = self.config.link_id
        if not 0 <= self.link_id <= 255:
            raise SigningKeyError(f"signing link_id must be 0..255, got {self.link_id}")
        self._floor = max(self._persisted() + 1, self.config.initial_timestamp)

    def _persisted(self) -> int:
        path = self.config.timestamp_file
        if path is None:
            return 0
        try:
            return TimestampFile(path).load()
        except SigningKeyError:
            log.warning("%s: unreadable signing timestamp, starting from the clock", path)
            return 0

    def now(self) -> int:
        return max(signing_timestamp(self.clock.now()), self._floor)

    def attach(self, mav: mavlink.MAVLink) -> None:
        """Sign ``mav``'s outgoing packets and check its incoming ones."""
        accept = self.config.accept_unsigned
        signing = mav.signing
        signing.secret_key = self.config.key
        signing.sign_outgoing = self.config.sign_outgoing
        signing.link_id = self.link_id
        signing.timestamp = max(self.now(), *(c.signing.timestamp for c in self._codecs), 0)
        signing.allow_unsigned_callback = lambda _mav, msgid: msgid in accept
        self._codecs.append(mav)

    def detach(self, mav: mavlink.MAVLink) -> None:
        if mav in self._codecs:
            self._floor = max(self._floor, mav.signing.timestamp)
            self._codecs.remove(mav)

    def refresh(self) -> None:
        """Move every codec's timestamp up to the clock (pymavlink only adds 1 per packet)."""
        now = self.now()
        for mav in self._codecs:
            if mav.signing.timestamp < now:
                mav.signing.timestamp = now

    def last_timestamp(self) -> int:
        return int(max([self._floor, *(c.signing.timestamp for c in self._codecs)]))

    def persist(self) -> None:
        """Write the last timestamp used to the timestamp file (atomically)."""
        path = self.config.timestamp_file
        if path is None:
            return
        TimestampFile(path).save(self.last_timestamp())

    @staticmethod
    def counters(codecs: Iterable[mavlink.MAVLink]) -> SigningCounters:
        out = SigningCounters()
        for mav in codecs:
            s = mav.signing
            out.add(
                SigningCounters(
                    good=s.goodsig_count,
                    bad_signature=s.badsig_count,
                    unsigned_accepted=s.unsigned_count,
                    rejected=s.reject_count,
                )
            )
        return out
