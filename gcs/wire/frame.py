"""MAVLink frame layout (https://mavlink.io/en/guide/serialization.html): the constants every
reader of raw frames needs (the framer, gcs.wire.framing; the MCAP log's frame checks)."""

from __future__ import annotations

__all__ = ["HEADER_V1", "HEADER_V2", "IFLAG_SIGNED", "SIGNATURE_LEN", "STX_V1", "STX_V2"]

STX_V1 = 0xFE  # MAVLink 1 start marker
STX_V2 = 0xFD  # MAVLink 2 start marker
HEADER_V1 = 6  # bytes from the marker to the payload (MAVLink 1)
HEADER_V2 = 10  # bytes from the marker to the payload (MAVLink 2)
SIGNATURE_LEN = 13  # link id, 6-byte timestamp, 6-byte signature (MAVLink 2, signed)
IFLAG_SIGNED = 0x01  # incompat_flags bit: the frame carries a signature
