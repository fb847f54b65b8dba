"""MAVLink benchmark (issue 5): the simulator's real-time capacity and the GCS link.

* ``sim_vehicles_realtime``: vehicles the simulator sustains at 10 Hz telemetry in real time on
  one core -- measured by :func:`benchmarks.bench_mavlink_sim.run_sim_bench` (the simulator's
  own benchmark), whose figures are merged in.
* ``upload_100_s``: a 100-item mission upload (MISSION_COUNT to the final MISSION_ACK) from
  :class:`gcs.link.MavlinkFleet` to a simulated vehicle over loopback TCP, median of
  ``repeats``; ``upload_100_verified_s`` adds the read-back. Target <= 0.5 s.
* ``upload_100_loss20_s``: the same with the simulator dropping 20% of the frames in each
  direction (median; ``_max_s`` the worst), with the GCS's RTT-adaptive re-sends (the default);
  ``upload_100_loss20_spec_timeouts_s`` with the spec's fixed 250 ms / 1500 ms timeouts
  instead. Target <= 10 s. ``*_failures`` count transfers (upload or read-back) that ran out of
  retries; their times are left out of the medians.
* ingest: the simulator benchmark's load -- N vehicles (N = the simulator's real-time figure,
  at most ``max_ingest_vehicles``) in their own process pinned to one CPU, every one streaming
  its 10 Hz telemetry (UAVs circling with their payloads) -- into one GCS ``udpin`` port for
  ``ingest_s`` seconds: ``ingest_msgs_s`` decoded per second (``ingest_offered_msgs_s`` what
  the simulator benchmark counted it sends), ``ingest_lag_s`` how far the freshest telemetry
  fell behind the vehicles' clocks over the run (a backlog grows it), ``ingest_lost_frames``
  sequence gaps, ``ingest_gcs_cpu`` the GCS process's CPU share (it includes the fleet's
  heartbeats, probes and the registry), ``ingest_rx_queue_max_bytes`` the most the kernel held
  unread for the GCS (sampled), ``ingest_sim_max_lag_s`` the simulator's own lag (its vehicles'
  clocks falling behind are not the GCS's backlog). ``ingest_capacity_msgs_s`` is the GCS's
  own ceiling: pre-encoded telemetry pushed through its framing, decoding and dispatch on one
  thread as fast as it goes.

Timings are wall time on this machine. The simulator runs at ``speedup`` 1 throughout: its
vehicles' mission-protocol timeouts (250 ms re-request, 5 s abandon) run on simulated time as
an autopilot SITL's do, so a sped-up vehicle gives up K times sooner than a real one.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
from pathlib import Path
from typing import Any

from gcs.clock import WallClock
from gcs.link import (
    FleetConfig,
    LinkTiming,
    MavlinkFleet,
    MissionItem,
    MissionTransferFailed,
    VehicleSpec,
)

SIM_RATE_MSGS_PER_VEHICLE_S = 4 * 10 + 6 * 1 + 1  # 10 Hz streams, 1 Hz streams, heartbeat


def _line(lat: float, lon: float, n: int) -> list[MissionItem]:
    return [MissionItem.waypoint(lat + i * 2e-5, lon + i * 1e-5, 0.0) for i in range(1, n + 1)]


def bench_uploads(
    *, repeats: int = 5, items: int = 100, loss: float = 0.0, adaptive: bool = True
) -> dict[str, float]:
    """Median/max upload time of ``items`` items to one in-process simulated UGV."""
    from sim.mavlink.simulator import SimConfig, Simulator, SimWorld
    from sim.mavlink.vehicle import VehicleSpec as SimVehicle

    world = SimWorld.build(seed=1, size_m=2000.0)
    cfg = SimConfig(
        vehicles=(SimVehicle("ugv", "ardupilot", 1, "tcp:127.0.0.1:0"),),
        speedup=1.0,  # the vehicle's own protocol timeouts are simulated time: keep them real
        world_size_m=2000.0,
        fault_seed=7,
    )
    timing = LinkTiming(adaptive_item_timeout=adaptive)
    up: list[float] = []
    verified: list[float] = []
    with Simulator(cfg, world=world) as sim:
        sim.start()
        spec = VehicleSpec("ugv", sim.endpoints[0], sysid=1)
        with MavlinkFleet(FleetConfig(vehicles=(spec,), timing=timing), clock=WallClock()) as fleet:
            fleet.wait_for_vehicles(timeout_s=30.0)
            v = fleet.vehicle("ugv")
            st = v.wait_until(lambda s: s.latitude_deg is not None, timeout_s=30.0)
            mission = _line(st.latitude_deg or 0.0, st.longitude_deg or 0.0, items)
            v.upload_mission(mission)  # warm-up (and RTT samples), lossless
            sim.vehicles[0].faults.set(loss=loss)
            failures = 0
            for _ in range(repeats):
                try:
                    report = v.upload_mission(mission, verify=True)
                except MissionTransferFailed:
                    failures += 1  # reported, not hidden: the spec's retries can run out
                    continue
                up.append(report.upload_seconds)
                verified.append(report.seconds)
            sim.vehicles[0].faults.set(loss=0.0)
    nan = float("nan")
    return {
        "median_s": statistics.median(up) if up else nan,
        "max_s": max(up) if up else nan,
        "verified_median_s": statistics.median(verified) if verified else nan,
        "failures": float(failures),
    }


def bench_ingest(
    n_vehicles: int, *, duration_s: float = 5.0, warmup_s: float = 2.0
) -> dict[str, float]:
    """N simulated vehicles (the simulator benchmark's worker: one UGV driving, N - 1 UAVs
    circling with their payloads, in its own process pinned to one CPU) streaming to one
    GCS udpin port, as :func:`benchmarks.bench_mavlink_sim.measure` streams to its counter."""
    from benchmarks import bench_mavlink_sim

    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    sim_cpu = cpus[-1] if len(cpus) > 1 else None
    if sim_cpu is not None:  # the GCS keeps to the other cores
        os.sched_setaffinity(0, set(cpus) - {sim_cpu})
    cfg = FleetConfig(endpoints=("udpin:127.0.0.1:0",), stream_rates_hz={})
    wall = WallClock()
    worker: dict[str, Any] = {}
    queue_max = 0
    fleet = MavlinkFleet(cfg)
    try:
        fleet.open()
        port = int(fleet.endpoints[0].rsplit(":", 1)[1])
        cmd = bench_mavlink_sim._worker_cmd(n_vehicles, port, warmup_s + duration_s + 2.0, sim_cpu)
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            fleet.wait_for(lambda: len(fleet.vehicles()) >= n_vehicles, 30.0, "ingest vehicles")
            WallClock().sleep(warmup_s)
            vehicles = fleet.vehicles()
            probes = vehicles[:: max(1, len(vehicles) // 16)]  # lag sampled on ~16 of them
            rx0 = fleet.rx_totals()
            cpu0 = sum(os.times()[:2])
            t0 = wall.now()
            boot0 = {v.name: v.state().time_boot_s or 0.0 for v in probes}
            lags = []
            while wall.now() - t0 < duration_s:
                WallClock().sleep(0.25)
                t = wall.now() - t0
                for v in probes:
                    lags.append(t - ((v.state().time_boot_s or 0.0) - boot0[v.name]))
                queue_max = max(queue_max, _udp_rx_queue_bytes(port))
            elapsed = wall.now() - t0
            cpu = sum(os.times()[:2]) - cpu0
            rx = fleet.rx_totals()
            up = sum(1 for v in vehicles if v.link_up)
        finally:
            try:
                out, _ = proc.communicate(timeout=30.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, _ = proc.communicate()
        lines = out.strip().splitlines()
        if lines:
            worker = json.loads(lines[-1])
    finally:
        fleet.close()
        if sim_cpu is not None:
            os.sched_setaffinity(0, set(cpus))
    return {
        "ingest_vehicles": float(n_vehicles),
        "ingest_msgs_s": (rx.messages - rx0.messages) / elapsed,
        "ingest_lag_s": max(lags) if lags else float("nan"),
        "ingest_gcs_cpu": cpu / elapsed,
        "ingest_lost_frames": float(rx.lost - rx0.lost),
        "ingest_links_up": float(up),
        "ingest_rx_queue_max_bytes": float(queue_max),
        "ingest_sim_max_lag_s": float(worker.get("max_lag_s", float("nan"))),
    }


def _udp_rx_queue_bytes(port: int) -> int:
    """Bytes waiting in the kernel's receive queue of our UDP port (Linux /proc/net/udp;
    0 elsewhere): what the GCS has not read yet."""
    try:
        rows = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return 0
    total = 0
    for row in rows:
        parts = row.split()
        local, queues = parts[1], parts[4]
        if int(local.split(":")[1], 16) == port:
            total += int(queues.split(":")[1], 16)
    return total


def bench_ingest_capacity(*, n_vehicles: int = 20, seconds_of_traffic: float = 5.0) -> float:
    """Messages per second the GCS frames, decodes and dispatches on one thread."""
    from pymavlink.dialects.v20 import common as mavlink

    from gcs.link.fleet import _Link
    from gcs.net.transport import Received, UdpIn
    from gcs.wire.endpoint import parse_endpoint

    fleet = MavlinkFleet(FleetConfig(stream_rates_hz={}))
    link_frames: list[bytes] = []
    for sysid in range(1, n_vehicles + 1):
        mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        for k in range(int(seconds_of_traffic * 10)):
            t_ms = k * 100
            msgs = [
                mavlink.MAVLink_global_position_int_message(
                    t_ms, 495_000_000 + k, 112_600_000, 300_000, 40_000, 100, 200, 0, 9000
                ),
                mavlink.MAVLink_gps_raw_int_message(
                    t_ms * 1000, 3, 495_000_000, 112_600_000, 300_000, 100, 100, 1000, 9000, 12
                ),
                mavlink.MAVLink_attitude_message(t_ms, 0.01, 0.02, 1.5, 0.0, 0.0, 0.0),
                mavlink.MAVLink_vfr_hud_message(20.0, 20.0, 90, 50, 340.0, 0.0),
            ]
            if k % 10 == 0:
                msgs.append(mavlink.MAVLink_heartbeat_message(1, 3, 129, 10, 4, 3))
                msgs.append(mavlink.MAVLink_sys_status_message(0, 0, 0, 500, 12000, 100, 80,
                                                               0, 0, 0, 0, 0, 0))  # fmt: skip
            data = b""
            for m in msgs:
                data += bytes(m.pack(mav))
                mav.seq = (mav.seq + 1) % 256
            link_frames.append(data)
    transport = UdpIn(parse_endpoint("udpin:127.0.0.1:0"))
    try:
        link = _Link(transport, gcs=(255, 190), dialect=fleet.dialect, signing=None)
        peers = [("127.0.0.1", 20000 + i) for i in range(n_vehicles)]
        wall = WallClock()
        t0 = wall.now()
        with fleet._cond:
            for i, data in enumerate(link_frames):
                fleet._ingest(link, Received(data, peers[i // int(seconds_of_traffic * 10)], True),
                              0.0, 0.0)  # fmt: skip
        elapsed = wall.now() - t0
        n = link.counters.messages
    finally:
        transport.close()
    return n / elapsed


def run(*, progress: bool = True, repeats: int = 5, ingest_s: float = 5.0,
        max_ingest_vehicles: int = 254) -> dict[str, Any]:  # fmt: skip
    result: dict[str, Any] = {}
    try:
        from benchmarks.bench_mavlink_sim import run_sim_bench
    except ImportError as exc:  # the simulator's half of the benchmark is not there
        result["sim_vehicles_realtime"] = None
        result["sim_bench_error"] = f"benchmarks.bench_mavlink_sim unavailable: {exc}"
    else:
        if progress:
            print("bench mavlink: simulator capacity ...", flush=True)
        result.update(run_sim_bench())
    if progress:
        print("bench mavlink: uploads over loopback ...", flush=True)
    clean = bench_uploads(repeats=repeats)
    result["upload_100_s"] = clean["median_s"]
    result["upload_100_max_s"] = clean["max_s"]
    result["upload_100_verified_s"] = clean["verified_median_s"]
    if progress:
        print("bench mavlink: uploads with 20% loss ...", flush=True)
    lossy = bench_uploads(repeats=repeats, loss=0.2)
    result["upload_100_loss20_s"] = lossy["median_s"]
    result["upload_100_loss20_max_s"] = lossy["max_s"]
    result["upload_100_loss20_verified_s"] = lossy["verified_median_s"]
    result["upload_100_loss20_failures"] = lossy["failures"]
    spec = bench_uploads(repeats=repeats, loss=0.2, adaptive=False)
    result["upload_100_loss20_spec_timeouts_s"] = spec["median_s"]
    result["upload_100_loss20_spec_timeouts_failures"] = spec["failures"]
    if progress:
        print("bench mavlink: GCS ingest ...", flush=True)
    result["ingest_capacity_msgs_s"] = bench_ingest_capacity()
    result["ingest_capacity_vehicles_10hz"] = (
        result["ingest_capacity_msgs_s"] / SIM_RATE_MSGS_PER_VEHICLE_S
    )
    n = result.get("sim_vehicles_realtime") or 20
    n = int(max(2, min(int(n), max_ingest_vehicles)))
    result.update(bench_ingest(n, duration_s=ingest_s))
    per_vehicle = result.get("sim_msgs_per_vehicle_s")
    if per_vehicle:
        result["ingest_offered_msgs_s"] = n * float(per_vehicle)
    return result
