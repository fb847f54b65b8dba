"""The simulator's real-time capacity: how many vehicles ``outrider sim`` sustains with their
10 Hz telemetry, in real time, on one core.

Method: the simulator runs in a worker process pinned to one CPU (``os.sched_setaffinity``) at
``speedup`` 1 with N vehicles -- one UGV driving and N - 1 fixed-wing UAVs flying with their
sensor payloads (footprints, rates, detections) -- each on its own ``udpout`` endpoint to a
receiver in this process (the other core), which counts every vehicle's GLOBAL_POSITION_INT.
N is *sustained* when, after a warm-up, (a) the simulation kept up with the wall clock (its
lag stayed under ``max_lag_s``) and (b) every vehicle's position reports arrived at >= 9.5 Hz.
N doubles from ``start`` until a run fails (then bisects) or N reaches 254 -- a MAVLink
network has system ids 1..255 and the GCS takes 255, so one simulator cannot serve more;
``sim_vehicles_realtime`` is the largest N that passed and ``sim_vehicles_realtime_limit``
says what stopped it (the CPU, or the system-id space). The worker also reports its CPU
time: ``sim_cpu_share_at_capacity`` (of the pinned core) and ``sim_cpu_ms_per_vehicle_s``
(CPU ms per vehicle per simulated second) say how much room the core had left.
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import time
from collections import Counter
from typing import Any

from gcs.clock import WallClock

GPI = 33  # GLOBAL_POSITION_INT
TARGET_HZ = 9.5
MAX_VEHICLES = 254  # MAVLink system ids 1..254, the GCS being 255


def _count_frames(data: bytes, counts: Counter[int], totals: list[int]) -> None:
    """Count GLOBAL_POSITION_INT per system in a datagram of concatenated MAVLink 2 frames
    (header fields only: no decoding)."""
    i, n = 0, len(data)
    while i + 12 <= n and data[i] == 0xFD:
        plen, flags, sysid = data[i + 1], data[i + 2], data[i + 5]
        msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        if msgid == GPI:
            counts[sysid] += 1
        totals[0] += 1
        i += 12 + plen + (13 if flags & 1 else 0)


def _worker_cmd(n: int, port: int, duration_s: float, cpu: int | None) -> list[str]:
    args = [sys.executable, "-m", "benchmarks.bench_mavlink_sim", "--worker", str(n), str(port)]
    args += [str(duration_s), "-1" if cpu is None else str(cpu)]
    return args


def measure(
    n: int, *, duration_s: float = 4.0, warmup_s: float = 1.0, cpu: int | None = None
) -> dict[str, Any]:
    """One run with ``n`` vehicles; the receiver's and the worker's figures."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.2)
        port = sock.getsockname()[1]
        proc = subprocess.Popen(
            _worker_cmd(n, port, duration_s + warmup_s, cpu),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        counts: Counter[int] = Counter()
        totals = [0]
        clock = WallClock()
        first_s: float | None = None
        window_start: Counter[int] | None = None
        start_total = 0
        try:
            while proc.poll() is None:
                try:
                    data = sock.recv(65536)
                except TimeoutError:
                    continue
                now = clock.now()
                if first_s is None:
                    first_s = now
                if window_start is None and now - first_s >= warmup_s:
                    window_start = Counter(counts)
                    start_total = totals[0]
                    t_window = now
                _count_frames(data, counts, totals)
                if window_start is not None:
                    t_last = now
            out, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        worker = json.loads(out.strip().splitlines()[-1]) if out.strip() else {"error": err[-500:]}
    finally:
        sock.close()
    if window_start is None or first_s is None:
        return {"n": n, "ok": False, "worker": worker}
    span = max(1e-6, t_last - t_window)
    rates = [(counts[s] - window_start.get(s, 0)) / span for s in range(1, n + 1)]
    min_hz = min(rates) if rates else 0.0
    return {
        "n": n,
        "min_hz": min_hz,
        "msgs_s": (totals[0] - start_total) / span,
        "worker": worker,
        "ok": bool(min_hz >= TARGET_HZ and float(worker.get("max_lag_s", math.inf)) <= 0.1),
    }


def run_sim_bench(
    *,
    start: int = 32,
    max_vehicles: int = MAX_VEHICLES,
    duration_s: float = 4.0,
    bisect_steps: int = 3,
) -> dict[str, Any]:
    """The simulator's real-time capacity (see the module docstring)."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    cpu = cpus[-1] if len(cpus) > 1 else None
    runs: list[dict[str, Any]] = []
    good, bad = 0, None
    n = min(start, max_vehicles)
    while True:
        r = measure(n, duration_s=duration_s, cpu=cpu)
        runs.append(r)
        if not r["ok"]:
            bad = n
            break
        good = n
        if n >= max_vehicles:
            break
        n = min(2 * n, max_vehicles)
    for _ in range(bisect_steps if bad is not None else 0):
        mid = (good + bad) // 2
        if mid <= good or mid >= bad:
            break
        r = measure(mid, duration_s=duration_s, cpu=cpu)
        runs.append(r)
        if r["ok"]:
            good = mid
        else:
            bad = mid

    def num(v: Any, nd: int) -> float | None:
        return None if v is None or not math.isfinite(v) else round(float(v), nd)

    best = max((r for r in runs if r["ok"]), key=lambda r: r["n"], default=None)
    result: dict[str, Any] = {
        "sim_vehicles_realtime": good,
        "sim_vehicles_realtime_limit": (
            "cpu" if bad is not None else f"system ids: {MAX_VEHICLES} vehicles + the GCS's 255"
        ),
        "sim_runs": [
            {
                "vehicles": r["n"],
                "ok": r["ok"],
                "min_position_hz": num(r.get("min_hz"), 2),
                "max_lag_s": num(r["worker"].get("max_lag_s"), 4),
                "cpu_share": num(r["worker"].get("cpu_share"), 3),
            }
            for r in runs
        ],
        "sim_pinned_cpu": cpu,
    }
    if best is not None:
        w = best["worker"]
        result["sim_cpu_share_at_capacity"] = num(w["cpu_share"], 3)
        result["sim_cpu_ms_per_vehicle_s"] = num(1000.0 * w["cpu_s"] / (best["n"] * w["sim_s"]), 3)
        result["sim_msgs_per_vehicle_s"] = num(best["msgs_s"] / best["n"], 1)
    return result


def run(*, progress: bool = True) -> dict[str, Any]:
    """``outrider bench``-style entry point."""
    return run_sim_bench()


def _worker(n: int, port: int, duration_s: float, cpu: int) -> None:
    """Run ``n`` vehicles in real time for ``duration_s`` and print the figures as JSON."""
    if cpu >= 0:
        os.sched_setaffinity(0, {cpu})
    from sim.mavlink.modes import Behaviour
    from sim.mavlink.simulator import SimConfig, Simulator, SimWorld
    from sim.mavlink.vehicle import VehicleSpec
    from sim.vehicles import VehicleState

    world = SimWorld.build(seed=1, size_m=3000.0)
    specs = [VehicleSpec("ugv", "ardupilot", 1, f"udpout:127.0.0.1:{port}")]
    specs += [
        VehicleSpec("fixed_wing", "ardupilot", k + 1, f"udpout:127.0.0.1:{port}")
        for k in range(1, n)
    ]
    sim = Simulator(SimConfig(vehicles=tuple(specs), speedup=1.0), world=world)
    with sim:
        g = world.grid
        x0, y0, x1, y1 = g.bounds_xy
        for i, v in enumerate(sim.vehicles):
            ap = v.autopilot
            ap.armed = True
            if v.kind == "ugv":
                gx, gy = g.cell_to_world(*world.goal_cell)
                ap.set_behaviour(Behaviour.GUIDED)
                ap.goto(float(gx), float(gy), None)
            else:  # airborne, circling at 120 m over spread-out points
                fx = (i * 0.618) % 1.0
                fy = (i * 0.382) % 1.0
                x, y = x0 + (0.2 + 0.6 * fx) * (x1 - x0), y0 + (0.2 + 0.6 * fy) * (y1 - y0)
                ap.state = VehicleState(x, y, 0.0, 120.0, 30.0)
                ap.landed = False
                ap.set_behaviour(Behaviour.HOLD)
        cpu0 = time.process_time()
        sim.run(duration_s=duration_s)
        cpu_s = time.process_time() - cpu0
        wall_s = sim.stats["wall_s"]
        out = {
            "vehicles": n,
            "sim_s": sim.t,
            "wall_s": wall_s,
            "cpu_s": cpu_s,
            "cpu_share": cpu_s / max(wall_s, 1e-9),
            "max_lag_s": sim.stats["max_lag_s"],
            "tx_frames": sum(v.counters["tx_frames"] for v in sim.vehicles),
        }
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    if len(sys.argv) == 6 and sys.argv[1] == "--worker":
        _worker(int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5]))
    else:
        print(json.dumps(run_sim_bench(), indent=2))
