"""The GCS in real time: :class:`MavlinkFleet` + :class:`MissionController` (``outrider gcs``).

One loop, on the caller's thread:

1. read the vehicles' states (:meth:`VehicleLink.state`), the payload reports (footprints,
   their observed log-rates, threat detections: :class:`PayloadAssembler` puts the pieces
   of one footprint back together) and the link events;
2. every ``step_period_s`` of mission time, call ``controller.step(now, telemetry,
   observations)`` -- mission time is the UGV's own clock (``time_boot`` of its telemetry,
   from the moment the mission started), so a simulator's ``--speedup`` is followed without
   being told and a real vehicle's time is the mission's;
3. hand the commands to one sender thread per vehicle (the loop never waits on a radio):
   the UGV's route as a mission that keeps the waypoints it is driving on (never a stop or a
   turn back), each UAV's new plan as a mission that replaces what is ahead of it;
4. log inputs, outputs, positions, routes and belief layers (:class:`gcs.observe.log.MissionLog`),
   draw the Rerun view (:class:`gcs.observe.view.MissionView`), print a status block.

Operator inputs (:mod:`gcs.live.operator`: from Foxglove, :mod:`gcs.live.foxglove_server`, or
``outrider ctl``) are taken from the desk at each step and go into that step's controller
call and its logged input; their outcomes are events (``/gcs/events``, ``/gcs/log``). An
operator's end of the mission ends it as at the goal, and the run says why.

Start: wait for every vehicle of the mission and its position; plan; upload and start every
vehicle as its autopilot wants (:meth:`Vehicle.fly_mission`: arm, take off, AUTO / mission).
End: the UGV within ``goal_tolerance_m`` of its goal -- UAVs return to launch, the UGV holds.
Abort (Ctrl-C, SIGTERM, ``max_time_s``): the same, and the run says it was aborted.
A UAV whose link is lost is reported inactive to the controller (its regions go to the
others) until it speaks again; while the UGV's link is lost nothing is planned (observations
wait and are applied when it is back).

Mission re-uploads (why they are shaped so): ArduPilot keeps the index of the item it flies
across an upload and PX4 starts at the item flagged current, so a new mission keeps every item
before the current index and flags that index; on PX4 a DO_SET_MISSION_CURRENT then names the
item it moved on to meanwhile, on ArduPilot nothing is sent (a set-current from the GCS can be
stale by the time it arrives, and would send the vehicle one item back). On PX4 a vehicle
that reaches the flagged item while the upload runs is sent back to it for a moment (PX4
restarts at the flag when the upload completes) until the set-current arrives. UAV missions
would grow by a plan every cycle; once the current index passes ``compact_after`` the mission
is rebased in two uploads that never point the vehicle anywhere but at its current target
(:meth:`_Sender._send_uav`).
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from gcs.clock import Clock, UnixClock, WallClock
from gcs.controller import (
    MissionController,
    Observation,
    OperatorInput,
    OperatorOutcome,
    StepResult,
    Telemetry,
)
from gcs.link import MissionItem, Vehicle, VehicleLink, VehicleState
from gcs.link.errors import LinkError, VehicleNotFound
from gcs.link.events import LinkLostEvent, LinkRecoveredEvent, VehicleRebooted
from gcs.link.messages import Footprint as FootprintMsg
from gcs.link.messages import FootprintRates, ThreatDetection
from gcs.link.modes import Autopilot, Role
from gcs.link.stored import first_mismatch
from gcs.live.operator import OperatorDesk
from gcs.live.resume import MISSION_CLOCK_EVENT, ResumeState
from gcs.observe.qgc_plan import write_plan
from gcs.records import encode_input, encode_output
from planners.belief import Footprint, Threat
from planners.errors import ValidationError
from planners.grid import Grid

__all__ = [
    "GcsOptions",
    "GcsResult",
    "LiveGcs",
    "PayloadAssembler",
]

log = logging.getLogger(__name__)

UAV_TYPES = ("fixed_wing", "multicopter")


# ---- payload reports -> observations ----------------------------------------------------------


@dataclass
class _Pending:
    fp: FootprintMsg
    uav: int
    chunks: dict[int, FootprintRates] = field(default_factory=dict)
    threats: dict[int, tuple[Threat, float]] = field(default_factory=dict)  # with confidence


class PayloadAssembler:
    """Puts one footprint's report back together: OUTRIDER_FOOTPRINT, its
    OUTRIDER_FOOTPRINT_RATES chunks and the OUTRIDER_THREAT_DETECTIONs that follow it.

    A footprint is complete when all its chunks and detections arrived; one still incomplete
    when the same payload's next footprint arrives (a message was lost) is applied with what
    arrived: coverage only if a rate chunk is missing. Footprints never heard at all are counted
    from the gaps in each payload's ``footprint_seq`` (``counts["missed"]``: what the link lost
    of the sensing). Detections that arrive on their own
    are passed on with radius 0 (no cell observed). Rates for a window that is not this
    grid's footprint window (the payload uses another grid) are not used: coverage only, and a
    warning once.
    """

    def __init__(self, grid: Grid, uav_of_sysid: Mapping[int, int]) -> None:
        self.grid = grid
        self.uav_of_sysid = dict(uav_of_sysid)
        self._pending: dict[int, _Pending] = {}
        self._warned = False
        self._last_seq: dict[int, int] = {}  # per payload: the last footprint_seq heard
        # missed: footprints never heard (gaps in footprint_seq; a payload that rebooted
        # counts from 1 again)
        self.counts = {
            "footprints": 0, "incomplete": 0, "detections": 0, "foreign": 0, "missed": 0,
        }  # fmt: skip

    def feed(self, messages: Sequence[object]) -> list[Observation]:
        out: list[Observation] = []
        for m in messages:
            sysid = getattr(m, "sysid", None)
            uav = self.uav_of_sysid.get(sysid) if isinstance(sysid, int) else None
            if uav is None:
                self.counts["foreign"] += 1
                continue
            assert isinstance(sysid, int)
            pending = self._pending.get(sysid)
            if isinstance(m, FootprintMsg):
                last = self._last_seq.get(sysid)
                if last is not None and m.footprint_seq > last:
                    self.counts["missed"] += m.footprint_seq - last - 1
                self._last_seq[sysid] = m.footprint_seq
                if pending is not None:
                    self.counts["incomplete"] += 1
                    out.append(self._observation(pending))
                pending = self._pending[sysid] = _Pending(m, uav)
            elif isinstance(m, FootprintRates):
                if pending is None or pending.fp.footprint_seq != m.footprint_seq:
                    continue  # rates of a footprint already applied (or never seen)
                pending.chunks[m.chunk] = m
            elif isinstance(m, ThreatDetection):
                self.counts["detections"] += 1
                threat = self._threat(m)
                if threat is None:
                    continue
                conf = float(m.confidence)
                if pending is not None and abs(pending.fp.time_boot_s - m.time_boot_s) < 1e-3:
                    pending.threats[threat.threat_id] = (threat, conf)
                else:
                    out.append(
                        Observation(uav, threat.x_m, threat.y_m, 0.0, None, (threat,), (conf,))
                    )
                    continue
            else:
                continue
            if pending is not None and self._complete(pending):
                out.append(self._observation(pending))
                del self._pending[sysid]
        return out

    def flush(self) -> list[Observation]:
        """Whatever is still pending, applied as it is."""
        out = [self._observation(p) for p in self._pending.values()]
        self._pending.clear()
        return out

    @staticmethod
    def _complete(p: _Pending) -> bool:
        return len(p.chunks) >= p.fp.rate_chunks and len(p.threats) >= p.fp.n_detections

    def _threat(self, m: ThreatDetection) -> Threat | None:
        x, y = self.grid.latlon_to_world(m.latitude_deg, m.longitude_deg)
        try:
            return Threat(int(m.threat_id), float(x), float(y), m.radius_m, m.multiplier)
        except ValidationError as exc:
            log.warning("threat detection %d from system %d ignored: %s", m.threat_id, m.sysid, exc)
            return None

    def _observation(self, p: _Pending) -> Observation:
        self.counts["footprints"] += 1
        fp = p.fp
        x0, y0 = self.grid.latlon_to_world(fp.latitude_deg, fp.longitude_deg)
        x, y = float(x0), float(y0)
        mu = None
        if fp.rate_chunks > 0 and len(p.chunks) >= fp.rate_chunks:
            mu = self._rates(p, x, y)
        threats = tuple(t for t, _ in p.threats.values())
        conf = tuple(c for _, c in p.threats.values())
        complete = len(p.threats) >= fp.n_detections  # else a detection was lost on the way
        return Observation(p.uav, x, y, fp.radius_m, mu, threats, conf, complete)

    def _rates(self, p: _Pending, x: float, y: float) -> np.ndarray | None:
        window = Footprint.disc(self.grid, x, y, p.fp.radius_m)
        first = next(iter(p.chunks.values()))
        if window is None or (
            window.rows.start != first.row0
            or window.cols.start != first.col0
            or window.mask.shape != (first.rows, first.cols)
        ):
            if not self._warned:
                self._warned = True
                log.warning(
                    "payload of system %d reports rates on a window that is not this grid's "
                    "footprint window; using coverage only",
                    p.fp.sysid,
                )
            return None
        values = np.full(first.rows * first.cols, np.nan)
        for c in p.chunks.values():
            vals = np.array([np.nan if v is None else v for v in c.log_rates], dtype=float)
            end = min(c.first + len(vals), values.size)
            values[c.first : end] = vals[: end - c.first]
        mu = values.reshape(first.rows, first.cols)
        if not np.all(np.isfinite(mu[window.mask])):
            return None
        return np.where(window.mask, mu, 0.0)


# ---- one thread per vehicle for the slow radio work ----------------------------------------


@dataclass(frozen=True)
class _Job:
    kind: str  # "start" | "route" | "plan" | "finish"
    items: tuple[MissionItem, ...] = ()
    base: int = 0  # route: vehicle mission index of the route's first waypoint
    action: Callable[[], None] | None = None


class _Sender:
    """Runs one vehicle's uploads and commands in order, the newest plan superseding any
    not yet started.

    A start that fails (the vehicle refused to arm or to change mode for longer than the
    start sequence retries, or the link dropped) is tried again every ``retry_s`` (seconds of
    ``clock``: the fleet's mission clock) for as long as the mission runs, with the mission
    the vehicle should fly by then (plans and routes that arrive meanwhile are folded into
    it); meanwhile :attr:`failed` is set and the GCS reports the vehicle inactive to the
    controller."""

    def __init__(
        self,
        name: str,
        vehicle: VehicleLink,
        *,
        compact_after: int,
        takeoff_alt: float,
        clock: Clock | None = None,
        retry_s: float = 10.0,
        start_timeout_s: float = 120.0,
    ):
        self.name = name
        self.vehicle = vehicle
        self.compact_after = compact_after
        self.takeoff_alt = takeoff_alt
        self.clock = clock or WallClock()
        self.retry_s = retry_s
        self.start_timeout_s = start_timeout_s
        self._cond = threading.Condition()
        self._job: _Job | None = None
        self._queue: list[_Job] = []  # start / finish jobs, never superseded
        self._busy = False
        self._stop = False
        self.started = threading.Event()
        self.start_submitted = False  # a start job was handed over (it may still be running)
        self.failed = False  # a start failed and is being retried
        self.start_tries = 0
        self.start_failures: list[str] = []
        self._pending: list[MissionItem] | None = None  # the mission to start with
        self._retry_at: float | None = None
        self.errors: list[str] = []
        self.sent = 0
        self.superseded = 0
        self._thread = threading.Thread(target=self._run, name=f"gcs-send-{name}", daemon=True)
        self._thread.start()

    def submit(self, job: _Job) -> None:
        with self._cond:
            if job.kind == "start":
                self.start_submitted = True
            if job.kind in ("start", "finish"):
                self._queue.append(job)
            else:
                if self._job is not None:
                    self.superseded += 1
                self._job = job
            self._cond.notify()

    def idle(self) -> bool:
        with self._cond:
            return not self._busy and self._job is None and not self._queue

    def close(self, timeout_s: float = 10.0) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join(timeout_s)

    def _next(self) -> _Job | None:
        """The next job (under the lock): queued ones first, then a due start retry, then
        the newest plan; None to stop."""
        while True:
            if self._queue:
                return self._queue.pop(0)
            if self._stop:
                return None
            now = self.clock.now()
            retry = self._retry_at is not None and self._pending is not None
            if retry and self._job is None and now >= (self._retry_at or 0.0):
                self._retry_at = None
                return _Job("start", tuple(self._pending or ()))
            if self._job is not None:
                job, self._job = self._job, None
                return job
            # (the retry time is in clock seconds, which a speedup shortens: poll for it)
            self._cond.wait(None if not retry else 0.05)

    def _run(self) -> None:
        while True:
            with self._cond:
                job = self._next()
                if job is None:
                    return
                self._busy = True
            try:
                self._do(job)
            except (LinkError, ValidationError) as exc:
                msg = f"{self.name}: {job.kind} failed: {exc}"
                log.warning("%s", msg)
                if job.kind == "start":
                    self._start_failed(job, msg)
                else:
                    self.errors.append(msg)
            except Exception as exc:  # a sender must not die silently
                log.exception("%s: %s failed", self.name, job.kind)
                self.errors.append(f"{self.name}: {job.kind} failed: {exc!r}")
            finally:
                with self._cond:
                    self._busy = False

    def _start_failed(self, job: _Job, msg: str) -> None:
        with self._cond:
            self.failed = True
            self.start_failures.append(msg)
            if self._pending is None:
                self._pending = list(job.items)
            self._retry_at = self.clock.now() + self.retry_s
        log.warning("%s: not started; trying again in %g s", self.name, self.retry_s)

    def _fold(self, job: _Job) -> None:
        """A route or plan for a vehicle whose start failed: the mission it starts with."""
        with self._cond:
            if self._pending is None:
                return
            if job.kind == "route":
                self._pending = self._pending[: job.base] + list(job.items)
            elif job.kind == "plan":
                self._pending = list(job.items)

    def _do(self, job: _Job) -> None:
        v = self.vehicle
        if job.kind == "start":
            self.start_tries += 1
            v.fly_mission(
                job.items, takeoff_altitude_m=self.takeoff_alt, timeout_s=self.start_timeout_s
            )
            with self._cond:
                self.failed, self._pending, self._retry_at = False, None, None
            if self.start_tries > 1:
                log.warning("%s: started at try %d", self.name, self.start_tries)
            self.started.set()
        elif job.kind == "finish":
            assert job.action is not None
            job.action()
        elif not self.started.is_set():
            self._fold(job)  # not flying yet: the start (or its retry) carries the plan
            return
        elif job.kind == "route":
            self._send_route(job)
        elif job.kind == "plan":
            self._send_uav(job)
        self.sent += 1

    def _upload(
        self,
        items: Sequence[MissionItem],
        current: int,
        *,
        verify: bool = True,
        confirm: bool = True,
        reached_mark: int | None = None,
    ) -> None:
        """Upload with ``current`` flagged as the item to fly to.

        ArduPilot keeps the index it flies across an upload, and the new missions are numbered
        so that this index stays right: nothing more is sent (a DO_SET_MISSION_CURRENT from
        here could only be stale -- the vehicle may have moved on while its MISSION_CURRENT
        was on the way -- and would send it one item back). PX4 starts an uploaded mission at
        the flagged item, which may be one the vehicle reached while the upload ran: with
        ``confirm``, the item after the last one reported reached since ``reached_mark`` (the
        vehicle's :attr:`~gcs.link.vehicle.Vehicle.reached_count` when ``current`` was read)
        is named with DO_SET_MISSION_CURRENT -- before the read-back (``verify``), which on a
        slow link takes as long as the upload, while the vehicle flies back to the flagged item.
        """
        v = self.vehicle
        late_check = verify and confirm and v.autopilot is not Autopilot.ARDUPILOT
        if isinstance(v, Vehicle):
            v.upload_mission(items, current_index=current, verify=verify and not late_check)
        else:
            v.upload_mission(items, verify=verify)
            late_check = False  # the MAVSDK backend verifies inside its upload
        if not confirm or v.autopilot is Autopilot.ARDUPILOT:
            return
        if isinstance(v, Vehicle) and reached_mark is not None:
            passed = [i for i in v.reached_since(reached_mark) if i >= current]
            if passed:
                current = min(max(passed) + 1, len(items) - 1)
        # a MISSION_CURRENT further on than that is the old mission's progress (a lost
        # MISSION_ITEM_REACHED), at the same index in the new one
        now_at = v.state().mission_index
        if now_at is not None and current < now_at < len(items):
            current = now_at
        v.set_mission_current(current)
        if late_check:
            why = first_mismatch(items, v.download_mission(), v.autopilot, v.kind)
            if why is not None:
                raise LinkError(f"{self.name}: the mission read back differs: {why}")

    def _reached_mark(self) -> int | None:
        return getattr(self.vehicle, "reached_count", None)

    def _send_route(self, job: _Job) -> None:
        """The UGV: the mission onboard up to where the new route joins it (:func:`_join`,
        from the item the UGV drives to on), then the route from there; it carries on at the
        item it is driving to, along the legs it was given (a waypoint is never cut: a UGV
        turned toward a later waypoint from the middle of a leg can meet ground it cannot
        cross). ``job.base`` (the item the GCS counted the route's first waypoint to be) is
        where the route starts if it joins nowhere."""
        mark = self._reached_mark()
        old = list(self.vehicle.mission_items or ())
        route = list(job.items)
        st = self.vehicle.state()
        base = min(max(job.base, 0), len(old))
        c = st.mission_index
        join = _join(old, route, base if c is None else max(c, 0))
        if join is not None:
            p, k = join
            items = old[:p] + route[k:]
        else:
            if old and route:
                log.warning(
                    "%s: the new route shares no waypoint with the mission onboard from item %d "
                    "on; it starts at item %d", self.name, c if c is not None else base, base,
                )  # fmt: skip
            items = old[:base] + route
        current = c if c is not None else base
        current = min(max(current, 0), len(items) - 1)
        self._upload(items, current, reached_mark=mark)

    def _send_uav(self, job: _Job) -> None:
        """A UAV: the new plan replaces the item it flies to (a take-off item is kept)."""
        v = self.vehicle
        mark = self._reached_mark()
        old = list(v.mission_items or ())
        st = v.state()
        c = st.mission_index
        if c is None or not 0 <= c < len(old):
            c = len(old)
        if c < len(old) and old[c].command not in (_NAV_WAYPOINT, _NAV_LOITER_UNLIM):
            c += 1  # the take-off (or another non-waypoint item) being flown stays
        plan = list(job.items)
        if c <= self.compact_after or not plan:
            items = old[:c] + plan
            self._upload(items, min(c, len(items) - 1), verify=False, reached_mark=mark)
            return
        # rebase: first make item 0 the target as well, go there (the same point), then
        # upload the plan alone
        self._upload([plan[0], *old[1:c], *plan], c, verify=False, confirm=False)
        v.set_mission_current(0)
        self._upload(plan, 0, verify=False, confirm=False)


_NAV_WAYPOINT = 16  # MAV_CMD_NAV_WAYPOINT
_NAV_LOITER_UNLIM = 17  # MAV_CMD_NAV_LOITER_UNLIM: a held UAV's point (replaced on release)


def _join(
    onboard: Sequence[MissionItem], route: Sequence[MissionItem], start: int
) -> tuple[int, int] | None:
    """Where a UGV route joins a mission: the first item of ``onboard`` from ``start`` on
    that is a waypoint of ``route`` (the same point; the frame may be the autopilot's stored
    form), as (its index in ``onboard``, its index in ``route``); None if none is."""
    at: dict[tuple[int, int, int], int] = {}
    for k, it in enumerate(route):
        at.setdefault((it.command, it.x, it.y), k)
    for p in range(max(start, 0), len(onboard)):
        it = onboard[p]
        hit = at.get((it.command, it.x, it.y))
        if hit is not None:
            return p, hit
    return None


def _unpadded(items: list[MissionItem]) -> list[MissionItem]:
    """A mission read back without the copies of its last item that a MAVLink FTP write pads
    it with (ArduPilot's list cannot shrink that way: :meth:`Vehicle.upload_mission`)."""
    n = len(items)
    while n > 1 and items[n - 1].matches(items[n - 2]):
        n -= 1
    return items[:n]


def _differs(
    onboard: Sequence[MissionItem] | None, sent: Sequence[MissionItem], st: VehicleState
) -> str | None:
    """How the items onboard differ from those sent, as this autopilot stores them
    (:func:`gcs.link.stored.first_mismatch`: ArduPilot keeps frame 6 as 3, NaN yaw as 0, ...);
    None: they are the same."""
    if onboard is None:
        return "its mission could not be read back"
    return first_mismatch(sent, onboard, st.autopilot, st.kind)


def _in_mission_mode(v: VehicleLink, st: VehicleState) -> bool:
    """The vehicle is in the mode that flies its mission (AUTO; PX4's AUTO.MISSION)."""
    modes = getattr(v, "modes", None)
    if modes is not None:
        try:
            return str(st.mode) == str(modes.role_mode(Role.MISSION))
        except LinkError:
            return False
    return str(st.mode).upper() in ("AUTO", "AUTO.MISSION", "MISSION")


# ---- status -----------------------------------------------------------------------------------


class StatusBoard:
    """One line per vehicle (mode, position, mission progress, link), redrawn in place on a
    terminal, printed every ``plain_period_s`` otherwise."""

    def __init__(self, stream: TextIO | None = None, *, plain_period_s: float = 10.0) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.plain_period_s = plain_period_s
        self._lines = 0
        self._last_plain = -math.inf

    def show(self, wall_s: float, lines: Sequence[str]) -> None:
        if self.tty:
            if self._lines:
                self.stream.write(f"\x1b[{self._lines}F")
            for line in lines:
                self.stream.write("\x1b[2K" + line + "\n")
            self._lines = len(lines)
        elif wall_s - self._last_plain >= self.plain_period_s:
            self._last_plain = wall_s
            self.stream.write("\n".join(lines) + "\n")
        self.stream.flush()


# ---- the loop -------------------------------------------------------------------------------


@dataclass(frozen=True)
class GcsOptions:
    """step_period_s : mission seconds between controller steps (the lockstep fleet's dt).
    loop_period_s : wall seconds between looks at the link.
    layers_period_s : mission seconds between belief-layer snapshots (log, view).
    layers_full_rate_s, layers_period_long_s : after this much mission time, the layers come
        every ``layers_period_long_s`` instead (the log's budget: they are three fifths of
        it, and nothing but the picture needs them -- ``replay --verify`` and ``--resume``
        re-run the controller from its logged steps, which stay at full rate).
    compact_after : a UAV mission is rebased when its current index passes this.
    uav_plan_items : a UAV gets the first this many waypoints of each plan (150 m apart:
        ~90 s of flight at 20 m/s, many planning periods; keeps uploads short on a radio).
    max_time_s : abort after this much mission time (None: never).
    observations_per_step : a UAV's payload reports applied at one step at most; more wait
        for the next steps (a payload reports about one footprint a second: a flood of
        reports from one link, a broken payload or an attacker, cannot stall the step).
    observations_waiting : a UAV's reports kept waiting at most; beyond, the oldest are
        dropped and counted (``payload["dropped_backlog"]`` in the result).
    """

    step_period_s: float = 0.5
    loop_period_s: float = 0.01
    connect_timeout_s: float = 30.0
    start_timeout_s: float = 120.0
    layers_period_s: float = 30.0
    layers_full_rate_s: float = 1800.0
    layers_period_long_s: float = 120.0
    fix_period_s: float = 1.0
    status_period_s: float = 1.0
    goal_tolerance_m: float = 15.0
    compact_after: int = 24
    uav_plan_items: int = 12
    max_time_s: float | None = None
    observations_per_step: int = 25
    observations_waiting: int = 500


# what a link refused, frame by frame (gcs.wire.framing.RxCounters): in /gcs/status per
# vehicle (rx_refused, with rx_garbage_bytes) and said on the logger once a minute
REFUSED_COUNTERS = (
    "bad_crc",
    "bad_frame",
    "truncated",
    "unknown_msgid",
    "signature_rejected",
    "invalid_fields",
    "unsigned_ignored",
)


def latency_summary(ms: Sequence[float]) -> dict[str, float]:
    """n, p50, p99 and max of step latencies in ms (empty: n 0)."""
    if not ms:
        return {"n": 0}
    a = np.asarray(ms, dtype=float)
    return {
        "n": int(a.size),
        "p50": round(float(np.percentile(a, 50)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
        "max": round(float(a.max()), 3),
    }


@dataclass
class GcsResult:
    reached_goal: bool
    aborted: str | None
    duration_s: float  # mission time
    t0_boot_s: float  # the UGV's time_boot at the mission's start (its clock)
    steps: int
    replans: int
    route_versions: int
    uav_plans: int
    detections: dict[int, float]
    coverage: float
    estimated_exposure: float
    ugv_distance_m: float
    errors: list[str]
    payload: dict[str, int]
    resume: dict[str, Any] | None = None  # a resumed GCS: what it found and did
    step_ms: dict[str, float] = field(default_factory=dict)  # latency_summary of the steps
    step_parts_ms: dict[str, dict[str, float]] = field(default_factory=dict)  # of their parts
    links: dict[str, dict[str, int]] = field(default_factory=dict)  # _link_counts
    missed_cycles: int = 0  # planning periods UAVs waited for others (max_plans_per_step)
    plan_wait_max_s: float = 0.0
    first_plan_wait_max_s: float = 0.0  # the longest a UAV waited for its first plan
    rss_max_mb: float = 0.0  # the GCS process's peak resident memory

    def as_dict(self) -> dict[str, Any]:
        return {
            **({} if self.resume is None else {"resume": self.resume}),
            "reached_goal": self.reached_goal,
            "aborted": self.aborted,
            "duration_s": round(self.duration_s, 3),
            "t0_boot_s": self.t0_boot_s,
            "steps": self.steps,
            "replans": self.replans,
            "route_versions": self.route_versions,
            "uav_plans": self.uav_plans,
            "detections": {str(k): round(v, 3) for k, v in sorted(self.detections.items())},
            "coverage": round(self.coverage, 4),
            "estimated_exposure": round(self.estimated_exposure, 6),
            "ugv_distance_m": round(self.ugv_distance_m, 1),
            "errors": self.errors,
            "payload": self.payload,
            "step_ms": self.step_ms,
            "step_parts_ms": self.step_parts_ms,
            "links": self.links,
            "missed_cycles": self.missed_cycles,
            "plan_wait_max_s": round(self.plan_wait_max_s, 3),
            "first_plan_wait_max_s": round(self.first_plan_wait_max_s, 3),
            "rss_max_mb": round(self.rss_max_mb, 1),
        }


def _rss_max_mb() -> float:
    """This process's peak resident memory [MB] (0 where the platform does not say)."""
    try:
        import resource
    except ImportError:  # pragma: no cover - not POSIX
        return 0.0
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / 1024.0 if sys.platform != "darwin" else kb / 2**20


class _LayersJob:
    """The belief layers of one step, logged and shown on a thread: float32 copies of
    ``sources`` first (then :attr:`copied` is set, and the controller may change them again),
    the coverage figure, then :meth:`MissionLog.layers` (which hands its display grids and
    compression to a thread of its own) and :meth:`MissionView.layers` (colour images: 0.3 s
    on a whole-country grid). An error is kept for the loop (:meth:`raise_error`)."""

    def __init__(
        self,
        now: float,
        sources: Mapping[str, np.ndarray],
        coverage: np.ndarray,
        est_exposure: float,
        mission_log: Any,
        view: Any,
    ) -> None:
        self.copied = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(
            target=self._run,
            args=(now, sources, coverage, est_exposure, mission_log, view),
            name="gcs-layers",
            daemon=True,
        )
        self.thread.start()

    def _run(
        self,
        now: float,
        sources: Mapping[str, np.ndarray],
        coverage: np.ndarray,
        est_exposure: float,
        mission_log: Any,
        view: Any,
    ) -> None:
        try:
            try:
                layers = {k: np.array(v, dtype=np.float32) for k, v in sources.items()}
                cov = float(np.mean(coverage > 0.5))
            finally:
                self.copied.set()
            if mission_log is not None:
                mission_log.layers(now, layers, copy=False)
            if view is not None:
                view.layers(now, layers)
                view.scalars(now, {"coverage": cov, "estimated_exposure": est_exposure})
        except BaseException as exc:  # kept for the loop, which raises it
            self.error = exc

    def raise_error(self) -> None:
        if self.error is not None:
            exc, self.error = self.error, None
            raise exc


class LiveGcs:
    """One mission over MAVLink (see the module docstring)."""

    def __init__(
        self,
        controller: MissionController,
        world: Any,
        fleet: Any,
        vehicles: Sequence[tuple[str, str]],
        *,
        mission_log: Any | None = None,
        view: Any | None = None,
        status: StatusBoard | None = None,
        options: GcsOptions | None = None,
        clock: Clock | None = None,
        plans_dir: Path | None = None,
        home: Mapping[str, tuple[float, float, float]] | None = None,
        autopilots: Mapping[str, str] | None = None,
        desk: OperatorDesk | None = None,
        resend: Callable[[], set[str]] | None = None,
        resume: ResumeState | None = None,
    ) -> None:
        """vehicles : (name, type) in controller order -- the UGV first, then the UAVs.
        resume : continue the mission a dead GCS logged (:mod:`gcs.live.resume`; the
            controller must be the re-run one): no start, the vehicles' missions read back.
        desk : where operator inputs wait for the next step (None: no operator inputs).
        resend : the topics a live client subscribed to since the last call (their latest
            GeoJSON state is logged again)."""
        if not vehicles or vehicles[0][1] != "ugv" or any(t == "ugv" for _, t in vehicles[1:]):
            raise ValidationError("the GCS drives one UGV (first) and its UAVs")
        self.controller = controller
        self.world = world
        self.grid: Grid = controller.grid
        self.fleet = fleet
        self.names = [n for n, _ in vehicles]
        self.types = [t for _, t in vehicles]
        self.log = mission_log
        self.view = view
        self.status = status
        self.opt = options or GcsOptions()
        self.clock = clock or WallClock()
        self.plans_dir = plans_dir
        self._plan_export_failing = False
        self.autopilots = dict(autopilots or {})
        self._stop = threading.Event()
        self._abort_reason: str | None = None
        self.links: list[VehicleLink] = []
        self.senders: list[_Sender] = []
        self._odo = [0.0] * len(vehicles)
        self._last_xy: list[tuple[float, float] | None] = [None] * len(vehicles)
        self._yaw = [math.pi / 2] * len(vehicles)
        self._ugv_base = 0
        self._ugv_route: tuple[MissionItem, ...] = ()  # the last route command's items
        self._t0: float | None = None
        self._last_boot: float | None = None
        self._now = 0.0
        self._buffer: list[Observation] = []
        self.observations_deferred = 0  # reports left for a later step (observations_per_step)
        self.observations_dropped = 0  # reports dropped (observations_waiting)
        self._steps = 0
        # how long each controller step took on the wall (planning, logging, the hand-off to
        # the senders): the loop's latency, in GcsResult and /gcs/status
        self._perf = WallClock()
        self._unix = UnixClock()
        self.step_ms: list[float] = []
        self.step_parts_ms: dict[str, list[float]] = {}
        self._step_ms_max_since_status = 0.0
        self._route_versions = 0
        self._uav_plans = 0
        self._est_exposure = 0.0
        self._est_last_s: float | None = None
        self._next_layers = 0.0
        self._layers_job: _LayersJob | None = None
        self._outbox: list[tuple[_Sender, _Job]] = []  # a step's jobs, handed over at its end
        self._next_fix = [0.0] * len(vehicles)
        self._next_status = 0.0
        self._link_up = [True] * len(vehicles)
        self.assembler: PayloadAssembler | None = None
        self._rx_prev: dict[int, tuple[int, int]] = {}
        self._rx_prev_status: dict[int, tuple[int, int]] = {}
        self._refused_said: dict[int, tuple[float, int, int, dict[str, int]]] = {}
        self.last_status: dict[str, Any] | None = None  # the last /gcs/status record
        self.desk = desk
        self.resend = resend
        self._geo_latest: dict[str, dict[str, Any]] = {}  # topic -> its latest GeoJSON
        self._next_status_log = 0.0
        self.operator_inputs = 0
        self.resume = resume
        self.resume_report: dict[str, Any] | None = None
        if resume is not None:
            if len(resume.odometers) != len(vehicles):
                raise ValidationError(
                    f"the log to resume has {len(resume.odometers)} vehicles, the mission "
                    f"{len(vehicles)}"
                )
            self._t0 = resume.t0_boot_s
            self._last_boot = resume.t0_boot_s + resume.now_s
            self._now = resume.now_s
            self._steps = resume.steps
            self._route_versions = resume.route_versions
            self._uav_plans = resume.uav_plans
            self._ugv_base = resume.ugv_base
            self._ugv_route = self._ugv_items(resume.route_xy)
            self._odo = list(resume.odometers)
            self._last_xy = list(resume.last_xy)
            self._est_exposure = resume.estimated_exposure
            self._next_layers = resume.now_s

    # -- control from outside (signal handlers) --
    def request_stop(self, reason: str = "interrupted") -> None:
        if self._abort_reason is None:
            self._abort_reason = reason
        self._stop.set()

    # -- helpers --
    def _mission_time(self, ugv: VehicleState) -> float | None:
        boot = ugv.time_boot_s
        if boot is None:
            return None
        t0 = self._t0
        if self._t0 is None:
            self._t0 = boot
        if self._last_boot is not None and boot + 5.0 < self._last_boot:
            # the UGV rebooted: carry mission time on from where it was
            self._t0 = boot - self._now
        if self._t0 != t0 and self.log is not None:  # what a resumed GCS needs to know
            self.log.event(self._now, MISSION_CLOCK_EVENT, {"t0_boot_s": self._t0})
        self._last_boot = boot
        self._now = max(self._now, boot - self._t0)
        return self._now

    def _telemetry_all(self, states: Sequence[VehicleState]) -> list[Telemetry | None]:
        """:meth:`_telemetry` of every vehicle, their positions projected in one call (a
        call per vehicle was a tenth of a 24-UAV GCS's main thread)."""
        known = [
            i for i, st in enumerate(states)
            if st.latitude_deg is not None and st.longitude_deg is not None
        ]  # fmt: skip
        xy: dict[int, tuple[float, float]] = {}
        if known:
            lat = np.array([states[i].latitude_deg for i in known], dtype=np.float64)
            lon = np.array([states[i].longitude_deg for i in known], dtype=np.float64)
            xs, ys = self.grid.latlon_to_world(lat, lon)
            pairs = zip(known, np.atleast_1d(xs), np.atleast_1d(ys), strict=True)
            xy = {i: (float(x), float(y)) for i, x, y in pairs}
        return [self._telemetry(i, st, xy.get(i)) for i, st in enumerate(states)]

    def _telemetry(
        self, i: int, st: VehicleState, xy: tuple[float, float] | None = None
    ) -> Telemetry | None:
        if st.latitude_deg is None or st.longitude_deg is None:
            return None
        if xy is None:
            x0, y0 = self.grid.latlon_to_world(st.latitude_deg, st.longitude_deg)
            xy = (float(x0), float(y0))
        x, y = xy
        if st.heading_deg is not None:
            self._yaw[i] = math.pi / 2 - math.radians(st.heading_deg)
        elif st.velocity_north_m_s is not None and st.velocity_east_m_s is not None:
            if math.hypot(st.velocity_north_m_s, st.velocity_east_m_s) > 0.5:
                self._yaw[i] = math.atan2(st.velocity_north_m_s, st.velocity_east_m_s)
        last = self._last_xy[i]
        if last is not None:
            self._odo[i] += math.hypot(x - last[0], y - last[1])
        self._last_xy[i] = (x, y)
        wp = self._ugv_waypoint(st) if i == 0 else None
        yaw = (self._yaw[i] + math.pi) % (2 * math.pi) - math.pi
        return Telemetry(
            i,
            x,
            y,
            yaw,
            float(st.relative_altitude_m or 0.0),
            self._odo[i],
            # a UAV whose start failed is not scouting: its regions go to the others
            active=bool(st.link_up) and not (i > 0 and self.senders and self.senders[i].failed),
            waypoint_index=wp,
        )

    def _ugv_waypoint(self, st: VehicleState) -> int | None:
        """The waypoint of the last route command the UGV drives to (Telemetry's
        ``waypoint_index``), from the item its MISSION_CURRENT names in the mission last sent
        to it: that item's place in the route, or, for an item before the route joins the
        mission (:func:`_join`), the route's waypoint where it joins. The route may not be
        onboard yet (its upload superseded or under way): a mission onboard and a route
        share the waypoints of the committed prefix, but not always their numbering -- on a
        slow link the UGV can drive past the prefix before the route lands, and the route's
        rest is simplified anew. None: unknown (the controller infers the leg)."""
        idx = st.mission_index
        if idx is None:
            return None
        onboard = self.links[0].mission_items if self.links else None
        if not onboard or not self._ugv_route or not 0 <= idx < len(onboard):
            return max(idx - self._ugv_base, 0)
        join = _join(onboard, self._ugv_route, idx)
        return None if join is None else join[1]

    def _latlon(self, x: float, y: float) -> tuple[float, float]:
        lat, lon = self.grid.world_to_latlon(x, y)
        return float(lat), float(lon)

    def _ugv_items(self, waypoints: Sequence[tuple[float, float]]) -> tuple[MissionItem, ...]:
        return tuple(MissionItem.waypoint(*self._latlon(x, y), 0.0) for x, y in waypoints)

    def _uav_items(
        self, waypoints: Sequence[tuple[float, float, float]]
    ) -> tuple[MissionItem, ...]:
        return tuple(MissionItem.waypoint(*self._latlon(x, y), z) for x, y, z in waypoints)

    def _plan_items(
        self, uav: int, waypoints: Sequence[tuple[float, float, float]]
    ) -> tuple[MissionItem, ...]:
        """What UAV ``uav`` is sent for a command: its plan's first ``uav_plan_items``
        waypoints; a held UAV's one point as NAV_LOITER_UNLIM, so that it stays there (at the
        end of a mission ArduPilot Plane returns to launch)."""
        if uav in self.controller.held and waypoints:
            x, y, z = waypoints[0]
            wp = MissionItem.waypoint(*self._latlon(x, y), z)
            return (dataclasses.replace(wp, command=_NAV_LOITER_UNLIM, param1=0.0),)
        return self._uav_items(waypoints[: self.opt.uav_plan_items])

    # -- start --
    def _connect(self) -> None:
        """Wait (wall time, interruptible) for every vehicle and its position."""
        deadline = self.clock.now() + self.opt.connect_timeout_s
        while True:
            try:
                self.fleet.wait_for_vehicles(timeout_s=0.25)
                break
            except VehicleNotFound:
                if self._stop.is_set():
                    raise KeyboardInterrupt from None
                if self.clock.now() < deadline:
                    continue
                heard = {v.name for v in self.fleet.vehicles()}
                missing = [
                    f"{s.name} on {s.endpoint}" + (f" (sysid {s.sysid})" if s.sysid else "")
                    for s in self.fleet.config.vehicles
                    if s.name not in heard
                ]
                raise VehicleNotFound(
                    f"nothing heard within {self.opt.connect_timeout_s:g} s from "
                    f"{'; '.join(missing)}; heard: {', '.join(sorted(heard)) or 'nobody'}"
                ) from None
        self.links = [self.fleet.vehicle(n) for n in self.names]
        while True:
            states = [v.state() for v in self.links]
            missing = [
                self.names[i]
                for i, s in enumerate(states)
                if s.latitude_deg is None or (i == 0 and s.time_boot_s is None)
            ]
            if not missing:
                break
            if self.clock.now() >= deadline:
                raise LinkError(f"no position from {', '.join(missing)} within the connect timeout")
            if self._stop.wait(0.05):
                raise KeyboardInterrupt
        uav_of_sysid = {}
        for i, st in enumerate(states):
            if i > 0:
                uav_of_sysid[st.sysid] = i
        self.assembler = PayloadAssembler(self.grid, uav_of_sysid)
        alt = self.controller.config.uav_alt_m
        self.senders = [
            _Sender(
                n,
                v,
                compact_after=self.opt.compact_after,
                takeoff_alt=alt if i else 0.0,
                clock=getattr(self.fleet, "clock", None),  # mission time
                start_timeout_s=self.opt.start_timeout_s,
            )
            for i, (n, v) in enumerate(zip(self.names, self.links, strict=True))
        ]
        if self.resume is not None:
            self._reattach(self.resume, states)

    def _reattach(self, r: ResumeState, states: Sequence[VehicleState]) -> None:
        """A resumed GCS: read back each vehicle's mission and leave it, re-upload the last
        command, or start the vehicle again on the rest of it (:mod:`gcs.live.resume`)."""
        report: dict[str, Any] = {"from_s": r.now_s, "vehicles": {}}
        for i, (v, st) in enumerate(zip(self.links, states, strict=True)):
            name, sender = self.names[i], self.senders[i]
            if i == 0:
                expected = list(self._ugv_items(r.route_xy))
            elif i in r.plans_xyz:
                expected = list(self._plan_items(i, r.plans_xyz[i]))
            else:
                expected = []
            try:
                onboard: list[MissionItem] | None = list(v.download_mission())
            except LinkError as exc:
                log.warning("%s: cannot read its mission back: %s", name, exc)
                onboard = None
            flying = bool(st.armed) and _in_mission_mode(v, st)
            if onboard is not None:
                onboard = _unpadded(onboard)
            if i == 0:
                tail = None if onboard is None else onboard[self._ugv_base :]
            else:
                tail = None if onboard is None else onboard[len(onboard) - len(expected) :]
            why = _differs(tail, expected, st)
            same = why is None
            if flying and onboard is not None:
                sender.started.set()
                if same or not expected:
                    action = "kept"
                elif i == 0:
                    action = "re-uploaded"
                    sender.submit(_Job("route", tuple(expected), base=self._ugv_base))
                else:
                    action = "re-uploaded"
                    sender.submit(_Job("plan", tuple(expected)))
            elif expected:
                action = "restarted"
                if i == 0:  # from the waypoint it was driving to: never back
                    k = 0
                    if st.mission_index is not None:
                        k = min(max(st.mission_index - self._ugv_base, 0), len(expected) - 1)
                    expected = expected[k:]
                    self._ugv_base = -k  # vehicle index j is the route's waypoint j + k
                sender.submit(_Job("start", tuple(expected)))
            else:
                action = "no command"
            report["vehicles"][name] = {
                "action": action,
                **({} if same or action == "no command" else {"why": why}),
                "mode": str(st.mode),
                "armed": bool(st.armed),
                "onboard_items": None if onboard is None else len(onboard),
            }
            log.warning("resume: %s %s (%s, %s)", name, action, st.mode,
                        "armed" if st.armed else "disarmed")  # fmt: skip
        acts = [d["action"] for d in report["vehicles"].values()]
        report["uploads_avoided"] = acts.count("kept")
        report["reuploads"] = acts.count("re-uploaded")
        report["restarts"] = acts.count("restarted")
        self.resume_report = report
        if self.log is not None:
            self.log.event(r.now_s, "resumed", report)

    def warm_up(self) -> float:
        """Run the planners once on a copy of the controller, so that their compiled kernels
        (numba: ~20 s the first time on a machine, then cached) are ready before the mission
        clock starts; the controller itself is untouched. Returns the wall seconds it took."""
        t0 = self.clock.now()
        ctl = copy.deepcopy(self.controller)
        x, y = (float(v) for v in self.grid.cell_to_world(*ctl.config.start_cell))
        n = len(self.names)
        tel = [Telemetry(i, x + 60.0 * i, y, 0.0, 120.0 if i else 0.0) for i in range(n)]
        ctl.step(0.0, tel, [])
        moved = [Telemetry(i, t.x_m + 100.0, t.y_m, 0.0, t.alt_m, 100.0) for i, t in enumerate(tel)]
        threat = Threat(-1, x + 150.0, y, 100.0, 2.0)
        obs = [Observation(1, x + 100.0, y, 200.0, None, (threat,))] if n > 1 else []
        ctl.step(ctl.config.planning_period_s, moved, obs)
        return self.clock.now() - t0

    def run(self) -> GcsResult:
        """Fly the mission to its end (or abort); returns what happened."""
        try:
            if self.status is not None:
                self.status.stream.write("preparing the planners (compiled on a first run)\n")
                self.status.stream.flush()
            self.warm_up()
            self._connect()
            reached = self._loop()
        finally:
            self._finish()
        return self._result(reached)

    def _loop(self) -> bool:
        opt = self.opt
        first = self.resume is None
        next_step = 0.0
        while not self._stop.is_set():
            states = [v.state() for v in self.links]
            self._events()
            payload = self.fleet.payload_messages()
            assert self.assembler is not None
            self._buffer.extend(self.assembler.feed(payload))
            if len(self._buffer) > opt.observations_waiting:
                self._buffer = self._bounded(self._buffer, opt.observations_waiting)
            ugv = states[0]
            now = self._mission_time(ugv)
            wall = self.clock.now()
            if wall >= self._next_status:
                self._next_status = wall + opt.status_period_s
                self._show_status(states, wall)
            if now is None or not ugv.link_up:
                self._stop.wait(opt.loop_period_s)
                continue  # a lost UGV pauses planning
            if opt.max_time_s is not None and now >= opt.max_time_s:
                self.request_stop(f"mission time limit {opt.max_time_s:g} s reached")
                break
            tel = self._telemetry_all(states)
            self._log_fixes(now, states, tel)
            self._log_status(now, states)
            if first or now >= next_step - 1e-9:
                telemetry = [t for t in tel if t is not None]
                obs, self._buffer = self._take(self._buffer, opt.observations_per_step)
                t0 = self._perf.now()
                try:
                    self._step(now, telemetry, obs, start=first, ugv_armed=ugv.armed)
                finally:
                    # the step's commands go to the vehicles' senders at its end, in the
                    # order they were made: a sender thread woken mid-step would take the
                    # GIL from the rest of the step
                    t1 = self._perf.now()
                    self._hand_off()
                    self._part("hand_off", self._perf.now() - t1)
                ms = 1e3 * (self._perf.now() - t0)
                self.step_ms.append(ms)
                self._step_ms_max_since_status = max(self._step_ms_max_since_status, ms)
                first = False
                next_step = now + opt.step_period_s
                if self._at_goal(tel[0]):
                    return True
            self._stop.wait(opt.loop_period_s)
        return False

    def _bounded(self, buffer: list[Observation], cap: int) -> list[Observation]:
        """``buffer`` with at most ``cap`` reports of each UAV, its newest (order kept)."""
        seen: dict[int, int] = {}
        keep: list[Observation] = []
        for o in reversed(buffer):
            n = seen.get(o.uav, 0)
            if n < cap:
                seen[o.uav] = n + 1
                keep.append(o)
            else:
                self.observations_dropped += 1
        keep.reverse()
        return keep

    def _take(
        self, buffer: list[Observation], per_uav: int
    ) -> tuple[list[Observation], list[Observation]]:
        """The reports for this step (at most ``per_uav`` of each UAV, oldest first) and those
        that wait."""
        taken: dict[int, int] = {}
        now: list[Observation] = []
        later: list[Observation] = []
        for o in buffer:
            n = taken.get(o.uav, 0)
            if n < per_uav:
                taken[o.uav] = n + 1
                now.append(o)
            else:
                later.append(o)
        self.observations_deferred += len(later)
        return now, later

    def _post(self, sender: _Sender, job: _Job) -> None:
        """A command of this step, handed to ``sender`` at the step's end (:meth:`_hand_off`;
        a sender gets one command a step at most)."""
        self._outbox.append((sender, job))

    def _hand_off(self) -> None:
        jobs, self._outbox = self._outbox, []
        for sender, job in jobs:
            sender.submit(job)

    def _step(
        self,
        now: float,
        telemetry: list[Telemetry],
        obs: list[Observation],
        *,
        start: bool,
        ugv_armed: bool = True,
    ) -> None:
        ctl = self.controller
        ugv_before = next((t for t in telemetry if t.vehicle == 0), None)
        ops: list[OperatorInput] = self.desk.take() if self.desk is not None else []
        t0 = self._perf.now()
        self._layers_copied()
        result = ctl.step(now, telemetry, obs, ops)
        t1 = self._perf.now()
        self._part("controller", t1 - t0)
        self._steps += 1
        if self.log is not None or self.view is not None:
            inp, out = encode_input(now, telemetry, obs, ops), encode_output(now, result)
            if self.log is not None:
                self.log.step(inp, out)
            if self.view is not None:
                self.view.step(inp, out)
        if result.operator:
            self._operator_outcomes(now, ops, result.operator)
        if result.new_threats:
            self._log_threats(now)
        if self.resend is not None:
            for topic in self.resend():
                fc = self._geo_latest.get(topic)
                if fc is not None and self.log is not None:
                    self.log.geojson(now, topic, fc)
        if self.log is not None and (result.ugv is not None or result.uavs):
            # written ahead: a command is on disk before any vehicle can have it, so a GCS
            # resumed after a crash knows every command the vehicles may be flying
            self.log.flush()
        t2 = self._perf.now()
        self._part("log", t2 - t1)
        self._dispatch(now, result, start=start)
        self._part("dispatch", self._perf.now() - t2)
        if result.ended:
            self.request_stop(f"ended by the operator: {ctl.ended}")
        if ugv_before is not None and ugv_armed:
            self._integrate_exposure(now, ugv_before)
        else:
            self._est_last_s = None
        if now >= self._next_layers:
            period = self.opt.layers_period_s
            if now >= self.opt.layers_full_rate_s:  # a long mission: layers less often
                period = max(period, self.opt.layers_period_long_s)
            self._next_layers = now + period
            t3 = self._perf.now()
            self._layers(now)
            self._part("layers", self._perf.now() - t3)

    def _part(self, name: str, seconds: float) -> None:
        """A part of a step's time (summary ``step_parts_ms``: controller, log, dispatch (the
        commands made into mission items, logged and exported), layers for the steps that
        logged the belief layers, hand_off (the commands given to the senders))."""
        self.step_parts_ms.setdefault(name, []).append(1e3 * seconds)

    def _dispatch(self, now: float, result: StepResult, *, start: bool) -> None:
        if result.ugv is not None:
            self._route_versions += 1
            items = self._ugv_items(result.ugv.waypoints_xy)
            self._ugv_route = items
            if start:
                self._ugv_base = 0
                self._post(self.senders[0], _Job("start", items))
            else:
                # the new route's first waypoint is the one the UGV was driving to
                base = self._ugv_base + (result.ugv.continues_from or 0)
                self._ugv_base = base
                self._post(self.senders[0], _Job("route", items, base=base))
            self._log_route(now, result.ugv.waypoints_xy)
            self._export_plan(0, items)
        started = {c.uav for c in result.uavs}
        for cmd in result.uavs:
            self._uav_plans += 1
            items = self._plan_items(cmd.uav, cmd.waypoints_xyz)
            sender = self.senders[cmd.uav]
            if not sender.started.is_set() and not sender.start_submitted:
                # its first plan: at the first step, or later when max_plans_per_step made
                # it wait for the others
                self._post(sender, _Job("start", items))
            else:
                self._post(sender, _Job("plan", items))
            self._log_plan(now, cmd.uav, cmd.waypoints_xyz)
            self._export_plan(cmd.uav, items)
        if start:
            waiting = [self.names[i] for i in range(1, len(self.senders)) if i not in started]
            if waiting and self.controller.config.max_plans_per_step:
                log.info(
                    "%d UAVs start at their first plan in the next steps "
                    "(max_plans_per_step %d): %s",
                    len(waiting), self.controller.config.max_plans_per_step, ", ".join(waiting),
                )  # fmt: skip
            else:
                for name in waiting:  # the controller had nothing for it yet
                    log.warning("%s: no initial plan", name)

    def _operator_outcomes(
        self, now: float, ops: Sequence[OperatorInput], outcomes: Sequence[OperatorOutcome]
    ) -> None:
        self.operator_inputs += len(outcomes)
        if self.desk is not None:
            self.desk.settle(outcomes, now)
        by_id = {o.input_id: o for o in ops}
        for o in outcomes:
            word = "applied" if o.applied else "REFUSED"
            text = f"operator {o.kind} #{o.input_id} {word}: {o.detail}"
            (log.info if o.applied else log.warning)("%s", text)
            if self.log is not None:
                inp = by_id.get(o.input_id)
                fields = {} if inp is None else {
                    k: v for k, v in vars(inp).items() if isinstance(v, (int, float, str))
                }  # fmt: skip
                self.log.event(
                    now,
                    "operator",
                    {**fields, "kind": o.kind, "applied": o.applied, "detail": o.detail},
                    message=text,
                    level="info" if o.applied else "warning",
                )
            if o.applied and o.kind in ("add_no_go", "remove_no_go"):
                self._log_no_go(now)

    def _log_geo(self, now: float, topic: str, fc: dict[str, Any]) -> None:
        self._geo_latest[topic] = fc
        if self.log is not None:
            self.log.geojson(now, topic, fc)

    def _circle(self, x: float, y: float, r: float, n: int = 48) -> list[list[float]]:
        a = np.linspace(0.0, 2 * math.pi, n + 1)
        lat, lon = self.grid.world_to_latlon(x + r * np.cos(a), y + r * np.sin(a))
        return [[float(b), float(c)] for b, c in zip(lon, lat, strict=True)]

    def _log_threats(self, now: float) -> None:
        features = []
        for t in self.controller.belief.threats:
            features.append(
                {
                    "type": "Feature",
                    "geometry": {"type": "Polygon", "coordinates": [self._circle(
                        t.x_m, t.y_m, t.radius_m)]},
                    "properties": {
                        "name": f"T{t.threat_id} x{t.multiplier:.3g}",
                        "threat_id": t.threat_id,
                        "multiplier": t.multiplier,
                        "radius_m": t.radius_m,
                        "source": "operator" if t.threat_id < 0 else "payload",
                        "detected_s": self.controller.detected.get(t.threat_id),
                    },
                }
            )  # fmt: skip
        self._log_geo(now, "/threats", {"type": "FeatureCollection", "features": features})

    def _log_no_go(self, now: float) -> None:
        features = []
        for name, area in self.controller.no_go_areas.items():
            if area.polygon_xy:
                xy = [*area.polygon_xy, area.polygon_xy[0]]
                lat, lon = self.grid.world_to_latlon([p[0] for p in xy], [p[1] for p in xy])
                ring = [[float(b), float(c)] for b, c in zip(lon, lat, strict=True)]
            else:
                ring = self._circle(area.x_m, area.y_m, area.radius_m)
            features.append(
                {
                    "type": "Feature",
                    "geometry": {"type": "Polygon", "coordinates": [ring]},
                    "properties": {"name": name, "cells": int(self.controller.no_go[name].sum())},
                }
            )
        self._log_geo(now, "/operator/no_go", {"type": "FeatureCollection", "features": features})

    def _log_status(self, now: float, states: Sequence[VehicleState]) -> None:
        if self.log is None or now < self._next_status_log:
            return
        self._next_status_log = now + self.opt.fix_period_s
        vehicles: dict[str, Any] = {}
        for i, st in enumerate(states):
            rx = None
            stats = self.fleet.link_stats_of(self.names[i])
            if stats is not None:
                got, lost = stats.rx.get("messages", 0), stats.rx.get("lost", 0)
                g0, l0 = self._rx_prev_status.get(i, (0, 0))
                self._rx_prev_status[i] = (got, lost)
                if (got - g0) + (lost - l0) > 0:
                    rx = round(100.0 * (got - g0) / ((got - g0) + (lost - l0)), 1)
            refused = garbage = 0
            if stats is not None:
                refused = sum(int(stats.rx.get(k, 0)) for k in REFUSED_COUNTERS)
                garbage = int(stats.rx.get("garbage_bytes", 0))
                self._say_refused(i, refused, garbage, stats.rx)
            vehicles[self.names[i]] = {
                "mode": str(st.mode),
                "armed": bool(st.armed),
                "link_up": bool(st.link_up),
                "rx_percent": rx,
                "rx_refused": refused,
                "rx_garbage_bytes": garbage,
                "mission_index": st.mission_index,
                "held": i in self.controller.held,
            }
        ctl = self.controller
        goal_m = None
        ugv = states[0]
        if ugv.latitude_deg is not None and ugv.longitude_deg is not None:
            ux, uy = self.grid.latlon_to_world(ugv.latitude_deg, ugv.longitude_deg)
            gx, gy = self.grid.cell_to_world(*ctl.goal_cell)
            goal_m = round(math.hypot(float(ux) - float(gx), float(uy) - float(gy)), 1)
        record = {
            "coverage": round(self.coverage(), 5),
            "estimated_exposure": self._est_exposure,
            "steps": self._steps,
            "replans": ctl.replans,
            "threats": len(ctl.belief.threats),
            "operator_inputs": self.operator_inputs,
            "step_ms_max": round(self._step_ms_max_since_status, 3),
            "unix_s": round(self._unix.now(), 3),  # the wall, to line up with other records
            "goal_distance_m": goal_m,
            "vehicles": vehicles,
        }
        self.log.status(now, record)
        self.last_status = {"now_s": now, **record}  # for `outrider ctl RUN status`
        self._step_ms_max_since_status = 0.0

    def _at_goal(self, ugv: Telemetry | None) -> bool:
        if ugv is None:
            return False
        gx, gy = self.grid.cell_to_world(*self.controller.goal_cell)
        return math.hypot(ugv.x_m - float(gx), ugv.y_m - float(gy)) <= self.opt.goal_tolerance_m

    def _integrate_exposure(self, now: float, ugv: Telemetry) -> None:
        """What the GCS believes the UGV was exposed to: the belief's expected rate at the
        UGV's cell, times the time since the last step."""
        last, self._est_last_s = self._est_last_s, now
        if last is None:
            return
        r0, c0 = self.grid.world_to_cell(ugv.x_m, ugv.y_m, clip=True)
        b = self.controller.belief
        r, c = int(r0), int(c0)
        rate = float(b.k_tau[r, c] * math.exp(b.mu[r, c] + 0.5 * b.sigma[r, c] ** 2))
        self._est_exposure += rate * (now - last)

    def _events(self) -> None:
        for ev in self.fleet.events():
            name = getattr(ev, "vehicle", "?")
            if isinstance(ev, LinkLostEvent):
                log.warning("%s: link lost (silent %.1f s)", name, ev.silent_s)
            elif isinstance(ev, LinkRecoveredEvent):
                log.warning("%s: link back after %.1f s", name, ev.outage_s)
            elif isinstance(ev, VehicleRebooted):
                log.warning("%s: rebooted", name)
            if self.log is not None:
                data = {k: v for k, v in vars(ev).items() if isinstance(v, (int, float, str))}
                self.log.event(self._now, type(ev).__name__, data)

    # -- logging / view --
    def _geo_line(self, pts: Sequence[Sequence[float]], props: dict[str, Any]) -> dict[str, Any]:
        coords = []
        for p in pts:
            lat, lon = self._latlon(p[0], p[1])
            coords.append([lon, lat])
        return {
            "type": "FeatureCollection",
            "features": [
                {
                    "type": "Feature",
                    "geometry": {"type": "LineString", "coordinates": coords},
                    "properties": props,
                }
            ],
        }

    def _log_route(self, now: float, waypoints: Sequence[tuple[float, float]]) -> None:
        self._log_geo(now, "/ugv/route", self._geo_line(waypoints, {"name": "UGV route"}))

    def _log_plan(self, now: float, uav: int, waypoints: Sequence[Sequence[float]]) -> None:
        name = self.names[uav]
        self._log_geo(now, f"/{name}/plan", self._geo_line(waypoints, {"name": name}))

    def _log_fixes(
        self, now: float, states: Sequence[VehicleState], tel: Sequence[Telemetry | None]
    ) -> None:
        if self.log is None:
            return
        for i, (st, t) in enumerate(zip(states, tel, strict=True)):
            if t is None or now < self._next_fix[i] or st.latitude_deg is None:
                continue
            self._next_fix[i] = now + self.opt.fix_period_s
            heading = None if st.heading_deg is None else math.radians(st.heading_deg)
            self.log.vehicle_fix(
                now,
                self.names[i],
                st.latitude_deg,
                st.longitude_deg,
                float(st.altitude_amsl_m or 0.0),
                heading,
            )

    def _layers(self, now: float) -> None:
        """Log and show the belief layers, on a thread (:class:`_LayersJob`): the step waits
        only for the layers of the last layer step to be copied (before the controller
        changes them), never for their display grids, images or compression."""
        if self.log is None and self.view is None:
            return
        self._join_layers()  # the one before (30 s ago), if it is still being written
        ctl = self.controller
        own = ctl.coordinator.ownership
        sources: dict[str, np.ndarray] = {
            "exposure": np.asarray(ctl.belief.lambda_risk),
            "entropy": np.asarray(ctl.belief.entropy),
            "reward": np.asarray(ctl.rewards.values),
        }
        if own is not None:
            sources["ownership"] = np.asarray(own.cell_owner)
        self._layers_job = _LayersJob(
            now, sources, np.asarray(ctl.belief.coverage), self._est_exposure, self.log, self.view
        )

    def _layers_copied(self) -> None:
        """Wait until the layer job (if any) has its copies: the controller may change them."""
        job = self._layers_job
        if job is not None:
            job.copied.wait()
            job.raise_error()

    def _join_layers(self) -> None:
        """Wait for the layer job (if any) to be done, and raise what failed in it."""
        job, self._layers_job = self._layers_job, None
        if job is not None:
            job.thread.join()
            job.raise_error()

    def coverage(self) -> float:
        """Share of the grid the UAVs have observed (coverage > 0.5)."""
        return float(np.mean(np.asarray(self.controller.belief.coverage) > 0.5))

    def _export_plan(self, i: int, items: Sequence[MissionItem]) -> None:
        if self.plans_dir is None:
            return
        st = self.links[i].state()
        home = (
            st.home_latitude_deg or st.latitude_deg or 0.0,
            st.home_longitude_deg or st.longitude_deg or 0.0,
            st.home_altitude_amsl_m or st.altitude_amsl_m or 0.0,
        )
        try:
            self.plans_dir.mkdir(parents=True, exist_ok=True)
            write_plan(
                self.plans_dir / f"{self.names[i]}.plan",
                items,
                home_latlon_alt=home,
                autopilot=self.autopilots.get(self.names[i], "ardupilot"),
                vehicle_type=self.types[i],
            )
        except (OSError, ValidationError) as exc:
            if not self._plan_export_failing:  # once, until an export works again
                log.warning(
                    "%s: plan export failed: %s (the mission goes on; said again only after "
                    "an export works)",
                    self.names[i],
                    exc,
                )
            self._plan_export_failing = True
            return
        self._plan_export_failing = False

    def _show_status(self, states: Sequence[VehicleState], wall: float) -> None:
        if self.status is None:
            return
        lines = [
            f"t={self._now:7.1f} s  steps {self._steps}  replans {self.controller.replans}  "
            f"threats {len(self.controller.detected)}  coverage {100 * self.coverage():.1f}%"
        ]
        for i, st in enumerate(states):
            pos = (
                "no position"
                if st.latitude_deg is None
                else f"{st.latitude_deg:.5f},{st.longitude_deg:.5f}"
                f" {st.relative_altitude_m or 0.0:5.0f} m"
            )
            prog = (
                f"item {st.mission_index + 1}/{st.mission_count}"
                if st.mission_index is not None and st.mission_count
                else "no mission"
            )
            link = "up" if st.link_up else "LOST"
            q = ""
            stats = self.fleet.link_stats_of(self.names[i])
            if stats is not None:  # frames received / sent by the vehicle since the last line
                got, lost = stats.rx.get("messages", 0), stats.rx.get("lost", 0)
                g0, l0 = self._rx_prev.get(i, (0, 0))
                self._rx_prev[i] = (got, lost)
                if (got - g0) + (lost - l0) > 0:
                    q = f" {100 * (got - g0) / ((got - g0) + (lost - l0)):.0f}% rx"
            lines.append(
                f"  {self.names[i]:<8} {st.mode:<10} {'armed' if st.armed else 'disarmed':<8} "
                f"{pos}  {prog:<14} link {link}{q}"
            )
        fault = self.log.fault if self.log is not None else None
        if fault is not None:
            lines.append(f"  LOG NOT WRITTEN: {fault} (the mission goes on; retried)")
        self.status.show(wall, lines)

    # -- end --
    def _finish(self) -> None:
        """UAVs return to launch, the UGV holds; wait (10 s at most) for the senders; the last
        belief layers are written."""
        try:
            self._join_layers()
        except Exception:  # the log or view failed under it: said, and the vehicles come home
            log.exception("the last belief layers could not be written")
        if self.desk is not None:
            self.desk.close(self._abort_reason or "the mission ended")
        if not self.senders:
            return
        for i, sender in enumerate(self.senders):
            if not sender.started.is_set():
                # never launched: nothing to bring home (ArduPilot would take RTL on the
                # ground as "return to where you stand", or refuse it)
                log.warning("%s: never started, left as it is", self.names[i])
                continue

            def act(v: VehicleLink = self.links[i], ugv: bool = i == 0) -> None:
                if not v.link_up:
                    return
                if not ugv:
                    v.return_to_launch()
                elif isinstance(v, Vehicle):
                    v.set_mode(Role.HOLD)
                else:
                    v.hold()

            sender.submit(_Job("finish", action=act))
        waiter = threading.Event()
        deadline = self.clock.now() + 10.0
        while self.clock.now() < deadline and not all(s.idle() for s in self.senders):
            waiter.wait(0.02)
        for s in self.senders:
            s.close()

    def _payload_counts(self) -> dict[str, int]:
        """The payload reports assembled, and (when they crossed an autopilot or router
        wrapped in TUNNEL) what the unwrapping saw: tunnel_messages, tunnel_lost, ..."""
        out = dict(self.assembler.counts) if self.assembler else {}
        out["deferred"] = self.observations_deferred
        out["dropped_backlog"] = self.observations_dropped
        tunnel = getattr(self.fleet, "tunnel_counters", None)
        if tunnel is not None:
            counts = tunnel()
            if counts.get("tunnels"):
                out.update({f"tunnel_{k}": v for k, v in counts.items()})
        return out

    def _say_refused(self, i: int, refused: int, garbage: int, rx: Mapping[str, int]) -> None:
        """Once a minute (wall) at most per vehicle: what its link refused since the last time
        it was said, if anything (a broken radio, an attacker: the counts, on the logger)."""
        now = self._perf.now()
        last_t, last_refused, last_garbage, last_rx = self._refused_said.get(i, (-1e9, 0, 0, {}))
        if now - last_t < 60.0 or (refused == last_refused and garbage == last_garbage):
            return
        self._refused_said[i] = (now, refused, garbage, dict(rx))
        parts = [
            f"{k.replace('_', ' ')} {int(rx.get(k, 0)) - int(last_rx.get(k, 0))}"
            for k in REFUSED_COUNTERS
            if int(rx.get(k, 0)) > int(last_rx.get(k, 0))
        ]
        log.warning(
            "%s: its link refused %d frames and %d bytes of garbage since %s (%s)",
            self.names[i],
            refused - last_refused,
            garbage - last_garbage,
            "the start" if last_t < 0 else f"{now - last_t:.0f} s ago",
            ", ".join(parts) or "garbage only",
        )

    def _link_counts(self) -> dict[str, dict[str, int]]:
        """Per vehicle, what its link received and dropped (RxCounters: garbage, bad CRC,
        invalid fields, signature rejected, ...), non-zero counts only."""
        out: dict[str, dict[str, int]] = {}
        for name in self.names:
            stats = self.fleet.link_stats_of(name)
            if stats is not None:
                out[name] = {k: int(v) for k, v in stats.rx.items() if v}
        return out

    def _result(self, reached: bool) -> GcsResult:
        ctl = self.controller
        errors = [e for s in self.senders for e in s.errors]
        errors += [
            f"{s.name}: never started ({s.start_tries} tries; last: {s.start_failures[-1]})"
            for s in self.senders
            if not s.started.is_set() and s.start_failures
        ]
        res = GcsResult(
            reached_goal=reached,
            aborted=None if reached else (self._abort_reason or "stopped"),
            duration_s=self._now,
            t0_boot_s=self._t0 or 0.0,
            steps=self._steps,
            replans=ctl.replans,
            route_versions=self._route_versions,
            uav_plans=self._uav_plans,
            detections=dict(ctl.detected),
            coverage=self.coverage(),
            estimated_exposure=self._est_exposure,
            ugv_distance_m=self._odo[0],
            errors=errors,
            payload=self._payload_counts(),
            resume=self.resume_report,
            step_ms=latency_summary(self.step_ms),
            step_parts_ms={k: latency_summary(v) for k, v in self.step_parts_ms.items()},
            links=self._link_counts(),
            missed_cycles=ctl.missed_cycles,
            plan_wait_max_s=ctl.plan_wait_max_s,
            first_plan_wait_max_s=ctl.first_plan_wait_max_s,
            rss_max_mb=_rss_max_mb(),
        )
        if self.log is not None:
            self.log.summary(res.as_dict())
        return res
