"""Outrider's MAVLink dialect: the committed module is what mavgen makes of the XML, its ids
clash with no published dialect, and its messages round-trip."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pymavlink

from gcs.wire.dialect import DIALECT_XML, GENERATED_MODULE, generate
from gcs.wire.dialect import outrider as M

OUR_IDS = (59100, 59101, 59102)


def test_the_committed_module_is_what_mavgen_generates(tmp_path: Path) -> None:
    fresh = generate(tmp_path / "outrider.py")
    assert fresh.read_bytes() == GENERATED_MODULE.read_bytes(), (
        "gcs/wire/dialect/outrider.py is stale: run `python -m gcs.wire.dialect`"
    )


def test_the_dialect_includes_common_and_our_ids_are_free() -> None:
    assert "<include>common.xml</include>" in DIALECT_XML.read_text()
    assert M.MAVLINK_MSG_ID_HEARTBEAT == 0 and M.MAVLINK_MSG_ID_MISSION_ITEM_INT == 73
    ours = {M.MAVLINK_MSG_ID_OUTRIDER_THREAT_DETECTION, M.MAVLINK_MSG_ID_OUTRIDER_FOOTPRINT}
    ours.add(M.MAVLINK_MSG_ID_OUTRIDER_FOOTPRINT_RATES)
    assert ours == set(OUR_IDS)
    published = set()
    for xml in (Path(pymavlink.__file__).parent / "dialects" / "v20").glob("*.xml"):
        published |= {int(i) for i in re.findall(r'<message id="(\d+)"', xml.read_text())}
    assert not ours & published


def round_trip(msg):
    mav = M.MAVLink(None, 3, M.MAV_COMP_ID_ONBOARD_COMPUTER)
    frame = msg.pack(mav)
    back = M.MAVLink(None).parse_buffer(frame)
    assert back and len(back) == 1
    return back[0]


def test_payload_messages_round_trip() -> None:
    d = M.MAVLink_outrider_threat_detection_message(
        1234, 7, 3, 495_000_000, 112_000_000, 250.0, 6.5, 1.0
    )
    b = round_trip(d)
    assert (b.time_boot_ms, b.detection_seq, b.threat_id, b.lat, b.lon) == (
        1234,
        7,
        3,
        495_000_000,
        112_000_000,
    )
    assert (b.radius, b.multiplier, b.confidence) == (250.0, 6.5, 1.0)
    f = M.MAVLink_outrider_footprint_message(99, 12, -1, 2, 120.0, 200.0, 1.0, math.nan, 2, 16)
    b = round_trip(f)
    assert (b.footprint_seq, b.lat, b.lon, b.n_detections, b.rate_chunks) == (12, -1, 2, 2, 16)
    assert math.isnan(b.mean_log_rate)
    values = list(range(-56, 56))
    r = M.MAVLink_outrider_footprint_rates_message(12, 300, 301, 41, 41, 112, 112, 1, values)
    b = round_trip(r)
    assert (b.row0, b.col0, b.rows, b.cols, b.first, b.count, b.chunk) == (
        300,
        301,
        41,
        41,
        112,
        112,
        1,
    )
    assert list(b.values) == values
