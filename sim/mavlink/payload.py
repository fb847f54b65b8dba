"""The UAV's sensor payload as a MAVLink component (MAV_COMP_ID_ONBOARD_COMPUTER = 191).

Sensing is the in-process fleet's (PARAMETERS.md, :mod:`sim.local`): every ``period_s`` of
vehicle time, while the UAV is airborne, the sensor observes the nadir disc of
``footprint_radius_m`` under it; it reports

* OUTRIDER_FOOTPRINT: where (centre, radius, sensor altitude), the detection probability
  (``quality``), the mean observed base log-rate over the disc, and how many detections and
  rate chunks follow;
* OUTRIDER_FOOTPRINT_RATES: the observed base log-rates over the footprint's grid window, in
  chunks of 112 cells, log-rate x 1000 as int16, INT16_MAX outside the disc;
* OUTRIDER_THREAT_DETECTION: every threat zone the world's detection rule gives, with its id,
  centre, radius, multiplier and the sensor's confidence -- again on every footprint that still
  sees it.

What the sensor reports is the lockstep fleet's sensor model (:mod:`sim.sensor`,
``SensorParams.model``, the mission's ``[sensor]`` table): noise-free by default (the truth,
confidence ``SensorParams.confidence``), else with its detection probability, false alarms,
log-rate noise and position error, drawn from a stream of the payload's own (seeded by the
model's seed and the vehicle's system id; a reboot does not restart it).

The component also sends its own HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, autopilot INVALID)
at 1 Hz and answers commands addressed to it with MAV_RESULT_UNSUPPORTED.

:class:`PayloadOnly` is the same sensor attached to an external vehicle (``outrider sim
--payload-only --attach ENDPOINT``): it follows that vehicle's GLOBAL_POSITION_INT and sends
its reports into the same link with the vehicle's system id, so a real autopilot (e.g.
ArduPilot SITL) flies while the world stays simulated. Its times are the vehicle's
(``time_boot_ms`` of the position it used).
"""

from __future__ import annotations

import collections
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.wire.dialect import outrider as mavlink
from gcs.wire.tunnel import WRAPPED_IDS, Wrapper
from planners.belief import Footprint
from planners.grid import Grid
from sim.sensor import SensorModel, SensorNoise
from sim.world import GroundTruth

__all__ = ["COMPID", "PayloadOnly", "SensorParams", "SensorPayload"]

log = logging.getLogger(__name__)

COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
RATES_PER_MSG = 112
INT16_MAX = 32767


@dataclass(frozen=True)
class SensorParams:
    """footprint_radius_m : nadir disc radius (PARAMETERS.md: 200 m).
    period_s : time between observations [s] (as the in-process fleet: 1 s).
    min_alt_m : the sensor observes only above this altitude over home [m].
    quality, confidence : reported detection probability / detection confidence (noise-free: 1).
    send_rates : also send the observed log-rates (OUTRIDER_FOOTPRINT_RATES).
    observed_rate : "base": the base log-rate (PARAMETERS.md); "true": the true log-rate,
        threat amplification included (as :class:`sim.local.FleetParams`).
    model : the sensor model (:mod:`sim.sensor`); a noisy one reports its own confidence per
        detection and its nadir p_d as ``quality``.
    """

    footprint_radius_m: float = 200.0
    period_s: float = 1.0
    min_alt_m: float = 5.0
    quality: float = 1.0
    confidence: float = 1.0
    send_rates: bool = True
    observed_rate: str = "base"
    model: SensorModel = field(default_factory=SensorModel)

    def __post_init__(self) -> None:
        if self.observed_rate not in ("base", "true"):
            raise ValueError(f"observed_rate must be base or true, got {self.observed_rate!r}")


class SensorPayload:
    """The sensor of one UAV; ``send(msg)`` sends as component 191 of the UAV's system."""

    def __init__(
        self,
        *,
        truth: GroundTruth,
        send: Callable[[Any], None],
        params: SensorParams | None = None,
        counters: collections.Counter[str] | None = None,
        stream: int = 1,
    ) -> None:
        self.truth = truth
        self.grid: Grid = truth.grid
        self.p = params or SensorParams()
        self._send = send
        self.counters = counters if counters is not None else collections.Counter()
        self._true_log_rate: np.ndarray | None = None
        self.noise = SensorNoise(self.p.model, stream)
        self.reset(0.0)

    def _observed(self) -> np.ndarray:
        if self.p.observed_rate == "base":
            return self.truth.base_log_rate
        if self._true_log_rate is None:
            self._true_log_rate = np.log(self.truth.rate())
        return self._true_log_rate

    def reset(self, now: float) -> None:
        """Boot (again) at vehicle time ``now`` [s]."""
        self._next_hb = now
        self._next_sense = now
        self.footprint_seq = 0
        self.detection_seq = 0

    def heartbeat(self) -> Any:
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_ACTIVE,
            3,
        )

    def tick(
        self, now: float, time_boot_ms: int, x_m: float, y_m: float, alt_m: float, airborne: bool
    ) -> None:
        """Vehicle time ``now`` [s]; the UAV at world ``(x_m, y_m)``, ``alt_m`` over home."""
        if now + 1e-9 >= self._next_hb:
            self._next_hb = max(self._next_hb + 1.0, now + 0.5)
            self._send(self.heartbeat())
        if now + 1e-9 < self._next_sense:
            return
        self._next_sense += self.p.period_s
        if self._next_sense <= now:  # fell behind (vehicle time jumped): realign
            self._next_sense = now + self.p.period_s
        if airborne and alt_m >= self.p.min_alt_m and math.isfinite(x_m) and math.isfinite(y_m):
            self.observe(time_boot_ms, x_m, y_m, alt_m)

    def observe(self, time_boot_ms: int, x_m: float, y_m: float, alt_m: float) -> None:
        """One observation of the disc under ``(x_m, y_m)``: footprint, rates, detections."""
        g = self.grid
        r = self.p.footprint_radius_m
        # the disc is centred on the point as reported (degE7), so a receiver that turns the
        # reported lat/lon back into grid coordinates gets the very same window and mask
        lat0, lon0 = g.world_to_latlon(x_m, y_m)
        lat, lon = round(float(lat0) * 1e7) * 1e-7, round(float(lon0) * 1e7) * 1e-7
        cx, cy = g.latlon_to_world(lat, lon)
        fp = Footprint.disc(g, float(cx), float(cy), r)
        mean = math.nan
        window: np.ndarray | None = None
        zones = self.truth.detect(x_m, y_m, r)
        true_mu = None if fp is None else self._observed()[fp.rows, fp.cols]
        look = self.noise.look(
            x_m, y_m, r, true_mu, zones, [self.truth.detect_reach_m(t, r) for t in zones]
        )
        if fp is not None and look.log_rates is not None:
            mu = look.log_rates
            mean = float(mu[fp.mask].mean())
            window = np.where(fp.mask, np.round(mu * 1000.0), INT16_MAX)
            window = np.clip(window, -32768, INT16_MAX).astype(np.int16)
        threats = look.threats
        noisy = not self.p.model.noise_free
        quality = self.p.model.p_d_nadir if noisy else self.p.quality
        chunks = 0
        if (
            self.p.send_rates
            and window is not None
            and window.shape[0] < 256
            and window.shape[1] < 256
        ):
            chunks = math.ceil(window.size / RATES_PER_MSG)
        self.footprint_seq += 1
        seq = self.footprint_seq
        self._send(
            mavlink.MAVLink_outrider_footprint_message(
                time_boot_ms,
                seq,
                round(float(lat) * 1e7),
                round(float(lon) * 1e7),
                float(alt_m),
                float(r),
                float(quality),
                mean,
                min(len(threats), 255),
                chunks,
            )
        )
        self.counters["payload_footprints"] += 1
        if chunks and window is not None and fp is not None:
            flat = window.ravel()
            rows, cols = window.shape
            for k in range(chunks):
                part = flat[k * RATES_PER_MSG : (k + 1) * RATES_PER_MSG]
                values = [int(v) for v in part] + [INT16_MAX] * (RATES_PER_MSG - len(part))
                self._send(
                    mavlink.MAVLink_outrider_footprint_rates_message(
                        seq,
                        int(fp.rows.start),
                        int(fp.cols.start),
                        rows,
                        cols,
                        k * RATES_PER_MSG,
                        len(part),
                        k,
                        values,
                    )
                )
        for t, conf in zip(threats[:255], look.confidences, strict=False):
            tlat, tlon = g.world_to_latlon(t.x_m, t.y_m)
            self.detection_seq += 1
            self._send(
                mavlink.MAVLink_outrider_threat_detection_message(
                    time_boot_ms,
                    self.detection_seq,
                    int(t.threat_id),
                    round(float(tlat) * 1e7),
                    round(float(tlon) * 1e7),
                    float(t.radius_m),
                    float(t.multiplier),
                    float(conf if noisy else self.p.confidence),
                )
            )
            self.counters["payload_detections"] += 1

    def handle_command(self, msg: Any) -> Any:
        """The COMMAND_ACK for a command addressed to this component."""
        self.counters["payload_commands"] += 1
        return mavlink.MAVLink_command_ack_message(
            msg.command,
            mavlink.MAV_RESULT_UNSUPPORTED,
            0,
            0,
            msg.get_srcSystem(),
            msg.get_srcComponent(),
        )


class PayloadOnly:
    """The simulated sensor attached to an external vehicle over ``channel``.

    sysid : the vehicle to follow (None: the first autopilot heard).
    encoding : ``"tunnel"`` (the reports wrapped in TUNNEL, :mod:`gcs.wire.tunnel`: what
        crosses a flight controller's or router's port) or ``"direct"`` (the OUTRIDER_*
        messages themselves, for a link with nothing in between).
    Call :meth:`service` whenever the channel may have data; it tracks the vehicle's
    GLOBAL_POSITION_INT and HEARTBEAT and makes the sensor observe on the vehicle's clock.
    A position of lat = lon = 0 (ArduPilot's before its EKF has an origin) is no position.
    """

    def __init__(
        self,
        channel: Any,
        *,
        truth: GroundTruth,
        params: SensorParams | None = None,
        sysid: int | None = None,
        encoding: str = "tunnel",
    ) -> None:
        if encoding not in ("tunnel", "direct"):
            raise ValueError(f"payload encoding must be tunnel or direct, got {encoding!r}")
        self.channel = channel
        self.encoding = encoding
        self._wrapper = Wrapper(sysid or 1, COMPID) if encoding == "tunnel" else None
        self.sysid = sysid
        self.truth = truth
        self.counters = channel.counters
        self.sensor = SensorPayload(
            truth=truth, send=self._send, params=params, counters=self.counters,
            stream=sysid or 1,
        )  # fmt: skip
        self.position: tuple[float, float, float] | None = None  # x, y, alt over home
        self.time_boot_ms: int | None = None
        self._armed = False
        self._boot_ms_seen: int | None = None

    def _send(self, msg: Any) -> None:
        if self._wrapper is not None and msg.get_msgId() in WRAPPED_IDS:
            for t in self._wrapper.wrap(msg):
                self.channel.send(t, compid=COMPID)
            self.counters["payload_tunnel_wrapped"] += 1
            return
        self.channel.send(msg, compid=COMPID)

    def service(self, wall_now: float) -> None:
        for m in self.channel.receive(wall_now):
            self._handle(m)
        self.channel.flush(wall_now)

    def _handle(self, m: Any) -> None:
        t = m.get_type()
        src, comp = m.get_srcSystem(), m.get_srcComponent()
        if t == "HEARTBEAT" and comp == 1 and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            if self.sysid is None:
                self.sysid = src
                self.channel.sysid = src
                log.info("payload-only: following system %d", src)
            if src == self.sysid:
                self._armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            return
        if t == "COMMAND_LONG" or t == "COMMAND_INT":
            if (
                self.sysid is not None
                and m.target_system == self.sysid
                and m.target_component == COMPID
            ):
                self.channel.send(self.sensor.handle_command(m), compid=COMPID)
            return
        if t != "GLOBAL_POSITION_INT" or src != self.sysid or comp != 1:
            return
        if self.channel.sysid != src:
            self.channel.sysid = src
        if m.lat == 0 and m.lon == 0:
            return  # no position estimate yet
        x, y = self.truth.grid.latlon_to_world(m.lat * 1e-7, m.lon * 1e-7)
        alt = m.relative_alt / 1000.0
        boot_ms = int(m.time_boot_ms)
        if self._boot_ms_seen is not None and boot_ms + 5000 < self._boot_ms_seen:
            self.sensor.reset(boot_ms / 1000.0)  # the vehicle rebooted
        self._boot_ms_seen = boot_ms
        self.position = (float(x), float(y), alt)
        self.time_boot_ms = boot_ms
        airborne = alt >= self.sensor.p.min_alt_m
        self.sensor.tick(boot_ms / 1000.0, boot_ms, float(x), float(y), alt, airborne)
