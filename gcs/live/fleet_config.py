"""The MAVLink fleet of a mission file: what the link layer connects to, from what the mission
file says (the link layer itself knows no mission files)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from gcs.link.fleet import FleetConfig, VehicleSpec
from gcs.link.signing import SigningConfig
from gcs.link.timing import LinkTiming
from gcs.mission import MissionFile, gcs_endpoint
from planners.errors import ValidationError

__all__ = ["fleet_config"]


def fleet_config(
    mission: MissionFile,
    *,
    endpoints: Sequence[str] | None = None,
    backends: Mapping[str, str] | None = None,
    signing: SigningConfig | None = None,
    timing: LinkTiming | None = None,
) -> FleetConfig:
    """The fleet of ``mission``: each vehicle's endpoint turned to the GCS's side (``udpout``
    there is ``udpin`` here), its sysid expected, ``backends`` naming the vehicles to drive
    through MAVSDK. ``endpoints`` replaces the file's vehicle endpoints (in order; e.g. the
    ephemeral ports an ``outrider sim --base-port 0`` reports on its READY line)."""
    eps = list(endpoints) if endpoints is not None else [v.endpoint for v in mission.vehicles]
    if len(eps) != len(mission.vehicles):
        raise ValidationError(
            f"{len(eps)} endpoints given for the {len(mission.vehicles)} vehicles of "
            f"{mission.source}"
        )
    chosen = dict(backends or {})
    unknown = set(chosen) - {v.name for v in mission.vehicles}
    if unknown:
        raise ValidationError(f"backends for vehicles not in the mission: {sorted(unknown)}")
    specs = tuple(
        VehicleSpec(
            v.name,
            gcs_endpoint(ep),
            sysid=v.sysid,
            backend=chosen.get(v.name, "pymavlink"),
        )
        for v, ep in zip(mission.vehicles, eps, strict=True)
    )
    return FleetConfig(vehicles=specs, signing=signing, timing=timing or LinkTiming())
