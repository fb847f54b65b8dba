"""A hostile vehicle link toward the GCS (issue 15, section 2; sim/hostile.py): what the GCS's
decoder lets through is finite and in range, a signed fleet takes nothing from an attacker, and
the GCS flies the default mission to its goal while one UAV's link carries every kind of
hostile traffic."""

from __future__ import annotations

import dataclasses
import math

import pytest

from gcs.clock import WallClock
from gcs.link import FleetConfig, MavlinkFleet, VehicleSpec
from gcs.link.messages import (
    COMMAND_RESULTS,
    MAX_MULTIPLIER,
    MAX_RADIUS_M,
    MISSION_RESULTS,
    CommandAck,
    Footprint,
    InvalidMessage,
    MissionAck,
    ThreatDetection,
    decode,
)
from gcs.link.signing import SigningConfig
from gcs.wire.framing import Codec
from sim.hostile import KINDS, HostileFrames, HostileProxy, Phase, parse_phases, split_frames
from tests.support.link_sim import SimVehicle, poll, running_sim

KEY = bytes(range(32))


def _floats(value: object) -> list[float]:
    out: list[float] = []
    for f in dataclasses.fields(value):  # type: ignore[arg-type]
        v = getattr(value, f.name)
        if isinstance(v, float):
            out.append(v)
        elif isinstance(v, tuple):
            out += [x for x in v if isinstance(x, float)]
    return out


def test_the_hostile_traffic_frames_and_splits_back_exactly() -> None:
    a, b = HostileFrames(seed=3), HostileFrames(seed=3)
    for kind in KINDS:
        units = [a.make(kind) for _ in range(300)]
        assert units == [b.make(kind) for _ in range(300)]  # deterministic by seed
        data = b"".join(units)
        buf = bytearray(data)
        parts = split_frames(buf)
        assert b"".join(parts) + bytes(buf) == data
    with pytest.raises(ValueError, match="unknown hostile traffic kind"):
        a.make("nice")
    assert parse_phases("flood:10000:5,payload:20:1.5") == [
        Phase("flood", 10000.0, 5.0), Phase("payload", 20.0, 1.5)
    ]  # fmt: skip
    for bad in ("flood:10", "flood:x:1", "flood:-1:1", "calm:1:1"):
        with pytest.raises(ValueError):
            parse_phases(bad)


@pytest.mark.parametrize("kind", ["nonfinite", "absurd", "payload", "bitflip", "random"])
def test_what_the_decoder_lets_through_is_finite_and_in_range(kind: str) -> None:
    frames = HostileFrames(seed=11)
    codec = Codec(src_system=255, src_component=190)
    raws = codec.feed(b"".join(frames.make(kind) for _ in range(3000)))
    refused = taken = 0
    for raw in raws:
        try:
            value = decode(raw)
        except InvalidMessage:
            refused += 1
            continue
        if value is None:
            continue
        taken += 1
        assert all(math.isfinite(x) for x in _floats(value)), value
        if isinstance(value, ThreatDetection):
            assert 0 < value.radius_m <= MAX_RADIUS_M and 1 <= value.multiplier <= MAX_MULTIPLIER
            assert 0 <= value.confidence <= 1
        if isinstance(value, Footprint):
            assert 0 < value.radius_m <= MAX_RADIUS_M and 0 <= value.quality <= 1
        if isinstance(value, MissionAck):
            assert value.result in MISSION_RESULTS
        if isinstance(value, CommandAck):
            assert value.result in COMMAND_RESULTS
    if kind in ("nonfinite", "payload"):
        assert refused > 1000, (refused, taken)


def test_a_signed_fleet_takes_nothing_from_an_unsigned_attacker() -> None:
    """Every kind of hostile traffic, unsigned, on a signed vehicle's link: all of it is
    refused (or, for whitelisted heartbeats, ignored): no vehicle claimed, no payload report,
    no field decoded, the vehicle's state is its own."""
    with running_sim(SimVehicle("fixed_wing", "ardupilot", 4), speedup=10.0,
                     signing_key=KEY) as sim:  # fmt: skip
        host, port = (
            sim.endpoints[0].rpartition(":")[0].partition(":")[2],
            int(sim.endpoints[0].rpartition(":")[2]),
        )
        phases = [Phase(k, 2000.0, 0.5) for k in KINDS]
        frames = HostileFrames(seed=5, victim=4, others=(1, 2, 3))
        with HostileProxy((host, port), phases, frames=frames, start_after_s=1.0) as proxy:
            cfg = FleetConfig(
                vehicles=(VehicleSpec("uav3", f"tcp:127.0.0.1:{proxy.port}", sysid=4),),
                signing=SigningConfig(KEY),
            )
            with MavlinkFleet(cfg, clock=WallClock(speedup=10.0)) as fleet:
                fleet.wait_for_vehicles(timeout_s=30.0)
                v = fleet.vehicle(4)
                assert proxy.done.wait(timeout=60.0)
                assert poll(lambda: fleet.rx_totals().signature_rejected > 3000, timeout_s=30.0)
                rx = fleet.rx_totals()
                assert rx.invalid_fields == 0  # nothing unsigned reached the decoder
                assert rx.unsigned_ignored > 0  # the unsigned heartbeats: noted, not used
                assert fleet.collisions == []  # no one claimed another vehicle's id
                assert [x.sysid for x in fleet.vehicles()] == [4]
                assert fleet.payload_messages() == [] or all(
                    m.sysid == 4
                    for m in fleet.payload_messages()  # type: ignore[attr-defined]
                )
                st = v.state()
                assert v.link_up and st.latitude_deg is not None and not st.armed
                assert v.boot_time_outliers == 0
    assert sum(proxy.counts[k] for k in KINDS) >= len(KINDS) * 900


@pytest.mark.slow
def test_the_gcs_flies_the_mission_to_its_goal_through_an_attack() -> None:
    """``outrider gcs`` and the simulator, uav3's link through the hostile proxy: every kind
    in turn (200,000 units in all), then plain forwarding."""
    from benchmarks.bench_attack import run

    phases = tuple((k, 10_000.0 if k == "flood" else 4_000.0, 6.0) for k in KINDS)
    r = run(progress=False, phases=phases, baseline_s=10.0, verify=True)
    assert r["gcs_exit"] == 0 and r["reached_goal"] is True, r
    assert sum(r["units_sent"].values()) >= 0.9 * sum(p[1] * p[2] for p in phases)
    assert r["layers_finite"] and r["detections_finite"]
    assert r["verified"], r.get("verify")
    uav3 = r["gcs_links"]["uav3"]
    for counter in ("garbage_bytes", "bad_crc", "bad_frame", "invalid_fields"):
        assert uav3.get(counter, 0) > 100, uav3  # counted, not silently eaten
    for other in ("ugv", "uav1", "uav2"):  # the other links saw none of it
        assert not {"garbage_bytes", "bad_crc", "invalid_fields"} & set(r["gcs_links"][other])
    assert r["gcs_payload"]["deferred"] > 0  # the payload flood was spread, not applied at once
    # the operator is told: refused frames in /gcs/status and on the logger, for uav3 only
    assert r["status_rx_refused"]["uav3"] > 1000 and r["status_rx_refused"]["uav1"] == 0
    assert r["gcs_said_refused"]["uav3"] >= 1 and r["gcs_said_refused"]["uav1"] == 0
    # memory stays bounded: the attack's peak within 1.5x the baseline's
    assert r["rss_peak_mb_attack"] < 1.5 * r["baseline"]["rss_peak_mb"], r
