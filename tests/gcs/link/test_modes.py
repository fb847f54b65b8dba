"""Mode tables: ArduPilot's mode numbers per vehicle type, PX4's main/sub-mode union."""

from __future__ import annotations

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from gcs.link.errors import LinkError
from gcs.link.modes import (
    ARDUCOPTER_MODES,
    ARDUPLANE_MODES,
    ARDUROVER_MODES,
    Autopilot,
    Role,
    VehicleKind,
    autopilot_from_heartbeat,
    kind_from_mav_type,
    mode_table,
    px4_custom_mode,
    px4_main_sub,
)


def test_ardupilot_numbers_match_the_firmware_headers() -> None:
    # spot checks against ArduCopter/mode.h, ArduPlane/mode.h, Rover/mode.h
    assert ARDUCOPTER_MODES["AUTO"] == 3 and ARDUCOPTER_MODES["GUIDED"] == 4
    assert ARDUCOPTER_MODES["LAND"] == 9 and ARDUCOPTER_MODES["SMART_RTL"] == 21
    assert ARDUPLANE_MODES["AUTO"] == 10 and ARDUPLANE_MODES["GUIDED"] == 15
    assert ARDUPLANE_MODES["TAKEOFF"] == 13 and ARDUPLANE_MODES["QLOITER"] == 19
    assert ARDUROVER_MODES["HOLD"] == 4 and ARDUROVER_MODES["AUTO"] == 10
    assert ARDUROVER_MODES["GUIDED"] == 15 and ARDUROVER_MODES["SMART_RTL"] == 12
    # numbers retired by the firmware are absent
    assert 8 not in ARDUCOPTER_MODES.values() and 2 not in ARDUROVER_MODES.values()


@pytest.mark.parametrize(
    ("ours", "pymavlink_table", "retired"),
    [
        (ARDUCOPTER_MODES, mavutil.mode_mapping_acm, {8, 10}),  # POSITION, OF_LOITER
        (ARDUPLANE_MODES, mavutil.mode_mapping_apm, set()),
        (ARDUROVER_MODES, mavutil.mode_mapping_rover, {2}),  # LEARNING
    ],
)
def test_ardupilot_numbers_agree_with_pymavlink(
    ours: dict[str, int], pymavlink_table: dict[int, str], retired: set[int]
) -> None:
    theirs = {n: name for n, name in pymavlink_table.items() if n not in retired}
    assert set(ours.values()) == set(theirs)
    for name, number in ours.items():
        assert theirs[number].replace("_", "") == name.replace("_", ""), (number, name)


def test_px4_union_encoding() -> None:
    # px4_custom_mode: bytes [reserved, reserved, main, sub] little-endian
    assert px4_custom_mode(4, 4) == 0x04040000  # AUTO.MISSION
    assert px4_main_sub(0x04040000) == (4, 4)
    assert px4_custom_mode(3) == 0x00030000  # POSCTL
    for name, (_base, main, sub) in mavutil.px4_map.items():
        table = mode_table(Autopilot.PX4, VehicleKind.COPTER)
        ours = {"MISSION": "AUTO.MISSION", "LOITER": "AUTO.LOITER", "RTL": "AUTO.RTL",
                "LAND": "AUTO.LAND", "TAKEOFF": "AUTO.TAKEOFF", "FOLLOWME": "AUTO.FOLLOW_TARGET",
                "RTGS": None}.get(name, name)  # fmt: skip
        if ours is None:
            continue
        assert table.custom_mode(ours) == px4_custom_mode(main, sub), name
    with pytest.raises(ValueError, match="bytes"):
        px4_custom_mode(256)


@pytest.mark.parametrize("autopilot", [Autopilot.ARDUPILOT, Autopilot.PX4])
@pytest.mark.parametrize("kind", [VehicleKind.COPTER, VehicleKind.PLANE, VehicleKind.ROVER])
def test_names_and_numbers_round_trip(autopilot: Autopilot, kind: VehicleKind) -> None:
    table = mode_table(autopilot, kind)
    for name, number in table.numbers.items():
        assert table.name(number) == name
        assert table.custom_mode(name.lower()) == number
    for role in (Role.MISSION, Role.GUIDED, Role.HOLD, Role.RETURN):
        assert table.is_role(table.custom_mode(role), role)
    flag, p2, p3 = table.set_mode_params(Role.MISSION)
    assert flag == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if autopilot is Autopilot.PX4:
        assert (p2, p3) == (4.0, 4.0)
    else:
        assert (p2, p3) == (float(table.custom_mode("AUTO")), 0.0)


def test_unknown_modes_and_tables() -> None:
    table = mode_table(Autopilot.ARDUPILOT, VehicleKind.ROVER)
    with pytest.raises(LinkError, match="has no mode 'LOITER_TURNS'"):
        table.custom_mode("LOITER_TURNS")
    with pytest.raises(LinkError, match="no mode for takeoff"):
        table.custom_mode(Role.TAKEOFF)
    assert table.name(99) == "MODE(99)"
    assert mode_table(Autopilot.PX4, VehicleKind.COPTER).name(px4_custom_mode(4, 77)) == "PX4(4.77)"
    with pytest.raises(LinkError, match="no flight-mode table"):
        mode_table(Autopilot.GENERIC, VehicleKind.COPTER)


def test_heartbeat_fields_to_kind_and_autopilot() -> None:
    assert kind_from_mav_type(mavlink.MAV_TYPE_QUADROTOR) is VehicleKind.COPTER
    assert kind_from_mav_type(mavlink.MAV_TYPE_HEXAROTOR) is VehicleKind.COPTER
    assert kind_from_mav_type(mavlink.MAV_TYPE_FIXED_WING) is VehicleKind.PLANE
    assert kind_from_mav_type(mavlink.MAV_TYPE_VTOL_TILTROTOR) is VehicleKind.PLANE
    assert kind_from_mav_type(mavlink.MAV_TYPE_GROUND_ROVER) is VehicleKind.ROVER
    assert kind_from_mav_type(mavlink.MAV_TYPE_GCS) is VehicleKind.OTHER
    assert autopilot_from_heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA) is Autopilot.ARDUPILOT
    assert autopilot_from_heartbeat(mavlink.MAV_AUTOPILOT_PX4) is Autopilot.PX4
    assert autopilot_from_heartbeat(mavlink.MAV_AUTOPILOT_GENERIC) is Autopilot.GENERIC
