"""QGroundControl .plan export (gcs/observe/qgc_plan.py): QGC's format field by field, NaN as null,
atomic writes, round trips, and clear errors for plans it cannot read."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as M

from gcs.link import MissionItem
from gcs.observe.qgc_plan import PlanFileError, plan_document, read_plan, write_plan

HOME = (49.5034259, 11.2512573, 300.0)


def mission() -> list[MissionItem]:
    return [
        MissionItem.takeoff(50.0),
        MissionItem.waypoint(49.5034259, 11.2512573, 120.0),
        MissionItem.waypoint(49.51, 11.26, 120.0, hold_s=0.3, acceptance_radius_m=25.0),
        MissionItem.change_speed(12.5, ground=False),
        MissionItem(
            M.MAV_CMD_NAV_LOITER_TURNS, M.MAV_FRAME_GLOBAL_INT, 2.0, 0.0, -150.0, math.nan,
            495100000, 112600000, 420.0,
        ),
        MissionItem.waypoint(49.52, 11.27, 80.0, frame=M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT),
        MissionItem.return_to_launch(),
    ]  # fmt: skip


def test_the_document_is_qgcs_plan_format_field_by_field() -> None:
    doc = plan_document(
        mission(), home_latlon_alt=HOME, autopilot="ardupilot", vehicle_type="fixed_wing"
    )
    assert set(doc) == {
        "fileType",
        "version",
        "groundStation",
        "mission",
        "geoFence",
        "rallyPoints",
    }
    assert (doc["fileType"], doc["version"], doc["groundStation"]) == ("Plan", 1, "Outrider")
    assert doc["geoFence"] == {"version": 2, "circles": [], "polygons": []}
    assert doc["rallyPoints"] == {"version": 2, "points": []}
    m = doc["mission"]
    assert set(m) == {
        "version", "firmwareType", "vehicleType", "cruiseSpeed", "hoverSpeed",
        "globalPlanAltitudeMode", "plannedHomePosition", "items",
    }  # fmt: skip
    assert (m["version"], m["firmwareType"], m["vehicleType"]) == (2, 3, 1)
    assert (m["cruiseSpeed"], m["hoverSpeed"]) == (30, 5)
    assert m["plannedHomePosition"] == list(HOME)
    assert m["globalPlanAltitudeMode"] == 0  # relative, AMSL and terrain items: mixed
    items = m["items"]
    assert [it["doJumpId"] for it in items] == list(range(1, 8))
    assert all(it["type"] == "SimpleItem" and it["autoContinue"] is True for it in items)
    assert all(len(it["params"]) == 7 for it in items)
    takeoff, wp, wp2, speed, loiter, terrain, rtl = items
    assert takeoff == {
        "AMSLAltAboveTerrain": None, "Altitude": 50, "AltitudeMode": 1, "autoContinue": True,
        "command": 22, "doJumpId": 1, "frame": 3, "params": [15, 0, 0, None, 0, 0, 50],
        "type": "SimpleItem",
    }  # fmt: skip
    assert wp["command"] == 16 and wp["frame"] == 3  # GLOBAL_RELATIVE_ALT_INT as QGC spells it
    assert wp["params"] == [0, 0, 0, None, 49.5034259, 11.2512573, 120]
    assert wp2["params"][:2] == [0.3, 25]  # float32 params written as their shortest decimal
    assert speed == {
        "autoContinue": True,
        "command": 178,
        "doJumpId": 4,
        "frame": 2,
        "params": [0, 12.5, -1, 0, 0, 0, 0],
        "type": "SimpleItem",
    }  # fmt: skip  (no altitude keys: it specifies none)
    assert (loiter["frame"], loiter["AltitudeMode"], loiter["Altitude"]) == (0, 2, 420)
    assert loiter["params"] == [2, 0, -150, None, 49.51, 11.26, 420]
    assert (terrain["frame"], terrain["AltitudeMode"]) == (10, 4)
    assert (rtl["command"], rtl["frame"], "Altitude" in rtl) == (20, 2, False)


@pytest.mark.parametrize(
    ("autopilot", "vehicle", "firmware", "mav_type", "speeds"),
    [
        ("ardupilot", "ugv", 3, 10, (10, 5)),
        ("px4", "fixed_wing", 12, 1, (30, 5)),
        ("px4", "multicopter", 12, 2, (15, 12)),
    ],
)
def test_firmware_and_vehicle_types(
    autopilot: str, vehicle: str, firmware: int, mav_type: int, speeds: tuple[int, int]
) -> None:
    m = plan_document([], home_latlon_alt=HOME, autopilot=autopilot, vehicle_type=vehicle)[
        "mission"
    ]
    assert (m["firmwareType"], m["vehicleType"]) == (firmware, mav_type)
    assert (m["cruiseSpeed"], m["hoverSpeed"]) == speeds
    assert m["items"] == [] and m["globalPlanAltitudeMode"] == 1
    m = plan_document(
        [], home_latlon_alt=HOME, autopilot=autopilot, vehicle_type=vehicle,
        cruise_speed_m_s=7.5, hover_speed_m_s=3,
    )["mission"]  # fmt: skip
    assert (m["cruiseSpeed"], m["hoverSpeed"]) == (7.5, 3)


def test_write_is_json_without_nan_and_reads_back(tmp_path: Path) -> None:
    items = mission()
    path = write_plan(
        tmp_path / "uav1.plan",
        items,
        home_latlon_alt=HOME,
        autopilot="px4",
        vehicle_type="fixed_wing",
    )
    text = path.read_text()
    assert "NaN" not in text and "null" in text
    assert json.loads(text) == plan_document(
        items, home_latlon_alt=HOME, autopilot="px4", vehicle_type="fixed_wing"
    )
    back = read_plan(path)
    assert len(back) == len(items) and all(a.matches(b) for a, b in zip(back, items, strict=True))
    assert [p.name for p in tmp_path.iterdir()] == ["uav1.plan"]  # no temporary file left


def test_the_plain_global_frames_read_back_in_their_int_spelling(tmp_path: Path) -> None:
    frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT
    plain = MissionItem(M.MAV_CMD_NAV_WAYPOINT, frame, x=495000000, y=112500000, z=50.0)
    path = write_plan(
        tmp_path / "p.plan",
        [plain],
        home_latlon_alt=HOME,
        autopilot="ardupilot",
        vehicle_type="ugv",
    )
    (back,) = read_plan(path)
    assert back.frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT and (back.x, back.y) == (
        plain.x,
        plain.y,
    )


def test_a_failed_write_keeps_the_old_plan(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "a.plan"
    kw: dict[str, Any] = {"home_latlon_alt": HOME, "autopilot": "ardupilot", "vehicle_type": "ugv"}
    write_plan(path, mission()[:2], **kw)
    old = path.read_text()

    def broken(src: str, dst: str) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(PlanFileError, match=r"a\.plan: cannot write the plan \(No space left"):
        write_plan(path, mission(), **kw)
    assert path.read_text() == old and [p.name for p in tmp_path.iterdir()] == ["a.plan"]
    with pytest.raises(PlanFileError, match=r"cannot write the plan"):
        write_plan(tmp_path / "missing" / "b.plan", mission(), **kw)


def test_reads_a_plan_as_qgc_writes_it(tmp_path: Path) -> None:
    qgc = {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": 15, "firmwareType": 12, "globalPlanAltitudeMode": 1, "hoverSpeed": 5,
            "items": [
                {"AMSLAltAboveTerrain": None, "Altitude": 50, "AltitudeMode": 1,
                 "autoContinue": True, "command": 22, "doJumpId": 1, "frame": 3,
                 "params": [0, 0, 0, None, 47.633127690000002, -122.08867133, 50],
                 "type": "SimpleItem"},
                {"autoContinue": True, "command": 20, "doJumpId": 2, "frame": 2,
                 "params": [0, 0, 0, 0, 0, 0, 0], "type": "SimpleItem"},
            ],
            "plannedHomePosition": [47.632939716176864, -122.08905141, 40],
            "vehicleType": 2, "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }  # fmt: skip
    f = tmp_path / "qgc.plan"
    f.write_text(json.dumps(qgc))
    takeoff, rtl = read_plan(f)
    assert (takeoff.command, takeoff.frame) == (22, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    assert (takeoff.x, takeoff.y, takeoff.z) == (476331277, -1220886713, 50.0)
    assert math.isnan(takeoff.param4) and rtl.command == 20 and rtl.frame == M.MAV_FRAME_MISSION


def _plan(**mission: Any) -> dict[str, Any]:
    item = {"autoContinue": True, "command": 16, "doJumpId": 1, "frame": 3,
            "params": [0, 0, 0, None, 47.0, 9.0, 50], "type": "SimpleItem"}  # fmt: skip
    m = {"version": 2, "firmwareType": 3, "plannedHomePosition": [47.0, 9.0, 400], "items": [item]}
    m.update(mission)
    return {"fileType": "Plan", "version": 1, "mission": m}


def _item(**fields: Any) -> dict[str, Any]:
    doc = _plan()
    doc["mission"]["items"][0].update(fields)
    return doc


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ("{", r"not valid JSON"),
        ([], r"a plan is a JSON object, got list"),
        ({**_plan(), "fileType": "Mission"}, r"fileType: must be 'Plan', got 'Mission'"),
        ({**_plan(), "version": 2}, r"version: plan file version 2 is not supported"),
        ({"fileType": "Plan", "version": 1}, r"mission: is missing"),
        (_plan(version=1), r"mission\.version: mission version 1 is not supported"),
        (_plan(plannedHomePosition=[47.0, 9.0]), r"mission\.plannedHomePosition: must be \[lat,"),
        (_plan(items={}), r"mission\.items: must be list"),
        (_item(type="ComplexItem", complexItemType="survey"),
         r"mission\.items\[0\]\.type: ComplexItem \(survey\) is not supported"),
        (_item(type="Waypoint"), r"mission\.items\[0\]\.type: must be 'SimpleItem'"),
        (_item(command="16"), r"mission\.items\[0\]\.command: must be int, got '16'"),
        (_item(autoContinue=1), r"mission\.items\[0\]\.autoContinue: must be bool, got 1"),
        (_item(command=70000), r"mission\.items\[0\]\.command: 70000 is not a MAV_CMD"),
        (_item(params=[0, 0, 0, 0, 47.0, 9.0]),
         r"mission\.items\[0\]\.params: must hold 7 values, got 6"),
        (_item(params=[0, 0, "x", 0, 47.0, 9.0, 5]),
         r"mission\.items\[0\]\.params\[2\]: must be a number or null"),
        (_item(params=[0, 0, 0, 0, None, 9.0, 5]),
         r"mission\.items\[0\]\.params: latitude/longitude .* null"),
        (_item(params=[0, 0, 0, 0, 95.0, 9.0, 5]),
         r"mission\.items\[0\]\.params: \[95, 9\] is not a valid lat, lon"),
        (_item(frame=2, params=[0, 0, 0, 0, 1.5, 0, 0]),
         r"mission\.items\[0\]\.params\[4\]: must be an int32"),
    ],
)  # fmt: skip
def test_read_errors_name_the_file_and_field(tmp_path: Path, doc: Any, message: str) -> None:
    f = tmp_path / "bad.plan"
    f.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    with pytest.raises(PlanFileError, match=r"bad\.plan: " + message):
        read_plan(f)


def test_a_missing_plan_file() -> None:
    with pytest.raises(PlanFileError, match=r"nowhere\.plan: plan file not found"):
        read_plan("nowhere.plan")


def test_write_errors() -> None:
    kw: dict[str, Any] = {"home_latlon_alt": HOME, "autopilot": "ardupilot", "vehicle_type": "ugv"}
    fence = MissionItem(M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mission_type=M.MAV_MISSION_TYPE_FENCE)
    with pytest.raises(PlanFileError, match=r"items\[1\]: mission_type 1 is not a mission item"):
        plan_document([MissionItem.return_to_launch(), fence], **kw)
    inf = MissionItem(M.MAV_CMD_NAV_WAYPOINT, param1=math.inf)
    with pytest.raises(PlanFileError, match=r"items\[0\]: inf cannot be written"):
        plan_document([inf], **kw)
    with pytest.raises(PlanFileError, match=r"autopilot must be one of ardupilot, px4"):
        plan_document([], **{**kw, "autopilot": "inav"})
    with pytest.raises(PlanFileError, match=r"vehicle_type must be one of ugv, fixed_wing"):
        plan_document([], **{**kw, "vehicle_type": "boat"})
    with pytest.raises(PlanFileError, match=r"home_latlon_alt .* is not a valid position"):
        plan_document([], **{**kw, "home_latlon_alt": (95.0, 0.0, 0.0)})
    with pytest.raises(PlanFileError, match=r"cruise_speed_m_s must be > 0"):
        plan_document([], **kw, cruise_speed_m_s=0.0)
