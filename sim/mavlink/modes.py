"""Flight modes of the simulated autopilots: ArduPilot's custom-mode numbers per vehicle type
(Copter, Plane, Rover) and PX4's main/sub mode encoding, each mapped to what the simulated
vehicle does in it (:class:`Behaviour`).

ArduPilot's numbers are its ``mode.h`` ones (the same as pymavlink's ``mavutil`` tables); a PX4
``custom_mode`` is ``main_mode << 16 | sub_mode << 24`` (PX4's ``px4_custom_mode.h``). Modes the
simulator has no pilot for (manual, stabilised) hold position (aircraft: fly level on; the
fixed-wing keeps its heading).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from gcs.wire.modes import px4_custom_mode

__all__ = [
    "Behaviour",
    "ModeEntry",
    "ModeTable",
    "mode_table",
    "px4_custom_mode",
]


class Behaviour(StrEnum):
    MANUAL = "manual"  # no pilot: copter/rover hold, fixed-wing flies straight and level
    HOLD = "hold"  # copter hovers, rover stops, fixed-wing circles
    AUTO = "auto"  # fly the mission
    GUIDED = "guided"  # go to the guided target and hold there
    RTL = "rtl"  # return home (copter lands, fixed-wing circles home, rover stops)
    LAND = "land"  # descend and land where it is
    TAKEOFF = "takeoff"  # climb to the takeoff altitude, then hold


@dataclass(frozen=True)
class ModeEntry:
    name: str
    custom_mode: int
    behaviour: Behaviour
    armable: bool = True


class ModeTable:
    """The modes of one autopilot flavour and vehicle type."""

    def __init__(self, entries: list[ModeEntry], *, initial: str, hold: str, px4: bool) -> None:
        self.entries = tuple(entries)
        self.by_number = {e.custom_mode: e for e in entries}
        self.by_name = {e.name: e for e in entries}
        self.initial = self.by_name[initial]
        self.hold = self.by_name[hold]
        self.px4 = px4

    def for_behaviour(self, behaviour: Behaviour) -> ModeEntry:
        """The first mode of the table that does ``behaviour``."""
        for e in self.entries:
            if e.behaviour is behaviour:
                return e
        raise KeyError(behaviour)

    def lookup(self, custom_mode: int) -> ModeEntry | None:
        e = self.by_number.get(custom_mode)
        if e is None and self.px4 and (custom_mode >> 16) & 0xFF not in (0, 4):
            # PX4 non-AUTO main modes ignore the sub mode
            e = self.by_number.get(custom_mode & 0x00FF0000)
        return e


B = Behaviour

_COPTER = [
    ModeEntry("STABILIZE", 0, B.MANUAL),
    ModeEntry("ALT_HOLD", 2, B.MANUAL),
    ModeEntry("AUTO", 3, B.AUTO, armable=False),  # armable only with AUTO_OPTIONS bit 0
    ModeEntry("GUIDED", 4, B.GUIDED),
    ModeEntry("LOITER", 5, B.HOLD),
    ModeEntry("RTL", 6, B.RTL, armable=False),
    ModeEntry("LAND", 9, B.LAND, armable=False),
    ModeEntry("POSHOLD", 16, B.HOLD),
    ModeEntry("BRAKE", 17, B.HOLD),
    ModeEntry("SMART_RTL", 21, B.RTL, armable=False),
]
_PLANE = [
    ModeEntry("MANUAL", 0, B.MANUAL),
    ModeEntry("CIRCLE", 1, B.HOLD),
    ModeEntry("STABILIZE", 2, B.MANUAL),
    ModeEntry("FBWA", 5, B.MANUAL),
    ModeEntry("FBWB", 6, B.MANUAL),
    ModeEntry("CRUISE", 7, B.MANUAL),
    ModeEntry("AUTO", 10, B.AUTO),
    ModeEntry("RTL", 11, B.RTL),
    ModeEntry("LOITER", 12, B.HOLD),
    ModeEntry("TAKEOFF", 13, B.TAKEOFF),
    ModeEntry("GUIDED", 15, B.GUIDED),
]
_ROVER = [
    ModeEntry("MANUAL", 0, B.MANUAL),
    ModeEntry("ACRO", 1, B.MANUAL),
    ModeEntry("STEERING", 3, B.MANUAL),
    ModeEntry("HOLD", 4, B.HOLD),
    ModeEntry("LOITER", 5, B.HOLD),
    ModeEntry("AUTO", 10, B.AUTO),
    ModeEntry("RTL", 11, B.RTL),
    ModeEntry("SMART_RTL", 12, B.RTL),
    ModeEntry("GUIDED", 15, B.GUIDED),
]
_PX4 = [
    ModeEntry("MANUAL", px4_custom_mode(1), B.MANUAL),
    ModeEntry("ALTCTL", px4_custom_mode(2), B.MANUAL),
    ModeEntry("POSCTL", px4_custom_mode(3), B.HOLD),
    ModeEntry("AUTO.TAKEOFF", px4_custom_mode(4, 2), B.TAKEOFF),
    ModeEntry("AUTO.LOITER", px4_custom_mode(4, 3), B.HOLD),
    ModeEntry("AUTO.MISSION", px4_custom_mode(4, 4), B.AUTO),
    ModeEntry("AUTO.RTL", px4_custom_mode(4, 5), B.RTL, armable=False),
    ModeEntry("AUTO.LAND", px4_custom_mode(4, 6), B.LAND, armable=False),
    ModeEntry("ACRO", px4_custom_mode(5), B.MANUAL),
    ModeEntry("OFFBOARD", px4_custom_mode(6), B.GUIDED),
    ModeEntry("STABILIZED", px4_custom_mode(7), B.MANUAL),
]

PX4_MAIN_AUTO = 4


def mode_table(autopilot: str, kind: str) -> ModeTable:
    """Modes of ``autopilot`` (``"ardupilot"`` | ``"px4"``) on a ``kind`` of vehicle."""
    if autopilot == "px4":
        # PX4 boots in Hold (AUTO.LOITER); a rover "holds" by stopping
        return ModeTable(_PX4, initial="AUTO.LOITER", hold="AUTO.LOITER", px4=True)
    if kind == "multicopter":
        return ModeTable(_COPTER, initial="STABILIZE", hold="LOITER", px4=False)
    if kind == "fixed_wing":
        return ModeTable(_PLANE, initial="MANUAL", hold="LOITER", px4=False)
    return ModeTable(_ROVER, initial="MANUAL", hold="HOLD", px4=False)
