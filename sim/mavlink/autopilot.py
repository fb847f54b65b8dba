"""The flight controller of a simulated autopilot: what the vehicle does in each mode, how it
flies a mission, takes off, lands and returns -- with no MAVLink in it.

The bridge (:mod:`sim.mavlink.vehicle`) turns messages into calls here (:meth:`Autopilot.arm`,
:meth:`Autopilot.set_behaviour`, :meth:`Autopilot.goto`, ...) and reads back the state and the
events (:class:`Event`) each :meth:`Autopilot.step` produces (mission items reached, texts,
landings). The motion itself is the shared kinematic models of :mod:`sim.vehicles`, so a
mission flown here is flown as the in-process fleet flies it:

* fixed-wing: :func:`sim.vehicles.fixed_wing_step` (turns at its radius; passes a waypoint once
  it is behind it); it circles to hold; on the ground it does not move until it takes off;
* multicopter: :func:`sim.vehicles.multicopter_step` (hover to hold);
* UGV: :func:`sim.vehicles.ugv_step` on the terrain's speed field (stops to hold).

Mission execution: NAV_WAYPOINT (param1 hold time, param2 acceptance radius), NAV_TAKEOFF,
NAV_LAND, NAV_LOITER_UNLIM / _TIME / _TURNS, NAV_RETURN_TO_LAUNCH, NAV_DELAY and
CONDITION_DELAY (wait param1 s), DO_CHANGE_SPEED (param2 m/s), DO_JUMP (param1 item, param2
repeats, -1 for ever), DO_SET_HOME; other DO commands are accepted and pass. Every item is
reported reached when it completes (nav and DO alike, as PX4 does, so a GCS that waits for the
last item sees the end). A position of lat = lon = 0 means "here". ArduPilot flavour: item 0 is
home and never flown; a copter armed on the ground enters AUTO only if its first nav item is a
takeoff ("Auto: Missing Takeoff Cmd"). PX4 flavour: a vehicle on the ground takes off to
MIS_TAKEOFF_ALT before its first item. A fixed-wing on the ground climbs out toward its first
item.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from gcs.wire.dialect import outrider as mavlink
from planners.grid import Grid
from sim.mavlink.mission import DO_COMMANDS, MissionItem
from sim.mavlink.modes import Behaviour
from sim.vehicles import (
    FixedWingParams,
    MulticopterParams,
    Target,
    UgvParams,
    VehicleState,
    WaypointFollower,
    fixed_wing_step,
    multicopter_step,
    ugv_step,
)

__all__ = ["Autopilot", "Event", "Home", "Settings"]

G = 9.80665
UGV_EXACT_M = 1e-6  # the UGV passes a waypoint without an acceptance radius through it exactly
_FAR_M = 5000.0  # "straight on": a target this far ahead on the current heading


@dataclass(frozen=True)
class Home:
    """Home: world position [m] and its altitude above mean sea level [m]."""

    x_m: float
    y_m: float
    alt_amsl_m: float


@dataclass(frozen=True)
class Event:
    """Something the bridge reports: ``kind`` is ``reached`` (value: the item seq),
    ``current`` (value: the new current seq), ``text`` (value: (severity, text)),
    ``landed``, ``disarmed``, ``takeoff_done``, ``mission_done``, ``blocked``."""

    kind: str
    value: object = None


@dataclass
class Settings:
    """What the parameters set: speeds [m/s], radii and altitudes [m] (relative to home)."""

    cruise_m_s: float
    acceptance_m: float
    rtl_alt_m: float
    takeoff_alt_m: float
    turn_radius_m: float = 150.0
    climb_rate_m_s: float = 5.0
    auto_takeoff: bool = False  # PX4: take off before the first mission item
    copter_needs_takeoff_item: bool = False  # ArduPilot copter: AUTO from ground needs one


def _same_item(a: MissionItem, b: MissionItem) -> bool:
    """The same instruction (the ``current`` flag and seq aside)."""
    return (a.frame, a.command, a.x, a.y, a.z, a.param1, a.param2, a.param3, a.param4) == (
        b.frame, b.command, b.x, b.y, b.z, b.param1, b.param2, b.param3, b.param4,
    )  # fmt: skip


@dataclass
class _ItemState:
    seq: int = -1
    started_s: float = 0.0
    arrived_s: float | None = None
    anchor: tuple[float, float] | None = None  # "here" for items at lat = lon = 0
    follower: WaypointFollower | None = None


@dataclass
class Autopilot:
    """The simulated flight controller of one vehicle (see the module docstring)."""

    kind: str  # "ugv" | "fixed_wing" | "multicopter"
    flavour: str  # "ardupilot" | "px4"
    state: VehicleState
    home: Home
    grid: Grid
    speed_fraction: NDArray[np.float64]
    settings: Settings
    armed: bool = False
    behaviour: Behaviour = Behaviour.MANUAL
    landed: bool = True
    mission: list[MissionItem] = field(default_factory=list)
    seq: int = 0
    mission_started: bool = False
    mission_done: bool = False
    guided: Target | None = None
    speed_override_m_s: float | None = None
    events: list[Event] = field(default_factory=list)
    yaw_rate_rad_s: float = 0.0
    blocked_reported: bool = False
    _hold: tuple[float, float, float] | None = None
    _item: _ItemState = field(default_factory=_ItemState)
    _jumps: dict[int, int] = field(default_factory=dict)
    _rtl_phase: str = ""
    _takeoff_alt: float | None = None
    _climb_to: float | None = None  # PX4: the takeoff before the first mission item

    # ---- derived
    @property
    def aircraft(self) -> bool:
        return self.kind != "ugv"

    @property
    def cruise_m_s(self) -> float:
        return self.speed_override_m_s or self.settings.cruise_m_s

    @property
    def in_air(self) -> bool:
        return self.aircraft and not self.landed

    @property
    def first_seq(self) -> int:
        return 1 if self.flavour == "ardupilot" else 0

    def nav_count(self) -> int:
        return max(0, len(self.mission) - self.first_seq)

    def text(self, severity: int, text: str) -> None:
        self.events.append(Event("text", (severity, text)))

    # ---- conversions
    def item_xy(self, item: MissionItem) -> tuple[float, float] | None:
        """World position of an item (None: lat = lon = 0, i.e. "here")."""
        if item.x == 0 and item.y == 0:
            return None
        x, y = self.grid.latlon_to_world(item.lat_deg, item.lon_deg)
        return float(x), float(y)

    def item_alt(self, item: MissionItem) -> float | None:
        """Altitude of an item above home [m] (None: not given)."""
        if not math.isfinite(item.z):
            return None
        if item.frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            return item.z - self.home.alt_amsl_m
        return item.z

    # ---- commands
    def arm(self, *, armable: bool) -> str | None:
        """Arm; returns the reason it refused, or None."""
        if self.armed:
            return None
        if not armable:
            return "Arm: Mode not armable"
        self.armed = True
        self.landed = True if self.state.alt_m <= 0.05 else self.landed
        self._hold = (self.state.x_m, self.state.y_m, self.state.alt_m)
        return None

    def disarm(self, *, force: bool = False) -> str | None:
        if not self.armed:
            return None
        if self.in_air and not force:
            return "Disarm: vehicle is flying"
        self.armed = False
        self.state = replace(self.state, speed_m_s=0.0, vz_m_s=0.0)
        if self.in_air:  # forced disarm in flight: it falls
            self.state = replace(self.state, alt_m=0.0)
            self.landed = True
        self.events.append(Event("disarmed"))
        return None

    def set_behaviour(self, behaviour: Behaviour) -> str | None:
        """Switch what the vehicle does; returns the reason it refused, or None."""
        if behaviour is Behaviour.AUTO:
            err = self._can_start_mission()
            if err:
                return err
            if self.mission_done or not self.mission_started:
                self._start_mission_at(
                    max(self.seq, self.first_seq) if not self.mission_done else self.first_seq
                )
            else:
                self._item = _ItemState()
        if behaviour is Behaviour.RTL:
            self._rtl_phase = ""
        if behaviour is Behaviour.TAKEOFF:
            self._takeoff_alt = self.settings.takeoff_alt_m
        if behaviour in (Behaviour.HOLD, Behaviour.MANUAL, Behaviour.GUIDED):
            self._hold = (self.state.x_m, self.state.y_m, self.state.alt_m)
        if behaviour is Behaviour.GUIDED and self.behaviour is not Behaviour.GUIDED:
            self.guided = None
        self.behaviour = behaviour
        return None

    def _can_start_mission(self) -> str | None:
        if self.nav_count() <= 0:
            return "Mission: no mission loaded"
        if (
            self.settings.copter_needs_takeoff_item
            and self.armed
            and self.landed
            and not self._first_nav_is_takeoff()
        ):
            return "Auto: Missing Takeoff Cmd"
        return None

    def _first_nav_is_takeoff(self) -> bool:
        start = self.seq if self.mission_started and not self.mission_done else self.first_seq
        for item in self.mission[max(start, self.first_seq) :]:
            if item.command not in DO_COMMANDS:
                return item.command == mavlink.MAV_CMD_NAV_TAKEOFF
        return False

    def load_mission(self, items: list[MissionItem]) -> None:
        """A new mission list, as the autopilots take one while flying (no jolt):

        * ArduPilot keeps its current index (AP_Mission keeps ``_nav_cmd.index`` across an
          upload): the vehicle flies on to the item now at that index (if there is one; else
          the mission is complete);
        * PX4 takes the current item from the upload (the item sent with ``current = 1``; else
          the first one).

        Progress on the current item (arrival, hold timer) is kept when the item is unchanged.
        A mission not started yet starts at its first item.
        """
        old_items, old_seq = self.mission, self.seq
        self.mission = list(items)
        self._jumps.clear()
        n = len(self.mission)
        if self.flavour == "px4":
            flagged = [i.seq for i in self.mission if i.current == 1 and 0 <= i.seq < n]
            seq = flagged[0] if flagged else 0
        elif self.mission_started and self.first_seq <= old_seq < n:
            seq = old_seq
        else:
            seq = self.first_seq
        if self.nav_count() <= 0:
            seq = 0
        same = (
            0 <= seq < n
            and seq == old_seq
            and old_seq < len(old_items)
            and _same_item(old_items[old_seq], self.mission[seq])
        )
        if not same:
            self._item = _ItemState()
        if self.mission_started and self.nav_count() > 0:
            self.mission_done = False
        else:
            self.mission_started = False
            self.mission_done = False
        self.seq = seq
        self.events.append(Event("current", self.seq))

    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current item (False if there is no such item)."""
        if not self.first_seq <= seq < len(self.mission):
            return False
        self.seq = seq
        self.mission_done = False
        self.mission_started = True
        self._item = _ItemState()
        self.events.append(Event("current", seq))
        return True

    def _start_mission_at(self, seq: int) -> None:
        self.mission_started = True
        self.mission_done = False
        self._jumps.clear()
        self.seq = seq
        self._item = _ItemState()
        self.events.append(Event("current", seq))

    def start_mission(self, first: int | None = None) -> str | None:
        """MISSION_START: AUTO from ``first`` (or the beginning)."""
        err = self._can_start_mission()
        if err:
            return err
        seq = self.first_seq if first is None or first < self.first_seq else first
        if seq >= len(self.mission):
            return "Mission: no such item"
        self._start_mission_at(seq)
        self.behaviour = Behaviour.AUTO
        return None

    def takeoff(self, alt_m: float) -> str | None:
        """Take off to ``alt_m`` above home (ArduPilot GUIDED takeoff / PX4 AUTO.TAKEOFF)."""
        if not self.aircraft:
            return "Takeoff: not an aircraft"
        if not self.armed:
            return "Takeoff: not armed"
        if self.in_air:
            return "Takeoff: already flying"
        if not (math.isfinite(alt_m) and alt_m > 0):
            return "Takeoff: bad altitude"
        self._takeoff_alt = alt_m
        if self.behaviour is Behaviour.GUIDED:
            self.guided = Target(self.state.x_m, self.state.y_m, alt_m)
        else:
            self.behaviour = Behaviour.TAKEOFF
        return None

    def goto(self, x_m: float, y_m: float, alt_m: float | None) -> str | None:
        """Guided target (DO_REPOSITION, SET_POSITION_TARGET_GLOBAL_INT)."""
        if self.aircraft and self.landed:
            return "Guided: not flying (take off first)"
        alt = self.state.alt_m if alt_m is None else alt_m
        self.guided = Target(x_m, y_m, alt if self.aircraft else None)
        return None

    def set_home(self, home: Home) -> None:
        self.home = home

    # ---- stepping
    def step(self, now: float, dt: float) -> None:
        """Advance ``dt`` simulated seconds at time ``now``."""
        if dt <= 0:
            return
        prev_yaw = self.state.yaw_rad
        if not self.armed:
            if self.state.speed_m_s:
                self.state = replace(self.state, speed_m_s=0.0, vz_m_s=0.0)
            self.yaw_rate_rad_s = 0.0
            return
        if (
            self.behaviour is Behaviour.AUTO
            and self.settings.auto_takeoff
            and self.aircraft
            and self.landed
            and self._climb_to is None
        ):
            item = self._current_item()
            if item is not None and item.command != mavlink.MAV_CMD_NAV_TAKEOFF:
                self._climb_to = self.settings.takeoff_alt_m
                self._item = _ItemState(item.seq, now, None, (self.state.x_m, self.state.y_m))
        target, moving = self._target(now)
        if self.aircraft and self.landed:
            wants_up = target is not None and (target.alt_m or 0.0) > 0.05
            if not (moving and wants_up):
                self.state = replace(self.state, speed_m_s=0.0, vz_m_s=0.0)
                self.yaw_rate_rad_s = 0.0
                self._after_step(now)
                return
            self.landed = False
        self.state = self._move(target, dt)
        d = (self.state.yaw_rad - prev_yaw + math.pi) % (2 * math.pi) - math.pi
        self.yaw_rate_rad_s = d / dt
        if self.aircraft and not self.landed and self.state.alt_m <= 0.0 and self.state.vz_m_s < 0:
            self._touchdown()
        self._after_step(now)

    def _after_step(self, now: float) -> None:
        if self.kind == "ugv":
            if self.state.blocked and not self.blocked_reported:
                self.blocked_reported = True
                self.text(mavlink.MAV_SEVERITY_WARNING, "Blocked by terrain")
                self.events.append(Event("blocked"))
            elif not self.state.blocked:
                self.blocked_reported = False
        if self.behaviour is Behaviour.AUTO:
            self._advance_mission(now)

    def _touchdown(self) -> None:
        self.state = replace(self.state, alt_m=0.0, vz_m_s=0.0, speed_m_s=0.0)
        self.landed = True
        self.events.append(Event("landed"))
        self.text(mavlink.MAV_SEVERITY_INFO, "Landed")
        if self.behaviour in (Behaviour.LAND, Behaviour.RTL, Behaviour.AUTO):
            self.disarm(force=True)

    def _move(self, target: Target | None, dt: float) -> VehicleState:
        s = self.state
        v = self.cruise_m_s
        if self.kind == "fixed_wing":
            fw = FixedWingParams(v, self.settings.turn_radius_m, self.settings.climb_rate_m_s)
            return fixed_wing_step(s, target, dt, fw)
        if self.kind == "multicopter":
            return multicopter_step(s, target, dt, MulticopterParams(max_speed_m_s=v))
        p = UgvParams(v)
        new = ugv_step(s, target, dt, p, grid=self.grid, speed_fraction=self.speed_fraction)
        if new.blocked and target is not None:
            # as the in-process fleet does: a leg blocked from off the cell centre (joining a
            # route) is driven from the centre of the cell the UGV is in
            r, c = self.grid.world_to_cell(s.x_m, s.y_m, clip=True)
            cx, cy = self.grid.cell_to_world(int(r), int(c))
            if math.hypot(float(cx) - s.x_m, float(cy) - s.y_m) > 1e-6:
                centre = Target(float(cx), float(cy))
                new = ugv_step(s, centre, dt, p, grid=self.grid, speed_fraction=self.speed_fraction)
        return new

    def _hold_target(self) -> Target | None:
        """What holding means: hover at / stop on the hold point; a fixed-wing circles."""
        if self.kind == "fixed_wing":
            return None
        if self.kind == "ugv":
            return None
        if self._hold is None:
            self._hold = (self.state.x_m, self.state.y_m, self.state.alt_m)
        return Target(self._hold[0], self._hold[1], self._hold[2])

    def _straight_on(self, alt: float | None) -> Target:
        s = self.state
        return Target(
            s.x_m + _FAR_M * math.cos(s.yaw_rad), s.y_m + _FAR_M * math.sin(s.yaw_rad), alt
        )

    def _target(self, now: float) -> tuple[Target | None, bool]:
        """Where to go this step, and whether that means moving (leaving the ground)."""
        b = self.behaviour
        if b is Behaviour.MANUAL:
            if self.kind == "fixed_wing" and self.in_air:
                return self._straight_on(self.state.alt_m), True
            return self._hold_target(), False
        if b is Behaviour.HOLD:
            return self._hold_target(), False
        if b is Behaviour.GUIDED:
            if self.guided is None:
                return self._hold_target(), False
            return self.guided, True
        if b is Behaviour.TAKEOFF:
            return self._takeoff_target(), True
        if b is Behaviour.LAND:
            return Target(self.state.x_m, self.state.y_m, -1.0), False
        if b is Behaviour.RTL:
            return self._rtl_target(), True
        return self._mission_target(now)

    def _takeoff_target(self) -> Target | None:
        alt = self._takeoff_alt if self._takeoff_alt is not None else self.settings.takeoff_alt_m
        if self.in_air and self.state.alt_m >= alt - 0.5:
            self.events.append(Event("takeoff_done"))
            self._hold = (self.state.x_m, self.state.y_m, alt)
            self.behaviour = Behaviour.HOLD
            return self._hold_target()
        if self.kind == "fixed_wing":
            return self._straight_on(alt)
        return Target(self.state.x_m, self.state.y_m, alt)

    def _rtl_target(self) -> Target | None:
        h = self.home
        s = self.state
        if self.kind == "ugv":
            if s.distance_to(h.x_m, h.y_m) <= max(self.settings.acceptance_m, 0.5):
                return None
            return Target(h.x_m, h.y_m)
        alt = max(s.alt_m, self.settings.rtl_alt_m)
        if self.kind == "fixed_wing":
            return Target(h.x_m, h.y_m, self.settings.rtl_alt_m)
        if self._rtl_phase == "" and s.alt_m < self.settings.rtl_alt_m - 0.5:
            return Target(s.x_m, s.y_m, self.settings.rtl_alt_m)
        self._rtl_phase = "return"
        if s.distance_to(h.x_m, h.y_m) <= max(self.settings.acceptance_m, 1.0):
            self._rtl_phase = "land"
            return Target(h.x_m, h.y_m, -1.0)
        return Target(h.x_m, h.y_m, alt)

    # ---- the mission
    def _current_item(self) -> MissionItem | None:
        if not self.mission_started or self.mission_done or self.seq >= len(self.mission):
            return None
        return self.mission[self.seq]

    def _mission_target(self, now: float) -> tuple[Target | None, bool]:
        item = self._current_item()
        if item is None:
            return self._end_target(), False
        st = self._item
        if st.seq != item.seq:
            self._item = st = _ItemState(item.seq, now, None, (self.state.x_m, self.state.y_m))
        cmd = item.command
        if cmd in DO_COMMANDS:
            return self._hold_target(), False
        alt = self.item_alt(item)
        if self._climb_to is not None:
            if self.in_air and self.state.alt_m >= self._climb_to - 0.5:
                self._climb_to = None
            else:
                assert st.anchor is not None  # set with _climb_to, and on every new item
                return Target(st.anchor[0], st.anchor[1], self._climb_to), True
        xy = self.item_xy(item) or st.anchor or (self.state.x_m, self.state.y_m)
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            if not self.aircraft:
                return None, False
            talt = alt if alt is not None else self.settings.takeoff_alt_m
            if self.kind == "fixed_wing":
                return self._straight_on(talt), True
            return Target(self.state.x_m, self.state.y_m, talt), True
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._rtl_target(), True
        if cmd == mavlink.MAV_CMD_NAV_LAND and self.aircraft:
            if self.state.distance_to(*xy) <= max(self._acceptance(item), 2.0):
                return Target(xy[0], xy[1], -1.0), True
            return Target(xy[0], xy[1], self.state.alt_m), True
        if st.arrived_s is not None and self.kind != "fixed_wing":
            return Target(xy[0], xy[1], alt if self.aircraft else None), False
        return Target(
            xy[0], xy[1], (alt if alt is not None else self.state.alt_m) if self.aircraft else None
        ), True

    def _end_target(self) -> Target | None:
        if self.mission and self.mission_done:
            last = self.mission[-1]
            xy = self.item_xy(last)
            if self.kind == "fixed_wing" and xy is not None and self.in_air:
                return Target(xy[0], xy[1], self.state.alt_m)
        return self._hold_target()

    def _acceptance(self, item: MissionItem) -> float:
        if item.command == mavlink.MAV_CMD_NAV_WAYPOINT and item.param2 > 0:
            return float(item.param2)
        if self.kind == "ugv":
            return UGV_EXACT_M  # through each waypoint exactly, like the in-process fleet
        return self.settings.acceptance_m

    def _complete(self, now: float) -> None:
        seq = self.seq
        self.events.append(Event("reached", seq))
        nxt = seq + 1
        if nxt >= len(self.mission):
            self.mission_done = True
            self.events.append(Event("mission_done"))
            self.text(mavlink.MAV_SEVERITY_INFO, f"Mission complete: {seq} reached")
            self._hold = (self.state.x_m, self.state.y_m, self.state.alt_m)
        else:
            self.seq = nxt
            self.events.append(Event("current", nxt))
        self._item = _ItemState()

    def _advance_mission(self, now: float) -> None:
        for _ in range(32):  # DO items complete at once; bound a DO_JUMP loop per step
            item = self._current_item()
            if item is None:
                return
            if not self._item_done(item, now):
                return

    def _item_done(self, item: MissionItem, now: float) -> bool:
        st = self._item
        if st.seq != item.seq:
            self._item = st = _ItemState(item.seq, now, None, (self.state.x_m, self.state.y_m))
        cmd = item.command
        if cmd in (mavlink.MAV_CMD_NAV_DELAY, mavlink.MAV_CMD_CONDITION_DELAY):
            wait = item.param1 if math.isfinite(item.param1) and item.param1 > 0 else 0.0
            if now - st.started_s + 1e-9 < wait:
                return False
            self._complete(now)
            return True
        if cmd == mavlink.MAV_CMD_DO_JUMP:
            return self._do_jump(item, now)
        if cmd in DO_COMMANDS:
            self._do(item)
            self._complete(now)
            return True
        if self._climb_to is not None:
            return False
        s = self.state
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            alt = self.item_alt(item)
            talt = alt if alt is not None else self.settings.takeoff_alt_m
            if not self.aircraft or (self.in_air and s.alt_m >= talt - 0.5):
                self._complete(now)
                return True
            return False
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            if not self.aircraft:
                return self._arrive_and_wait(item, now, 0.0)
            if self.landed:
                self._complete(now)
                return True
            return False
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            h = self.home
            if self.kind == "multicopter":
                done = self.landed
            else:
                done = s.distance_to(h.x_m, h.y_m) <= max(self.settings.acceptance_m, 1.0)
            if done:
                self._complete(now)
            return done
        if cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            self._arrive_and_wait(item, now, math.inf)
            return False
        if cmd == mavlink.MAV_CMD_NAV_LOITER_TIME:
            return self._arrive_and_wait(item, now, max(0.0, item.param1))
        if cmd == mavlink.MAV_CMD_NAV_LOITER_TURNS:
            turns = max(0.0, item.param1) if math.isfinite(item.param1) else 1.0
            lap = 2 * math.pi * self.settings.turn_radius_m / max(self.cruise_m_s, 0.1)
            return self._arrive_and_wait(item, now, turns * lap)
        hold = item.param1 if math.isfinite(item.param1) and self.kind != "fixed_wing" else 0.0
        return self._arrive_and_wait(item, now, max(0.0, hold))

    def _arrive_and_wait(self, item: MissionItem, now: float, wait_s: float) -> bool:
        st = self._item
        if st.arrived_s is None:
            xy = self.item_xy(item) or st.anchor or (self.state.x_m, self.state.y_m)
            if st.follower is None:
                st.follower = WaypointFollower([Target(*xy)], self._acceptance(item))
            st.follower.update(self.state, pass_behind=self.kind == "fixed_wing")
            if not st.follower.done:
                return False
            st.arrived_s = now
            if wait_s > 0:
                self._hold = (xy[0], xy[1], self.state.alt_m)
        if now - st.arrived_s + 1e-9 < wait_s:
            return False
        self._complete(now)
        return True

    def _do_jump(self, item: MissionItem, now: float) -> bool:
        target = int(item.param1)
        repeats = int(item.param2) if math.isfinite(item.param2) else 0
        done = self._jumps.get(item.seq, 0)
        if (repeats < 0 or done < repeats) and self.first_seq <= target < len(self.mission):
            self._jumps[item.seq] = done + 1
            self.events.append(Event("reached", item.seq))
            self.seq = target
            self._item = _ItemState()
            self.events.append(Event("current", target))
            return True
        self._complete(now)
        return True

    def _do(self, item: MissionItem) -> None:
        if item.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and item.param2 > 0:
            self.speed_override_m_s = float(item.param2)
        elif item.command == mavlink.MAV_CMD_DO_SET_HOME:
            if item.param1 == 1 or (item.x == 0 and item.y == 0):
                self.home = Home(
                    self.state.x_m, self.state.y_m, self.home.alt_amsl_m + self.state.alt_m
                )
            else:
                xy = self.item_xy(item)
                if xy is not None:
                    self.home = Home(
                        xy[0], xy[1], item.z if math.isfinite(item.z) else self.home.alt_amsl_m
                    )
