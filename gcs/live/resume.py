"""Resuming a mission whose GCS died (``outrider gcs --resume RUN_DIR``, issue 15).

The mission log is the GCS's memory. The controller is deterministic, so re-running every
logged input through a controller built from the logged mission text
(:func:`gcs.observe.replay.rerun`, the machinery of ``replay --verify``) puts it exactly in the
state the dead GCS's controller was in after its last logged step: belief, detected threats,
route and committed prefix, plans, regions, the planners' random streams and trees. A re-run
that decides differently from the log (another Outrider version) refuses the resume.

What the live loop needs besides the controller is read from the same log
(:func:`resume_state`): the mission clock (the UGV's ``time_boot`` at mission time 0, logged
as a ``mission_clock`` event), the time of the last step, the UGV's mission numbering (the
vehicle-mission index of the current route's first waypoint, from the route commands'
``continues_from``), each vehicle's odometer and the last commands sent (the UGV's route and
each UAV's plan), which are what the vehicles should be flying.

The resumed GCS then reconnects, downloads each vehicle's mission and compares it with the
last command (:class:`gcs.live.loop.LiveGcs`): a vehicle flying its mission (armed, in its
mission mode) whose mission ends with that command is left alone (no upload); one flying
another mission (a command the dead GCS sent after its last flush) gets the command again
as a re-upload that keeps the item it flies to; a vehicle that stopped flying its mission (its
GCS failsafe acted, or it landed) is started again on the rest of its command, from the item
it was flying to -- never sent back to an item it had passed.

What the vehicles do while no GCS is up is the autopilot's business: ArduPilot's GCS failsafe
(``FS_GCS_ENABLE`` on Rover and Copter, ``FS_GCS_ENABL`` on Plane; off by default in all
three) acts after ``FS_GCS_TIMEOUT`` seconds (5 s default on Rover/Copter; Plane uses
``FS_LONG_TIMEOUT``) without GCS heartbeats: with it off, vehicles keep flying AUTO; with it
on, Rover holds or returns, Copter returns or lands, Plane returns (``FS_GCS_ENABL``/
``FS_LONG_ACTN``) -- and on Rover and Copter ``FS_OPTIONS`` can make it continue in AUTO. A
resume finds such a vehicle out of its mission mode and starts it again on its current
command.

The resumed GCS writes the next segment of the log (``gcs.1.mcap`` beside ``gcs.mcap``, with
the same epoch, so mission times continue; :func:`gcs.observe.log.read_log` reads the segments
as one mission), and ``replay --verify`` re-runs the whole mission across the restart.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from gcs.observe.log import MissionLogData
from planners.errors import ValidationError

__all__ = ["MISSION_CLOCK_EVENT", "ResumeState", "resume_state"]

#: The event that records the mission clock: ``{"t0_boot_s": the UGV's time_boot at mission
#: time 0}``, logged at the first step and again when the UGV's clock restarts.
MISSION_CLOCK_EVENT = "mission_clock"


@dataclass(frozen=True)
class ResumeState:
    """What a resumed live loop starts from (:func:`resume_state`)."""

    now_s: float  # mission time of the last logged step
    t0_boot_s: float  # the UGV's time_boot at mission time 0
    steps: int
    route_versions: int
    uav_plans: int
    ugv_base: int  # vehicle-mission index of the current route's first waypoint
    odometers: tuple[float, ...]  # per vehicle, controller order
    last_xy: tuple[tuple[float, float] | None, ...]
    route_xy: tuple[tuple[float, float], ...]  # the last UGV route command's waypoints
    plans_xyz: dict[int, tuple[tuple[float, float, float], ...]] = field(default_factory=dict)
    estimated_exposure: float = 0.0
    segment: int = 1  # the segment the resumed GCS writes


def resume_state(data: MissionLogData, n_vehicles: int) -> ResumeState:
    """The live loop's state after the last step logged in ``data`` (module docstring);
    :class:`ValidationError` if the log cannot be resumed (no step, no mission clock, or the
    mission ended)."""
    where = data.path
    if not data.steps:
        raise ValidationError(f"{where}: no controller step was logged; nothing to resume")
    if data.summary is not None:
        how = "reached its goal" if data.summary.get("reached_goal") else "ended"
        raise ValidationError(
            f"{where}: the mission {how} (the log has its summary); nothing to resume"
        )
    clocks = [e for e in data.events if e.get("kind") == MISSION_CLOCK_EVENT]
    if not clocks:
        raise ValidationError(
            f"{where}: no {MISSION_CLOCK_EVENT!r} event (a log of an Outrider before resume "
            "existed): the mission clock cannot be recovered"
        )
    t0 = float(clocks[-1]["data"]["t0_boot_s"])
    last_in = data.steps[-1][0]
    odo = [0.0] * n_vehicles
    xy: list[tuple[float, float] | None] = [None] * n_vehicles
    for inp, _ in data.steps:
        for t in inp.get("telemetry", ()):
            i = int(t["vehicle"])
            if 0 <= i < n_vehicles:
                odo[i] = float(t.get("odometer_m", odo[i]))
                xy[i] = (float(t["x_m"]), float(t["y_m"]))
    base, versions = 0, 0
    route: tuple[tuple[float, float], ...] = ()
    plans: dict[int, tuple[tuple[float, float, float], ...]] = {}
    n_plans = 0
    for _, out in data.steps:
        ugv: dict[str, Any] | None = out.get("ugv")
        if ugv is not None:
            base = 0 if versions == 0 else base + int(ugv.get("continues_from") or 0)
            versions += 1
            route = tuple((float(x), float(y)) for x, y in ugv["waypoints_xy"])
        for c in out.get("uavs", ()):
            n_plans += 1
            plans[int(c["uav"])] = tuple(
                (float(x), float(y), float(z)) for x, y, z in c["waypoints_xyz"]
            )
    if not route:
        raise ValidationError(f"{where}: no UGV route was ever sent; nothing to resume")
    est = 0.0
    if data.status:
        est = float(data.status[-1].get("estimated_exposure", 0.0) or 0.0)
    return ResumeState(
        now_s=float(last_in["now_s"]),
        t0_boot_s=t0,
        steps=len(data.steps),
        route_versions=versions,
        uav_plans=n_plans,
        ugv_base=base,
        odometers=tuple(odo),
        last_xy=tuple(xy),
        route_xy=route,
        plans_xyz=plans,
        estimated_exposure=est,
        segment=len(data.segments) if data.segments else 1,
    )
