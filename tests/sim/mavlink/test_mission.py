"""The mission protocol as the simulated vehicle serves it (lockstep, memory link)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from gcs.wire.dialect import outrider as M
from sim.mavlink.vehicle import VehicleSpec
from tests.support.sim_lockstep import (
    LockstepGcs,
    collect,
    download,
    item_int,
    make_sim,
    of_type,
    route_points,
    run_until,
    upload,
    wait_storage_up,
)

FENCE, RALLY = M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY


def rover(autopilot: str = "ardupilot") -> tuple:
    sim, (tr,) = make_sim(VehicleSpec("ugv", autopilot, 1, "memory:"))
    return sim, LockstepGcs(tr)


def wps(sim, n: int, **kw):
    return [item_int(sim, i, x, y, 0.0, **kw) for i, (x, y) in enumerate(route_points(sim, n))]


def test_px4_reads_back_what_was_uploaded() -> None:
    sim, gcs = rover("px4")
    items = wps(sim, 6, params=(0.0, 0.0, 0.0, math.nan))
    ack = upload(sim, gcs, items)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    back = download(sim, gcs)
    assert back is not None and len(back) == len(items)
    for a, b in zip(items, back, strict=True):
        assert (a.seq, a.frame, a.command) == (b.seq, b.frame, b.command)
        assert (a.x, a.y, a.z) == (b.x, b.y, b.z)
        assert (a.param1, a.param2, a.param3) == (b.param1, b.param2, b.param3)
        assert math.isnan(b.param4)


def _one_item(kind: str, item: object) -> object:
    """Upload [home, item] to an ArduPilot ``kind`` and download item 1 again."""
    sim, (tr,) = make_sim(VehicleSpec(kind, "ardupilot", 1, "memory:"))
    gcs = LockstepGcs(tr)
    home = item_int(sim, 0, 0.0, 0.0, 300.0, frame=M.MAV_FRAME_GLOBAL_INT)
    ack = upload(sim, gcs, [home, item])
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    back = download(sim, gcs)
    assert back is not None and len(back) == 2
    return back[1]


def _fields(m: object) -> tuple:
    return tuple(getattr(m, f) for f in ("frame", "command", "autocontinue", "param1", "param2",
                                         "param3", "param4", "x", "y"))  # fmt: skip


@pytest.mark.parametrize("kind", ["ugv", "multicopter", "fixed_wing"])
def test_ardupilot_reads_back_what_it_stores(kind: str) -> None:
    """AP_Mission's Mission_Command: the non-INT frame, whole cm, the params it keeps
    (Plane: acceptance and pass-by radii; Rover/Copter: hold time), 0 for the rest (a NaN yaw
    comes back 0), integer fields truncated (tests/gcs/test_sitl_missions.py checks the same
    rules on real ArduPilot SITL)."""
    sim, _ = make_sim(VehicleSpec(kind, "ardupilot", 1, "memory:"))
    wp = item_int(sim, 1, 100.0, 50.0, 120.337, params=(5.7, 3.9, 7.2, math.nan))
    b = _one_item(kind, wp)
    plane = kind == "fixed_wing"
    expect_params = (0.0, 3.0, 7.0, 0.0) if plane else (5.0, 0.0, 0.0, 0.0)
    assert _fields(b) == (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT, 1,
                          *expect_params, wp.x, wp.y)  # fmt: skip
    assert b.z == np.float32(np.float32(12033) * np.float32(0.01))  # cm * 0.01f
    # frames by family: absolute stays absolute (GLOBAL), terrain stays terrain
    for sent, stored in [
        (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL),
        (M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT),
    ]:
        assert _one_item(kind, item_int(sim, 1, 0.0, 0.0, 320.0, frame=sent)).frame == stored
    # a command without a location: frame 0, no x/y/z
    speed = item_int(sim, 1, 0.0, 0.0, 0.0, command=M.MAV_CMD_DO_CHANGE_SPEED,
                     frame=M.MAV_FRAME_MISSION, params=(1.0, 5.5, -1.0, 0.0))  # fmt: skip
    b = _one_item(kind, speed)
    assert _fields(b) == (M.MAV_FRAME_GLOBAL, M.MAV_CMD_DO_CHANGE_SPEED, 1, 1.0, 5.5, -1.0,
                          0.0, 0, 0)  # fmt: skip
    assert b.z == 0.0


def test_ardupilot_home_reads_back_absolute_in_whole_cm() -> None:
    sim, gcs = rover("ardupilot")
    assert upload(sim, gcs, wps(sim, 3)).type == M.MAV_MISSION_ACCEPTED
    back = download(sim, gcs)
    home = of_type(gcs.inbox, "HOME_POSITION")[-1]
    assert back is not None and back[0].frame == M.MAV_FRAME_GLOBAL
    assert (back[0].x, back[0].y) == (home.latitude, home.longitude)
    assert back[0].z == pytest.approx(home.altitude / 1000.0, abs=0.01)
    assert round(back[0].z * 100) == pytest.approx(back[0].z * 100, abs=1e-3)


def test_ardupilot_answers_an_item_after_the_upload_with_an_error() -> None:
    """A GCS that missed the final ACK re-sends the last item; ArduPilot, no longer receiving,
    answers MAV_MISSION_ERROR (a GCS must not take that ack for the next transfer's)."""
    sim, gcs = rover("ardupilot")
    items = wps(sim, 3)
    assert upload(sim, gcs, items).type == M.MAV_MISSION_ACCEPTED
    gcs.inbox.clear()
    gcs.send(items[-1])
    ack = run_until(sim, gcs, lambda m: m.get_type() == "MISSION_ACK")
    assert ack is not None and ack.type == M.MAV_MISSION_ERROR
    assert sim.vehicles[0].counters["mission_item_after_upload"] == 1


def test_float_mission_items_are_answered_in_kind_and_round_trip() -> None:
    sim, gcs = rover("px4")
    ints = wps(sim, 3)
    floats = [
        M.MAVLink_mission_item_message(
            1, 1, m.seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, m.command, 0, 1, 0, 0, 0, 0,
            m.x * 1e-7, m.y * 1e-7, 5.0, 0,
        )
        for m in ints
    ]  # fmt: skip
    assert upload(sim, gcs, floats).type == M.MAV_MISSION_ACCEPTED
    back = download(sim, gcs, as_int=False)
    assert [m.get_type() for m in back] == ["MISSION_ITEM"] * 3  # answered in kind
    f32 = np.float32
    for a, b in zip(floats, back, strict=True):
        # what went over the wire was float32; it survives the degE7 store exactly
        assert (f32(a.x), f32(a.y), f32(a.z)) == (f32(b.x), f32(b.y), f32(b.z))
        assert b.frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT
    ints_back = download(sim, gcs)
    assert [m.get_type() for m in ints_back] == ["MISSION_ITEM_INT"] * 3
    assert [m.frame for m in ints_back] == [M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT] * 3


def test_mission_fence_and_rally_are_stored_separately() -> None:
    sim, gcs = rover("px4")
    pts = route_points(sim, 4)
    mission = wps(sim, 2)
    fence = [
        item_int(sim, i, x, y, command=M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                 mission_type=FENCE, params=(4, 0, 0, 0), frame=M.MAV_FRAME_GLOBAL_INT)
        for i, (x, y) in enumerate(pts)
    ]  # fmt: skip
    rally = [item_int(sim, 0, *pts[0], 30.0, command=M.MAV_CMD_NAV_RALLY_POINT, mission_type=RALLY)]
    assert upload(sim, gcs, mission).type == M.MAV_MISSION_ACCEPTED
    assert upload(sim, gcs, fence, mission_type=FENCE).type == M.MAV_MISSION_ACCEPTED
    assert upload(sim, gcs, rally, mission_type=RALLY).type == M.MAV_MISSION_ACCEPTED
    assert [m.command for m in download(sim, gcs, mission_type=FENCE)] == [5001] * 4
    assert [m.command for m in download(sim, gcs, mission_type=RALLY)] == [5100]
    assert len(download(sim, gcs)) == 2
    # clearing the fence leaves the others; clearing ALL clears everything
    gcs.send(M.MAVLink_mission_clear_all_message(1, 1, FENCE))
    ack = run_until(sim, gcs, lambda m: m.get_type() == "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == FENCE
    assert download(sim, gcs, mission_type=FENCE) == []
    assert len(download(sim, gcs, mission_type=RALLY)) == 1
    gcs.send(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_ALL))
    run_until(sim, gcs, lambda m: m.get_type() == "MISSION_ACK")
    assert download(sim, gcs) == [] and download(sim, gcs, mission_type=RALLY) == []


def test_a_fence_item_in_a_mission_list_is_refused_and_the_old_mission_stays() -> None:
    sim, gcs = rover("px4")
    good = wps(sim, 3)
    assert upload(sim, gcs, good).type == M.MAV_MISSION_ACCEPTED
    bad = wps(sim, 3)
    bad[1] = item_int(sim, 1, *route_points(sim, 2)[1], command=M.MAV_CMD_NAV_RALLY_POINT)
    ack = upload(sim, gcs, bad)
    assert ack.type == M.MAV_MISSION_UNSUPPORTED
    assert [(m.x, m.y) for m in download(sim, gcs)] == [(m.x, m.y) for m in good]  # atomic


@pytest.mark.parametrize(
    ("field", "value", "error"),
    [
        ("frame", M.MAV_FRAME_LOCAL_NED, M.MAV_MISSION_UNSUPPORTED_FRAME),
        ("x", 950_000_000, M.MAV_MISSION_INVALID_PARAM5_X),
        ("y", -1_900_000_000, M.MAV_MISSION_INVALID_PARAM6_Y),
        ("z", math.nan, M.MAV_MISSION_INVALID_PARAM7),
        ("param1", math.inf, M.MAV_MISSION_INVALID_PARAM1),
        ("command", 31337, M.MAV_MISSION_UNSUPPORTED),
    ],
)
def test_invalid_items_get_the_right_error(field: str, value: float, error: int) -> None:
    sim, gcs = rover("px4")
    items = wps(sim, 3)
    setattr(items[2], field, value)
    assert upload(sim, gcs, items).type == error
    assert download(sim, gcs) == []
    assert sim.vehicles[0].counters["mission_upload_rejected"] == 1


def test_float_item_with_nan_latitude_is_refused() -> None:
    sim, gcs = rover("px4")
    item = M.MAVLink_mission_item_message(1, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, math.nan, 11.0, 10.0, 0)
    assert upload(sim, gcs, [item]).type == M.MAV_MISSION_INVALID_PARAM5_X


def test_do_jump_must_point_into_the_mission() -> None:
    sim, gcs = rover("px4")
    items = wps(sim, 2)
    items.append(
        M.MAVLink_mission_item_int_message(
            1, 1, 2, 2, M.MAV_CMD_DO_JUMP, 0, 1, 9, 1, 0, 0, 0, 0, 0, 0
        )
    )
    assert upload(sim, gcs, items).type == M.MAV_MISSION_INVALID_SEQUENCE


def test_too_many_items_no_space_and_unknown_type_unsupported() -> None:
    sim, gcs = rover()
    wait_storage_up(sim)
    gcs.send(M.MAVLink_mission_count_message(1, 1, 65535, 0))
    ack = run_until(sim, gcs, lambda m: m.get_type() == "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_NO_SPACE
    gcs.send(M.MAVLink_mission_count_message(1, 1, 3, 7))
    ack = run_until(sim, gcs, lambda m: m.get_type() == "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_UNSUPPORTED and ack.mission_type == 7
    gcs.send(M.MAVLink_mission_request_list_message(1, 1, 9))
    ack = run_until(sim, gcs, lambda m: m.get_type() == "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_UNSUPPORTED


def test_partial_lists_are_unsupported() -> None:
    sim, gcs = rover()
    gcs.send(M.MAVLink_mission_write_partial_list_message(1, 1, 0, 2, 0))
    ack = run_until(sim, gcs, lambda m: m.get_type() == "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_UNSUPPORTED
    gcs.send(M.MAVLink_mission_request_partial_list_message(1, 1, 0, 2, 0))
    ack = run_until(sim, gcs, lambda m: m.get_type() == "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_UNSUPPORTED


def test_lost_items_are_re_requested_every_250_ms_and_a_silent_upload_is_abandoned() -> None:
    sim, gcs = rover()
    wait_storage_up(sim)
    gcs.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    msgs = collect(sim, gcs, 1.1)
    reqs = of_type(msgs, "MISSION_REQUEST_INT")
    assert [r.seq for r in reqs] == [0, 0, 0, 0, 0]  # at once, then every 250 ms
    msgs = collect(sim, gcs, 5.0)
    acks = of_type(msgs, "MISSION_ACK")
    assert [a.type for a in acks] == [M.MAV_MISSION_OPERATION_CANCELLED]
    assert sim.vehicles[0].counters["mission_upload_timeout"] == 1


def test_out_of_sequence_items_are_dropped_and_the_expected_one_re_requested() -> None:
    sim, gcs = rover("px4")
    items = wps(sim, 3)
    gcs.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    run_until(sim, gcs, lambda m: m.get_type() == "MISSION_REQUEST_INT")
    gcs.send(items[2])  # ahead of time: dropped, seq 0 asked again at once
    req = run_until(sim, gcs, lambda m: m.get_type() == "MISSION_REQUEST_INT", timeout_s=0.05)
    assert req is not None and req.seq == 0
    gcs.send(items[0])
    run_until(sim, gcs, lambda m: m.get_type() == "MISSION_REQUEST_INT" and m.seq == 1)
    gcs.send(items[0])  # a duplicate: dropped (its re-request is rate-limited)
    gcs.send(items[1])
    run_until(sim, gcs, lambda m: m.get_type() == "MISSION_REQUEST_INT" and m.seq == 2)
    gcs.send(items[2])
    ack = run_until(sim, gcs, lambda m: m.get_type() == "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert sim.vehicles[0].counters["mission_out_of_sequence"] == 2
    # the GCS lost the ACK and sends the last item again: PX4 acknowledges it again
    gcs.send(items[2])
    ack = run_until(sim, gcs, lambda m: m.get_type() == "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert sim.vehicles[0].counters["mission_item_after_upload"] == 1
    gcs.send(items[1])  # any other item outside an upload: an error
    ack = run_until(sim, gcs, lambda m: m.get_type() == "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ERROR


def test_a_second_gcs_is_denied_while_an_upload_runs_and_a_count_of_zero_clears() -> None:
    sim, gcs = rover("px4")
    other = LockstepGcs(gcs.transport, sysid=254, peer=1)
    assert upload(sim, gcs, wps(sim, 2)).type == M.MAV_MISSION_ACCEPTED
    gcs.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    run_until(sim, gcs, lambda m: m.get_type() == "MISSION_REQUEST_INT")
    other.send(M.MAVLink_mission_count_message(1, 1, 2, 0))
    sim.step()
    acks = [m for m in other.recv() if m.get_type() == "MISSION_ACK" and m.target_system == 254]
    assert [a.type for a in acks] == [M.MAV_MISSION_DENIED]
    # the first GCS gives up; a count of 0 clears the list
    gcs.send(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_OPERATION_CANCELLED, 0))
    assert upload(sim, gcs, []).type == M.MAV_MISSION_ACCEPTED
    assert download(sim, gcs) == []


def test_requests_past_the_end_get_invalid_sequence() -> None:
    """ArduPilot answers any request on its own (no download state): past the end of the
    list it is INVALID_SEQUENCE, and pipelined requests are each answered."""
    sim, gcs = rover("ardupilot")
    upload(sim, gcs, wps(sim, 4))  # home + 3
    gcs.send(M.MAVLink_mission_request_int_message(1, 1, 5, 0))
    ack = run_until(sim, gcs, lambda m: m.get_type() == "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_INVALID_SEQUENCE
    for seq in (3, 1, 2):
        gcs.send(M.MAVLink_mission_request_int_message(1, 1, seq, 0))
    got = of_type(collect(sim, gcs, 0.5), "MISSION_ITEM_INT")
    assert [m.seq for m in got] == [3, 1, 2]


def test_px4_serves_items_only_in_sequence_inside_a_download() -> None:
    """PX4's mission manager: a request outside a download is ignored with a STATUSTEXT; in
    one, only the item last sent or the next may be asked for, else MAV_MISSION_ERROR ends it."""
    sim, gcs = rover("px4")
    upload(sim, gcs, wps(sim, 4))
    gcs.send(M.MAVLink_mission_request_int_message(1, 1, 0, 0))
    msgs = collect(sim, gcs, 0.5)
    assert not of_type(msgs, "MISSION_ITEM_INT")
    assert any("No active transfer" in m.text for m in of_type(msgs, "STATUSTEXT"))
    gcs.send(M.MAVLink_mission_request_list_message(1, 1, 0))
    for seq in (0, 1, 1, 2):  # in sequence, one re-request
        gcs.send(M.MAVLink_mission_request_int_message(1, 1, seq, 0))
    msgs = collect(sim, gcs, 0.5)
    assert [m.seq for m in of_type(msgs, "MISSION_ITEM_INT")] == [0, 1, 1, 2]
    gcs.send(M.MAVLink_mission_request_int_message(1, 1, 0, 0))  # back to the start
    msgs = collect(sim, gcs, 0.5)
    assert [m.type for m in of_type(msgs, "MISSION_ACK")] == [M.MAV_MISSION_ERROR]
    assert any("unexpected" in m.text for m in of_type(msgs, "STATUSTEXT"))
    assert sim.vehicles[0].counters["mission_request_unexpected"] == 1


def test_ardupilot_counts_home_even_without_a_mission() -> None:
    sim, gcs = rover("ardupilot")
    back = download(sim, gcs)
    assert len(back) == 1 and back[0].command == M.MAV_CMD_NAV_WAYPOINT


def test_messages_for_another_system_are_ignored() -> None:
    sim, gcs = rover("px4")
    gcs.send(M.MAVLink_mission_count_message(7, 1, 3, 0))
    msgs = collect(sim, gcs, 0.5)
    assert not of_type(msgs, "MISSION_REQUEST_INT") and not of_type(msgs, "MISSION_ACK")
    assert sim.vehicles[0].counters["rx_not_for_us"] == 1


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_ardupilot_refuses_uploads_while_it_starts(autopilot: str) -> None:
    """ArduPilot (tests/sim/test_sim_matches_sitl.py checks it against SITL): UNSUPPORTED
    before its first HEARTBEAT, NO_SPACE with "Only 0 items are supported" until its storage
    is up half a second after boot, then accepted; PX4 takes it at once."""
    sim, gcs = rover(autopilot)
    items = wps(sim, 2)

    def count() -> list[Any]:
        gcs.send(M.MAVLink_mission_count_message(1, 1, len(items), 0))
        return collect(sim, gcs, 0.04)

    first = count()
    if autopilot == "px4":
        assert of_type(first, "MISSION_REQUEST_INT")
        return
    assert [a.type for a in of_type(first, "MISSION_ACK")] == [M.MAV_MISSION_UNSUPPORTED]
    second = count()
    assert [a.type for a in of_type(second, "MISSION_ACK")] == [M.MAV_MISSION_NO_SPACE]
    assert [t.text for t in of_type(second, "STATUSTEXT")] == ["Only 0 items are supported"]
    collect(sim, gcs, 0.5)
    assert upload(sim, gcs, items).type == M.MAV_MISSION_ACCEPTED
    assert sim.vehicles[0].counters["mission_refused_not_ready"] == 1
