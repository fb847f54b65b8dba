"""Outrider's payload messages wrapped in TUNNEL (gcs/wire/tunnel.py): what crosses a stock
autopilot or router comes back out as the same messages, with loss and duplication counted."""

from __future__ import annotations

import random

from gcs.wire.dialect import outrider as M
from gcs.wire.tunnel import MAX_FRAGMENT, PAYLOAD_TYPE, Unwrapper, Wrapper


def _messages() -> list:
    rates = [(-1000 + 7 * i) % 32767 for i in range(112)]
    return [
        M.MAVLink_outrider_footprint_message(1000, 5, 495034098, 112520854, 120.0, 200.0, 1.0,
                                             -1.25, 1, 2),
        M.MAVLink_outrider_footprint_rates_message(5, 10, 20, 41, 41, 0, 112, 0, rates),
        M.MAVLink_outrider_footprint_rates_message(5, 10, 20, 41, 41, 112, 3, 1,
                                                   [1, 2, 3] + [32767] * 109),
        M.MAVLink_outrider_threat_detection_message(1000, 9, 17, 495034098, 112520854,
                                                    250.0, 6.0, 1.0),
    ]  # fmt: skip


def _fields(m: object) -> dict:
    return {k: getattr(m, k) for k in m.get_fieldnames()}  # type: ignore[attr-defined]


def _over_the_wire(msgs: list) -> list:
    """Pack the TUNNEL messages as a flight controller forwards them (sysid 2, comp 191)."""
    mav = M.MAVLink(None, srcSystem=2, srcComponent=191)
    rx = M.MAVLink(None)
    out = []
    for t in msgs:
        out.append(rx.decode(bytearray(t.pack(mav))))
        mav.seq = (mav.seq + 1) % 256
    return out


def test_every_payload_message_comes_back_the_same_from_its_sender() -> None:
    sent = _messages()
    w = Wrapper(2, 191)
    tunnels = [t for m in sent for t in w.wrap(m)]
    assert all(t.payload_type == PAYLOAD_TYPE and t.target_system == 0 for t in tunnels)
    assert all(t.payload_length <= 128 for t in tunnels)
    assert len(tunnels) == 1 + 2 + 2 + 1  # 238 bytes of rates need two fragments
    u = Unwrapper()
    back = [m for t in _over_the_wire(tunnels) for m in u.feed(t)]
    assert [m.get_type() for m in back] == [m.get_type() for m in sent]
    assert [_fields(m) for m in back] == [_fields(m) for m in sent]
    assert all((m.get_srcSystem(), m.get_srcComponent()) == (2, 191) for m in back)
    c = u.counters
    assert (c.tunnels, c.messages, c.lost, c.duplicates, c.incomplete) == (6, 4, 0, 0, 0)


def test_loss_duplication_and_reordering_are_counted_not_misread() -> None:
    rng = random.Random(3)
    w = Wrapper(2, 191)
    sent = [m for _ in range(50) for m in _messages()]
    tunnels = _over_the_wire([t for m in sent for t in w.wrap(m)])
    wire = []
    for t in tunnels:
        r = rng.random()
        if r < 0.1:
            continue  # lost
        wire.append(t)
        if r > 0.95:
            wire.append(t)  # duplicated
    u = Unwrapper()
    back = [m for t in wire for m in u.feed(t)]
    u.flush_incomplete()
    good = {repr(sorted(_fields(m).items())) for m in sent}
    assert back and all(repr(sorted(_fields(m).items())) in good for m in back)
    c = u.counters
    assert c.duplicates > 0 and c.malformed == 0
    # every wrapped message is accounted for: decoded, lost whole, or missing a fragment
    assert c.messages + c.lost + c.incomplete == len(sent)


def test_hostile_tunnels_are_dropped_and_counted() -> None:
    u = Unwrapper()
    bad_header = M.MAVLink_tunnel_message(0, 0, PAYLOAD_TYPE, 3, [1, 2, 3] + [0] * 125)
    wrong_id = M.MAVLink_tunnel_message(0, 0, PAYLOAD_TYPE, 9, [1, 0, 0, 0, 0, 0, 0, 1, 5]
                                        + [0] * 119)  # fmt: skip
    too_long = M.MAVLink_tunnel_message(
        0, 0, PAYLOAD_TYPE, 128,
        [1, 0xDC, 0xE6, 0, 0, 0, 0, 1] + [0xFF] * MAX_FRAGMENT,  # 120 bytes > a 32-byte message
    )  # fmt: skip
    for t in _over_the_wire([bad_header, wrong_id, too_long]):
        assert u.feed(t) == []
    assert u.counters.malformed == 3 and u.counters.messages == 0
