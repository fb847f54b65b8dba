"""The live GCS loop (gcs/live/loop.py) against the real simulator over loopback TCP.

The payload assembler is fed the simulator's own sensor messages, framed and parsed by
pymavlink and decoded by the link layer, as they arrive at the GCS. The mission tests fly a
small world with the in-process simulator (real sockets, real MAVLink) and check what a user
relies on: the UGV reaches its goal without stopping or turning back while its route is
re-sent, UAV missions stay short, a UAV whose link is cut drops out of the coordination and
comes back.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import math
import re
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink_common

from gcs.clock import WallClock
from gcs.controller import ControllerConfig, MissionController, Telemetry
from gcs.link import FleetConfig, LinkTiming, MavlinkFleet, VehicleSpec
from gcs.link.messages import decode
from gcs.live.loop import GcsOptions, LiveGcs, PayloadAssembler, StatusBoard
from gcs.records import encode_output
from gcs.wire.dialect import outrider as dialect
from planners.belief import Footprint
from sim.mavlink.payload import SensorParams, SensorPayload
from sim.mavlink.simulator import SimConfig, Simulator, SimWorld
from sim.mavlink.vehicle import VehicleSpec as SimSpec
from tests.support import link_sim

NAMES = [("ugv", "ugv"), ("uav1", "fixed_wing"), ("uav2", "fixed_wing"), ("uav3", "fixed_wing")]


# ---- payload assembly --------------------------------------------------------------------


def _payload_messages(
    world: SimWorld, x: float, y: float, sysid: int = 2, params: SensorParams | None = None
) -> list[object]:
    """What the simulated payload sends for one footprint at (x, y), as the GCS decodes it."""
    raw: list[Any] = []
    payload = SensorPayload(truth=world.truth, send=raw.append, params=params or SensorParams())
    payload.observe(1000, x, y, 120.0)
    mav = dialect.MAVLink(None, srcSystem=sysid, srcComponent=191)
    out = []
    for m in raw:
        parsed = mav.parse_buffer(m.pack(mav))
        for p in parsed or ():
            out.append(decode(p))
    return out


def _threat_xy(world: SimWorld) -> tuple[float, float]:
    t = world.truth.threats[0]
    return t.x_m, t.y_m


def test_assembler_rebuilds_the_footprint_the_simulator_observed() -> None:
    w = link_sim.world()
    x, y = _threat_xy(w)
    msgs = _payload_messages(w, x + 30.0, y - 20.0)
    asm = PayloadAssembler(w.grid, {2: 1})
    obs = asm.feed(msgs)
    assert len(obs) == 1
    o = obs[0]
    fp = Footprint.disc(w.grid, o.x_m, o.y_m, o.radius_m)
    assert fp is not None and o.mu_obs is not None
    assert o.mu_obs.shape == fp.mask.shape
    truth = w.truth.base_log_rate[fp.rows, fp.cols]
    # int16 millis on the wire: within half a milli of the truth over the disc
    assert np.max(np.abs(o.mu_obs[fp.mask] - truth[fp.mask])) <= 0.0005 + 1e-12
    assert w.truth.threats[0].threat_id in {t.threat_id for t in o.threats}
    assert asm.counts["incomplete"] == 0


def test_a_payload_that_measures_the_hazard_reports_the_threat_in_its_rates() -> None:
    w = link_sim.world()
    t = max(w.truth.threats, key=lambda z: z.multiplier)
    x, y = t.x_m + 250.0, t.y_m  # over the zone's body, not its centre
    base = PayloadAssembler(w.grid, {2: 1}).feed(_payload_messages(w, x, y))[0]
    true = PayloadAssembler(w.grid, {2: 1}).feed(
        _payload_messages(w, x, y, params=SensorParams(observed_rate="true"))
    )[0]
    fp = Footprint.disc(w.grid, base.x_m, base.y_m, base.radius_m)
    assert fp is not None and base.mu_obs is not None and true.mu_obs is not None
    r, c = w.grid.world_to_cell(t.x_m + 0.5 * t.radius_m, t.y_m)
    i, j = int(r) - fp.rows.start, int(c) - fp.cols.start
    # int16 thousandths on the wire
    assert true.mu_obs[i, j] - base.mu_obs[i, j] == pytest.approx(math.log(t.multiplier), abs=2e-3)
    # a footprint over the zone's body detects it (PARAMETERS.md: detection on overlap)
    assert t.threat_id in {z.threat_id for z in true.threats}


def test_a_lost_rate_chunk_gives_coverage_only_and_detections_still_pass() -> None:
    w = link_sim.world()
    x, y = _threat_xy(w)
    msgs = _payload_messages(w, x, y)
    kinds = [type(m).__name__ for m in msgs]
    assert kinds.count("FootprintRates") >= 2
    drop = kinds.index("FootprintRates") + 1
    asm = PayloadAssembler(w.grid, {2: 1})
    obs = asm.feed(msgs[:drop] + msgs[drop + 1 :])
    assert obs == []  # still waiting for the missing chunk
    obs = asm.feed(_payload_messages(w, x + 500.0, y))  # the next footprint arrives
    assert len(obs) >= 1
    first = obs[0]
    assert first.mu_obs is None and first.radius_m > 0  # coverage only
    assert w.truth.threats[0].threat_id in {t.threat_id for t in first.threats}
    assert asm.counts["incomplete"] == 1


def test_a_footprint_whose_detection_was_lost_says_so() -> None:
    """The footprint announces how many detections follow; one lost on the way makes the
    look incomplete (the measurement-likelihood belief then counts no miss from it)."""
    w = link_sim.world()
    x, y = _threat_xy(w)
    msgs = _payload_messages(w, x, y)
    kinds = [type(m).__name__ for m in msgs]
    assert "ThreatDetection" in kinds
    whole = PayloadAssembler(w.grid, {2: 1}).feed(msgs)
    assert len(whole) == 1 and whole[0].complete and whole[0].threats
    lost = kinds.index("ThreatDetection")
    asm = PayloadAssembler(w.grid, {2: 1})
    assert asm.feed(msgs[:lost] + msgs[lost + 1 :]) == []  # waiting for it
    first = asm.feed(_payload_messages(w, x + 500.0, y))[0]  # the next footprint arrives
    assert first.radius_m > 0 and not first.complete
    assert len(first.threats) == len(whole[0].threats) - 1


def test_footprints_the_link_lost_are_counted_from_the_payloads_sequence() -> None:
    """The payload numbers its footprints; the GCS counts those it never heard (gaps), and a
    payload that rebooted (numbering from 1 again) is not a gap."""
    w = link_sim.world()
    x, y = _threat_xy(w)
    raw: list[Any] = []
    payload = SensorPayload(truth=w.truth, send=raw.append)
    mav = dialect.MAVLink(None, srcSystem=2, srcComponent=191)
    per_look: list[list[object]] = []
    for k in range(8):
        raw.clear()
        payload.observe(1000 * (k + 1), x + 50.0 * k, y, 120.0)
        per_look.append([decode(p) for m in raw for p in mav.parse_buffer(m.pack(mav)) or ()])
    asm = PayloadAssembler(w.grid, {2: 1})
    for k in (0, 1, 4, 5, 7):  # looks 3, 4 and 7 (seq) lost whole
        asm.feed(per_look[k])
    assert asm.counts["missed"] == 3
    payload.reset(9.0)  # a reboot: footprint_seq starts again at 1
    raw.clear()
    payload.observe(9000, x, y, 120.0)
    asm.feed([decode(p) for m in raw for p in mav.parse_buffer(m.pack(mav)) or ()])
    assert asm.counts["missed"] == 3


def test_a_detection_without_its_footprint_observes_no_cell() -> None:
    w = link_sim.world()
    x, y = _threat_xy(w)
    msgs = [m for m in _payload_messages(w, x, y) if type(m).__name__ == "ThreatDetection"]
    asm = PayloadAssembler(w.grid, {2: 1})
    obs = asm.feed(msgs)
    assert obs and all(o.radius_m == 0.0 and o.mu_obs is None for o in obs)
    assert obs[0].threats[0].threat_id == w.truth.threats[0].threat_id


def test_payload_reports_of_unknown_systems_are_ignored() -> None:
    w = link_sim.world()
    msgs = _payload_messages(w, *_threat_xy(w), sysid=9)
    asm = PayloadAssembler(w.grid, {2: 1})
    assert asm.feed(msgs) == []
    assert asm.counts["foreign"] == len(msgs)


# ---- whole missions ----------------------------------------------------------------------


class Records:
    """Collects what LiveGcs hands to its log (the log's interface)."""

    def __init__(self) -> None:
        self.steps: list[tuple[dict[str, Any], dict[str, Any]]] = []
        self.events: list[tuple[float, str, dict[str, Any]]] = []
        self.summary_data: dict[str, Any] | None = None
        self.layer_times: list[float] = []
        self.status_records: list[tuple[float, dict[str, Any]]] = []
        self.flushed_at: list[int] = []  # steps logged at each flush
        self.fault: str | None = None  # MissionLog.fault: no storage fault here

    def flush(self) -> None:
        self.flushed_at.append(len(self.steps))

    def step(self, inp: dict[str, Any], out: dict[str, Any]) -> None:
        self.steps.append((inp, out))

    def event(self, now_s: float, kind: str, data: dict[str, Any], **_: Any) -> None:
        self.events.append((now_s, kind, dict(data)))

    def status(self, now_s: float, record: dict[str, Any]) -> None:
        self.status_records.append((now_s, dict(record)))

    def summary(self, data: dict[str, Any]) -> None:
        self.summary_data = dict(data)

    def layers(self, now_s: float, layers: dict[str, Any], *, copy: bool = True) -> None:
        self.layer_times.append(now_s)

    def geojson(self, *a: Any) -> None:
        pass

    def vehicle_fix(self, *a: Any) -> None:
        pass


class Track:
    """Per simulator tick: the UGV's speed and mission item, every UAV's mission length."""

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim
        self.t: list[float] = []
        self.ugv_speed: list[float] = []
        self.ugv_seq: list[int] = []
        self.ugv_armed: list[bool] = []
        self.uav_items = 0

    def __call__(self, now: float, dt: float) -> None:
        ugv = self.sim.vehicles[0]
        self.t.append(now)
        self.ugv_speed.append(ugv.autopilot.state.speed_m_s)
        self.ugv_seq.append(int(ugv.autopilot.seq))
        self.ugv_armed.append(bool(ugv.autopilot.armed))
        for v in self.sim.vehicles[1:]:
            self.uav_items = max(self.uav_items, len(v.missions.items(0)))


def _longest_standstill(track: Track) -> tuple[float, float]:
    """The longest time [s of simulated time] the armed UGV stood still between its first
    and last move, and when it ended."""
    armed = np.flatnonzero(track.ugv_armed)
    speed = np.asarray(track.ugv_speed)[armed]
    moving = np.flatnonzero(speed > 0.05)
    t = np.asarray(track.t)[armed]
    span = slice(moving[0], moving[-1] + 1)
    still = speed[span] <= 0.05
    dt = float(np.median(np.diff(t)))
    longest, run, where = 0, 0, 0.0
    for k, s in enumerate(still):
        run = run + 1 if s else 0
        if run > longest:
            longest, where = run, float(t[span][k])
    return longest * dt, where


def _fly(
    speedup: float,
    *,
    during: Any = None,
    max_time_s: float = 1200.0,
    backends: dict[str, str] | None = None,
    status: StatusBoard | None = None,
    autopilot: str = "ardupilot",
    ready_after_s: float = 0.0,
    before: Any = None,
    start_timeout_s: float = 120.0,
    desk: Any = None,
    options: dict[str, Any] | None = None,
    controller: type[MissionController] = MissionController,
) -> tuple[Any, Records, Track, Simulator]:
    w = link_sim.world()
    specs = tuple(
        SimSpec(kind, autopilot, i + 1, "tcp:127.0.0.1:0", name=name, ready_after_s=ready_after_s)
        for i, (name, kind) in enumerate(NAMES)
    )
    cfg = SimConfig(vehicles=specs, speedup=speedup, world_size_m=2000.0, world_seed=1)
    records = Records()
    with Simulator(cfg, world=w) as sim:
        track = Track(sim)
        sim.tick_hooks.append(track)
        if during is not None:
            sim.tick_hooks.append(lambda now, dt: during(sim, now))
        if before is not None:
            before(sim)
        sim.start()
        fc = FleetConfig(
            vehicles=tuple(
                VehicleSpec(n, e, sysid=i + 1, backend=(backends or {}).get(n, "pymavlink"))
                for i, ((n, _), e) in enumerate(zip(NAMES, sim.endpoints, strict=True))
            ),
            timing=LinkTiming(link_loss_s=max(3.0, speedup)),
        )
        ctl = controller(w.terrain, ControllerConfig(w.start_cell, w.goal_cell, n_uavs=3, seed=0))
        with MavlinkFleet(fc, clock=WallClock(speedup=speedup)) as fleet:
            gcs = LiveGcs(
                ctl,
                w,
                fleet,
                NAMES,
                mission_log=records,
                status=status,
                options=GcsOptions(
                    max_time_s=max_time_s, start_timeout_s=start_timeout_s, **(options or {})
                ),
                desk=desk,
            )
            result = gcs.run()
        sim.stop()
    return result, records, track, sim


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_the_gcs_flies_a_mission_to_the_goal_without_stopping_or_turning_back(
    autopilot: str,
) -> None:
    long_after = {"layers_full_rate_s": 150.0, "layers_period_long_s": 90.0}
    result, rec, track, _sim = _fly(25.0, autopilot=autopilot, options=long_after)
    assert result.reached_goal, result
    # belief layers every 30 s of mission time, then (a long mission) every 90 s
    gaps = np.diff(rec.layer_times)
    early = np.asarray(rec.layer_times[1:]) <= 150.0
    assert np.all(gaps[early] >= 30.0 - 1e-6) and np.median(gaps[early]) < 45.0, rec.layer_times
    assert np.all(gaps[~early][1:] >= 90.0 - 1e-6) and (~early).sum() >= 2, rec.layer_times
    assert result.errors == []
    assert result.replans >= 1 and result.route_versions == result.replans + 1, result
    assert len(result.detections) >= 3, result
    assert result.coverage > 0.3, result
    assert rec.summary_data is not None and rec.summary_data["reached_goal"]
    # /gcs/status at most once a second of mission time and all through the mission (how
    # often exactly depends on how often the loop runs), every vehicle in it, coverage growing
    times = np.array([t for t, _ in rec.status_records])
    assert len(times) >= result.duration_s / 10 and np.all(np.diff(times) >= 1.0 - 1e-6)
    assert times[-1] >= result.duration_s - 10.0
    last = rec.status_records[-1][1]
    assert set(last["vehicles"]) == {n for n, _ in NAMES} and last["coverage"] > 0.3
    assert rec.status_records[0][1]["coverage"] <= last["coverage"]
    # written ahead: every step that commanded a vehicle was flushed to the log before its
    # commands went out (what a resumed GCS relies on)
    commanding = [k + 1 for k, (_, o) in enumerate(rec.steps) if o["ugv"] or o["uavs"]]
    assert commanding and set(commanding) <= set(rec.flushed_at)
    # the UGV drove on: its mission item never went back, and once moving it never stood
    # still for more than a second of simulated time until the GCS ended the mission
    armed = np.flatnonzero(track.ugv_armed)
    seq = np.asarray(track.ugv_seq)[armed]
    back = np.flatnonzero(np.diff(seq) < 0)
    t_armed = np.asarray(track.t)[armed]
    if autopilot == "ardupilot":
        assert back.size == 0, [(t_armed[i], seq[i], seq[i + 1]) for i in back[:5]]
    else:
        # PX4 restarts an uploaded mission at the flagged item: one reached during the upload
        # is flown to again until the GCS's DO_SET_MISSION_CURRENT arrives (gcs/live/loop.py says
        # so; a known limitation). How often and for how long depends on how long an upload
        # and the fix take, which at 25x on a loaded machine is many simulated seconds; what
        # holds on any machine: at most one back-step per route upload, and each is undone
        # (the UGV goes on past the item it stepped back from).
        assert back.size <= result.route_versions, (back.size, result.route_versions)
        for i in back:
            assert np.any(seq[i + 1 :] >= seq[i]), f"stepped back at {t_armed[i]:.1f} s for good"
    longest, where = _longest_standstill(track)
    assert longest <= 1.0, f"the UGV stood still {longest:.1f} s, until {where:.1f} s"
    # UAV missions are rebased: they do not grow with the mission
    assert track.uav_items <= 60, track.uav_items
    # inputs: time from the UGV, monotonic; every UAV planned many times
    times = [inp["now_s"] for inp, _ in rec.steps]
    assert all(b >= a for a, b in itertools.pairwise(times))
    plans = [c["uav"] for _, out in rec.steps for c in out["uavs"]]
    assert {1, 2, 3} <= set(plans)
    assert math.isclose(result.duration_s, times[-1], abs_tol=1.0)


@pytest.mark.slow
def test_a_held_plane_stays_at_its_point_past_the_end_of_its_plan_and_flies_on_when_released() -> (
    None
):
    """An operator holds uav1 for 150 s of the simulated clock, longer than a plan lasts
    (~90 s): it is sent its point as NAV_LOITER_UNLIM and circles there in AUTO (ArduPilot
    Plane would return to launch at the end of a plain waypoint); released, it flies its new
    plans away from the point."""
    from gcs.live.operator import OperatorDesk

    w = link_sim.world()
    desk = OperatorDesk(w.terrain.grid, [n for n, _ in NAMES[1:]])
    armed_at: list[float] = []
    marks: dict[str, float] = {}
    seen: list[tuple[float, str, float, float, int]] = []  # (t, mode, x, y, current command)

    def during(sim: Simulator, now: float) -> None:
        if not armed_at:
            if sim.vehicles[1].autopilot.armed and sim.vehicles[1].autopilot.in_air:
                armed_at.append(now)
            return
        if "hold" not in marks and now >= armed_at[0] + 40.0:
            marks["hold"] = now
            desk.submit({"kind": "hold_uav", "uav": "uav1"})
        if "hold" in marks and "release" not in marks and now >= marks["hold"] + 150.0:
            marks["release"] = now
            desk.submit({"kind": "release_uav", "uav": "uav1"})
        v = sim.vehicles[1]
        item = v.autopilot._current_item()
        seen.append((now, v.mode.name, v.autopilot.state.x_m, v.autopilot.state.y_m,
                     -1 if item is None else int(item.command)))  # fmt: skip

    result, rec, _track, _sim = _fly(25.0, during=during, max_time_s=600.0, desk=desk)
    assert {"hold", "release"} <= set(marks), (armed_at, marks, result)
    applied = [o for _, o in rec.steps for o in o.get("operator", ()) if o["applied"]]
    assert [o["kind"] for o in applied] == ["hold_uav", "release_uav"], applied
    h, r = marks["hold"], marks["release"]
    # from the hold to the release it never left AUTO (a plain waypoint at the end of its
    # plan would have sent ArduPilot Plane home); once its point is the loiter item it stays
    # there until released (how soon after the hold the upload lands is the machine's)
    during_hold = [s for s in seen if h <= s[0] < r]
    assert during_hold and {s[1] for s in during_hold} == {"AUTO"}, {s[1] for s in during_hold}
    t_loiter = next((s[0] for s in during_hold if s[4] == 17), None)  # NAV_LOITER_UNLIM
    assert t_loiter is not None and r - t_loiter >= 60.0, (h, t_loiter, r)
    held = [s for s in during_hold if s[0] >= t_loiter]
    assert {s[4] for s in held} == {17}
    cx, cy = np.mean([s[2] for s in held]), np.mean([s[3] for s in held])
    assert max(math.hypot(s[2] - cx, s[3] - cy) for s in held) < 400.0  # circling one point
    after = [s for s in seen if s[0] >= r + 60.0]
    assert after and max(math.hypot(s[2] - cx, s[3] - cy) for s in after) > 600.0
    assert {s[4] for s in after} <= {16}  # flying its plans again


@pytest.mark.slow
def test_lost_links_a_uav_drops_out_and_comes_back_a_lost_ugv_pauses_planning() -> None:
    """uav2's link is cut for 60 s, later the UGV's for 50 s (simulated time, counted from
    the UGV's arming, so a slow start cannot move the cuts out of the mission).

    Everything is asserted in the UGV's own clock (mission time is the UGV's time_boot less
    result.t0_boot_s), never in how long the GCS took: a step that applies the footprints
    buffered over an outage takes ~1.5 s of wall time here, which at 25x is ~35 s of
    mission time without a step, and on a loaded machine more."""
    cuts: dict[str, tuple[float, float]] = {}  # vehicle: (start, end) in the UGV's boot clock
    armed_at: list[float] = []

    def during(sim: Simulator, now: float) -> None:
        ugv = sim.vehicles[0]
        if not armed_at:
            if ugv.autopilot.armed:
                armed_at.append(now)
            return
        boot = ugv.time_boot_ms(now) / 1000.0
        if "uav" not in cuts and now >= armed_at[0] + 80.0:
            cuts["uav"] = (boot, boot + 60.0)
            sim.vehicles[2].faults.set(cut_for_s=60.0)
        if "ugv" not in cuts and now >= armed_at[0] + 170.0:
            cuts["ugv"] = (boot, boot + 50.0)
            ugv.faults.set(cut_for_s=50.0)

    result, rec, _track, _sim = _fly(25.0, during=during, max_time_s=320.0)
    assert set(cuts) == {"uav", "ugv"}, (armed_at, cuts)
    t0 = result.t0_boot_s
    times = [inp["now_s"] for inp, _ in rec.steps]
    # the UGV's silence: no step at all while its link was down (its clock is the mission's)
    u0, u1 = (t - t0 for t in cuts["ugv"])
    assert [t for t in times if u0 + 1.0 < t < u1 - 1.0] == []
    after = [k for k, t in enumerate(times) if t >= u1 - 1.0]
    assert after, f"no step after the UGV's link came back at {u1:.1f} s"
    # what the UAVs observed meanwhile was kept and reached the controller at the next step
    # (three payloads at 1 footprint/s over 50 s: well over 25)
    assert len(rec.steps[after[0]][0]["observations"]) >= 25
    # and planning went on after it
    assert any(out["uavs"] for _, out in rec.steps[after[0] + 1 :])
    # uav2: reported inactive (no sooner than its cut) in one run of steps, planned for in
    # none of them, planned for again once its link was back
    a0, _a1 = (t - t0 for t in cuts["uav"])
    inactive = [
        k
        for k, (inp, _) in enumerate(rec.steps)
        if any(t["vehicle"] == 2 and not t["active"] for t in inp["telemetry"])
    ]
    assert inactive, "the controller never saw uav2 lost"
    assert times[inactive[0]] >= a0, (times[inactive[0]], a0)
    assert inactive == list(range(inactive[0], inactive[-1] + 1)), "uav2 lost more than once"
    assert not [k for k in inactive if any(c["uav"] == 2 for c in rec.steps[k][1]["uavs"])]
    plans_after = [
        out["now_s"]
        for _, out in rec.steps[inactive[-1] + 1 :]
        if any(c["uav"] == 2 for c in out["uavs"])
    ]
    assert plans_after, "uav2 was not planned for again after its link came back"
    # both outages were logged, by vehicle
    seen = {(k, d.get("vehicle")) for _, k, d in rec.events}
    for name in ("uav2", "ugv"):
        assert {("LinkLostEvent", name), ("LinkRecoveredEvent", name)} <= seen, seen
    # the mission went on to its goal or to the time limit, not into an error
    assert result.reached_goal or (result.aborted or "").startswith("mission time limit"), result


@pytest.mark.slow
def test_a_cold_fleet_waits_to_start_and_a_uav_that_will_not_arm_is_left_out_until_it_does() -> (
    None
):
    """SITL as a user starts it: every vehicle cold (not ready for 40 s simulated), the GCS
    started at once. uav1 then refuses to arm for longer than its start sequence retries
    (start timeout 30 s): the mission goes on without it (inactive, no plans), its start is
    tried again, and it launches and is planned for. uav3 never arms: never started, it is
    not sent RTL at the end, and the result says so."""

    def before(sim: Simulator) -> None:
        sim.vehicles[1].refuse_arm = ["Arm: Gyros inconsistent"] * 8
        sim.vehicles[3].refuse_arm = ["Arm: Gyros inconsistent"] * 10_000

    result, rec, track, sim = _fly(
        25.0, ready_after_s=40.0, before=before, start_timeout_s=30.0, max_time_s=240.0
    )
    uav1, uav3 = sim.vehicles[1], sim.vehicles[3]
    assert uav1.refuse_arm == [] and uav1.autopilot.armed and uav1.autopilot.state.alt_m > 50.0
    assert not uav3.autopilot.armed and uav3.autopilot.behaviour.value != "rtl"
    assert any(track.ugv_armed)  # the UGV drove
    assert [e for e in result.errors if e.startswith("uav3: never started")], result.errors
    assert not [e for e in result.errors if e.startswith("uav1")], result.errors
    # uav1: inactive while its start failed, planned for once it flew
    inactive = [
        inp["now_s"]
        for inp, _ in rec.steps
        if any(t["vehicle"] == 1 and not t["active"] for t in inp["telemetry"])
    ]
    assert inactive, "uav1 was never reported inactive"
    later = [out["now_s"] for _, out in rec.steps if out["now_s"] > inactive[-1]
             and any(c["uav"] == 1 for c in out["uavs"])]  # fmt: skip
    assert later, "uav1 was not planned for after it launched"
    assert not any(
        c["uav"] == 1 for inp, out in rec.steps if inp["now_s"] in inactive for c in out["uavs"]
    )


@pytest.mark.slow
def test_a_uav_driven_through_mavsdk_flies_its_plans() -> None:
    board = StatusBoard(io.StringIO(), plain_period_s=0.0)
    result, rec, _track, sim = _fly(
        20.0, max_time_s=150.0, backends={"uav3": "mavsdk"}, status=board
    )
    assert result.errors == []
    # the status block: one line per vehicle with mode, position, mission progress, link
    text = board.stream.getvalue()  # type: ignore[attr-defined]
    last = text.strip().split("\n")[-4:]
    assert [line.split()[0] for line in last] == ["ugv", "uav1", "uav2", "uav3"]
    # (MAVSDK names ArduPilot's AUTO by its flight-mode enum: MISSION)
    assert all(line.split()[1] in ("AUTO", "MISSION") for line in last)
    assert all(" armed " in line and "link up" in line for line in last)
    lines = text.split("\n")
    for name in ("ugv", "uav1", "uav2", "uav3"):  # progress shows (not during an upload)
        assert any(ln.split()[:1] == [name] and re.search(r"item \d+/\d+", ln) for ln in lines)
    assert all(re.search(r"\d+% rx", line) for line in last[:3])  # pymavlink links
    plans = [out["now_s"] for _, out in rec.steps if any(c["uav"] == 3 for c in out["uavs"])]
    assert len(plans) >= 20
    uav3 = sim.vehicles[3]
    assert uav3.autopilot.armed and uav3.autopilot.state.alt_m > 50.0
    assert len(uav3.missions.items(0)) >= 2


def test_warming_up_the_planners_leaves_the_controller_untouched() -> None:
    w = link_sim.world()
    cfg = ControllerConfig(w.start_cell, w.goal_cell, n_uavs=3, seed=0)
    ctl = MissionController(w.terrain, cfg)
    twin = MissionController(w.terrain, cfg)
    gcs = LiveGcs(ctl, w, None, NAMES)
    gcs.warm_up()
    assert ctl.route is None and ctl.replans == 0 and not ctl.detected
    x, y = w.grid.cell_to_world(*w.start_cell)
    tel = [Telemetry(i, float(x) + 60.0 * i, float(y), 0.0, 120.0 * (i > 0)) for i in range(4)]
    a, b = ctl.step(0.0, tel, []), twin.step(0.0, tel, [])
    assert encode_output(0.0, a) == encode_output(0.0, b)  # same seeds, same decisions


def test_the_layer_job_copies_the_layers_before_the_step_may_change_them() -> None:
    """The live loop logs and draws the belief layers on a thread; the next controller step
    waits only for the copies (``copied``), and what is written is the layers at their step,
    whatever the controller does to its arrays afterwards. A failure reaches the loop."""
    import threading

    from gcs.live.loop import _LayersJob

    release = threading.Event()
    got: dict[str, Any] = {}

    class SlowLog:
        def layers(self, now: float, layers: dict[str, np.ndarray], *, copy: bool) -> None:
            assert release.wait(30.0)
            got.update(now=now, copy=copy, layers={k: v.copy() for k, v in layers.items()})

    lam = np.full((3, 4), 2.0)
    own = np.arange(12).reshape(3, 4)
    cov = np.zeros((3, 4))
    cov[0] = 1.0
    job = _LayersJob(7.5, {"exposure": lam, "ownership": own}, cov, 0.25, SlowLog(), None)
    assert job.copied.wait(30.0)
    lam[:] = -1.0  # the controller's next step
    own[:] = 99
    assert job.thread.is_alive()  # still writing: the step did not wait for that
    release.set()
    job.thread.join(30.0)
    job.raise_error()
    assert got["now"] == 7.5 and got["copy"] is False
    assert got["layers"]["exposure"].dtype == np.float32
    assert np.array_equal(got["layers"]["exposure"], np.full((3, 4), 2.0))
    assert np.array_equal(got["layers"]["ownership"], np.arange(12).reshape(3, 4))

    class BrokenView:
        def layers(self, now: float, layers: dict[str, np.ndarray]) -> None:
            raise OSError("the viewer went away")

    job = _LayersJob(8.0, {"exposure": lam}, cov, 0.0, None, BrokenView())
    job.thread.join(30.0)
    with pytest.raises(OSError, match="went away"):
        job.raise_error()
    job.raise_error()  # raised once


# ---- a route that outran its upload ------------------------------------------------------


@contextlib.contextmanager
def _ugv_on_the_road(autopilot: str) -> Iterator[tuple[Simulator, Any, list[Any]]]:
    """A simulated UGV (2x) flying 10 waypoints along its road, driving to item 2."""
    road = link_sim.road_mission(10, every=4)
    with (
        link_sim.running_sim(link_sim.SimVehicle("ugv", autopilot, 1), speedup=2.0) as sim,
        link_sim.fleet_for(sim, names=["ugv"]) as fleet,
    ):
        v = fleet.vehicle("ugv")
        v.wait_until(lambda s: s.latitude_deg is not None, timeout_s=5.0)
        v.fly_mission(road)
        v.wait_until(lambda s: s.mission_index == 2, timeout_s=60.0)
        yield sim, v, road


def _send_route(v: Any, route: tuple[Any, ...], base: int) -> Any:
    """The GCS's sender for a flying ``v``, given one route job; returns it when done."""
    from gcs.live.loop import _Job, _Sender

    sender = _Sender("ugv", v, compact_after=24, takeoff_alt=0.0)
    try:
        sender.started.set()  # flying: routes go up as they come
        sender.submit(_Job("route", route, base=base))
        assert link_sim.poll(lambda: sender.sent == 1 and sender.idle(), timeout_s=30.0)
    finally:
        sender.close()
    return sender


def test_a_route_joins_the_mission_onboard_without_cutting_the_ugvs_next_waypoint() -> None:
    """On a slow link the UGV can drive past the committed prefix before a route lands; the
    next route is then counted from a route that never got onboard, and its first waypoint
    is not the one the UGV drives to (the GCS's count says item 2, onboard item 2 is a
    waypoint of an older route the new one simplified away). The mission sent keeps what is
    onboard up to where the route joins it: the UGV reaches the waypoint it was driving to
    and then drives the route. (Before: the route replaced item 2, and the UGV turned from
    the middle of its leg toward the next waypoint -- across ground the simulated rover
    cannot cross, in the run that found it.)"""
    with _ugv_on_the_road("ardupilot") as (sim, v, road):
        # the route from waypoint 3: waypoint 2 is not in it
        sender = _send_route(v, tuple(road[3:]), base=2)
        assert sender.errors == []
        back = v.download_mission()
        assert [(i.x, i.y) for i in back] == [(i.x, i.y) for i in road], "a waypoint was cut"
        ugv = sim.vehicles[0].autopilot
        target = sim.vehicles[0].autopilot.item_xy(ugv.mission[3])  # road[2] (home is item 0)
        assert target is not None
        closest = math.inf

        def passed() -> bool:
            nonlocal closest
            s = ugv.state
            closest = min(closest, math.hypot(s.x_m - target[0], s.y_m - target[1]))
            return ugv.seq >= 4

        assert link_sim.poll(passed, timeout_s=60.0, period_s=0.002)
        assert closest < 2.0, closest  # through the waypoint it was driving to


class _Churning(MissionController):
    """Sends the UGV its route again (the same cells, a new route command) every 3 s of
    mission time: far more often than a route change takes to reach a UGV over a lossy link
    at 25x (a false-alarm-ridden sensor made the paper's belief do about that)."""

    _next_churn = 3.0

    def _step(self, now_s: float, telemetry: Any, observations: Any, operator: Any) -> Any:
        ugv = {t.vehicle: t for t in telemetry}.get(0)
        idle = self._pending_route is None and self._done_route is None
        if self.route is not None and ugv is not None and ugv.active and idle:
            if now_s >= self._next_churn:
                self._next_churn = now_s + 3.0
                self._ugv_leg(ugv)
                self._replan(ugv)
        return super()._step(now_s, telemetry, observations, operator)


@pytest.mark.slow
def test_a_route_changed_every_few_seconds_over_a_lossy_link_is_driven_to_the_goal() -> None:
    """Routes superseded before they land, uploads that land after the UGV drove past their
    committed prefix, a start that waits on a lossy link while the route changes: the GCS
    keeps knowing which waypoint of its route the UGV drives to, and the UGV drives on to
    the goal without turning back. (Before: in 1 run of 3 the UGV was sent across ground it
    could not cross and stood there until the mission's time ran out.)"""

    def lossy(sim: Simulator) -> None:
        sim.vehicles[0].faults.set(loss=0.2)

    result, rec, track, _sim = _fly(25.0, before=lossy, controller=_Churning, max_time_s=1500.0)
    assert result.reached_goal, result
    assert result.errors == []
    assert result.route_versions >= 60, result.route_versions  # it churned
    armed = np.flatnonzero(track.ugv_armed)
    seq = np.asarray(track.ugv_seq)[armed]
    assert np.all(np.diff(seq) >= 0), "the UGV was sent back"
    # the GCS knew the UGV's waypoint (from its MISSION_CURRENT) once it was driving
    speed = np.asarray(track.ugv_speed)[armed]
    t_moving = np.asarray(track.t)[armed][np.flatnonzero(speed > 0.05)[0]]
    known = [
        next(t for t in inp["telemetry"] if t["vehicle"] == 0)["waypoint_index"] is not None
        for inp, _ in rec.steps
        if inp["now_s"] > t_moving
    ]
    assert sum(known) >= 0.95 * len(known), (sum(known), len(known))
    longest, where = _longest_standstill(track)
    assert longest <= 1.0, f"the UGV stood still {longest:.1f} s, until {where:.1f} s"


def test_px4_is_told_the_item_to_fly_to_before_the_route_is_read_back() -> None:
    """PX4 starts an uploaded mission at the flagged item, which the UGV may have passed while
    the upload ran, and flies back to it until DO_SET_MISSION_CURRENT names the right one: so
    that goes out as soon as the upload is accepted, and the read-back (as slow as the upload
    on a lossy link) after it. (Before: after the read-back; on a 20 % lossy link at 25x the
    churning mission above reached the goal in 0 of 8 runs on PX4, 6 of 8 after.)"""
    with _ugv_on_the_road("px4") as (sim, v, road):
        sv = sim.vehicles[0]
        order: list[str] = []
        handle = sv.handle

        def spy(msg: Any, now: float) -> None:
            t = msg.get_type()
            if t in ("COMMAND_LONG", "COMMAND_INT"):
                if msg.command == mavlink_common.MAV_CMD_DO_SET_MISSION_CURRENT:
                    order.append("set_current")
            elif t in ("MISSION_COUNT", "MISSION_REQUEST_LIST", "MISSION_SET_CURRENT"):
                order.append(t)
            handle(msg, now)

        sv.handle = spy  # type: ignore[method-assign]
        sender = _send_route(v, tuple(road[2:]), base=2)
        assert sender.errors == []
        first = [t for i, t in enumerate(order) if t not in order[:i]]
        assert first[0] == "MISSION_COUNT", order
        told = first.index("set_current" if "set_current" in first else "MISSION_SET_CURRENT")
        assert told < first.index("MISSION_REQUEST_LIST"), order
        assert [(i.x, i.y) for i in v.download_mission()] == [(i.x, i.y) for i in road]
