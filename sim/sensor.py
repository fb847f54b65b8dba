"""The UAV sensor model, one for the lockstep fleet (:mod:`sim.local`) and the MAVLink payload
(:mod:`sim.mavlink.payload`): what a nadir look of radius ``R`` at ``(x, y)`` reports.

PARAMETERS.md ("Sensor model"); the mission file's ``[sensor]`` table. Per look:

* **log-rates**: each cell's log-rate (base or true, as the fleet is set) plus independent
  Gaussian noise ``N(0, sigma_obs^2)`` on the log scale, drawn afresh on every look.
* **detections of real zones**: each zone the world's detection rule gives (the footprint
  overlaps it, or covers its centre: :meth:`sim.world.GroundTruth.detect`) is detected with
  probability ``p_d = p_d(d) * s(r)``: ``p_d(d) = p_d_nadir + (p_d_edge - p_d_nadir) min(1,
  d / D)`` falls linearly with the distance ``d`` of the zone's centre from nadir (``D`` the
  farthest a detected centre can be: ``R`` plus the zone's reach for "overlap", ``R`` for
  "centre"), and ``s(r) = min(1, r / size_full_m)`` makes zones smaller than ``size_full_m``
  harder to see (0: no size effect). A detection reports the zone's id, radius and multiplier,
  and its centre displaced by ``N(0, position_sigma_m^2)`` on each axis.
* **false alarms**: ``Poisson(false_alarms_per_km2 * pi R^2 / 1e6)`` per look, centres uniform
  over the footprint disc, radius uniform in ``false_alarm_radius_m``, multiplier log-uniform in
  ``false_alarm_multiplier`` (as the world draws real zones), each with an id of its own that no
  real zone has (:data:`FALSE_ALARM_ID0` up; a clutter return is not seen again as the same
  zone).
* **confidence** on every detection: ``Beta`` with mean ``confidence_true`` for a real zone and
  ``confidence_false`` for a false alarm (``confidence_concentration`` = a + b): a detector's
  score, which overlaps between the two; a mean of 1 is exactly 1.

The defaults are the noise-free sensor of the paper (p_d 1, no false alarm, sigma_obs 0, no
position error, confidence 1): it draws no random number and reports exactly the truth, so
every published result stays bit for bit (:attr:`SensorModel.noise_free`). Otherwise each
UAV's sensor draws from its own generator, seeded by ``(seed, uav)``, in a fixed order per
look (detections, their positions and confidences, false alarms, log-rates): a trial is still
a pure function of its seeds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planners.belief import Threat
from planners.errors import ValidationError
from planners.sensor import SensorModel

__all__ = ["FALSE_ALARM_ID0", "Look", "SensorModel", "SensorNoise"]

# false alarms' ids: 2**31 up, 2**20 per UAV (a real zone's id is its index in the world)
FALSE_ALARM_ID0 = 1 << 31
_PER_UAV = 1 << 20


@dataclass(frozen=True)
class Look:
    """What one look reports: the window's log-rates, and the detections with their
    confidences (real zones first, then false alarms)."""

    log_rates: NDArray[np.float64] | None
    threats: tuple[Threat, ...]
    confidences: tuple[float, ...]
    false_alarms: int = 0  # of ``threats``: the last ones


class SensorNoise:
    """One UAV's sensor: :meth:`look` turns the truth under a footprint into what the sensor
    reports. ``uav`` (1..N, or a system id) picks the UAV's own random stream and false-alarm
    ids; ``stream`` (e.g. the experiment's seed and trial) is mixed into the seed."""

    def __init__(self, model: SensorModel, uav: int, *, stream: Sequence[int] = ()) -> None:
        if uav < 0 or uav >= _PER_UAV:
            raise ValidationError(f"sensor: UAV index {uav} out of range")
        self.model = model
        self.uav = int(uav)
        seed = [model.seed, *(int(k) for k in stream), self.uav]
        self._rng = None if model.noise_free else np.random.default_rng(seed)
        self._false_alarms = 0

    def look(
        self,
        x_m: float,
        y_m: float,
        radius_m: float,
        log_rates: NDArray[np.float64] | None,
        candidates: Sequence[Threat],
        reach_m: Sequence[float],
    ) -> Look:
        """``candidates``: the zones the world's rule detects from ``(x_m, y_m)`` (``reach_m``:
        for each, the farthest its centre can be from nadir and be detected); ``log_rates``:
        the true log-rates of the footprint's window (None: coverage only)."""
        m, rng = self.model, self._rng
        if rng is None:  # noise-free: the truth, nothing drawn
            return Look(log_rates, tuple(candidates), (1.0,) * len(candidates))
        kept: list[Threat] = []
        for t, reach in zip(candidates, reach_m, strict=True):
            d = math.hypot(t.x_m - x_m, t.y_m - y_m)
            p = m.p_d(d, reach, t.radius_m)
            if p >= 1.0 or rng.random() < p:
                kept.append(t)
        out: list[Threat] = []
        conf: list[float] = []
        for t in kept:
            x, y = t.x_m, t.y_m
            if m.position_sigma_m > 0:
                dx, dy = rng.normal(0.0, m.position_sigma_m, 2)
                x, y = x + float(dx), y + float(dy)
            out.append(Threat(t.threat_id, x, y, t.radius_m, t.multiplier))
            conf.append(self._confidence(m.confidence_true))
        n_false = 0
        if m.false_alarms_per_km2 > 0:
            area_km2 = math.pi * radius_m**2 / 1e6
            n_false = int(rng.poisson(m.false_alarms_per_km2 * area_km2))
            r_lo, r_hi = m.false_alarm_radius_m
            k_lo, k_hi = m.false_alarm_multiplier
            for _ in range(n_false):
                rho = radius_m * math.sqrt(float(rng.random()))
                phi = 2.0 * math.pi * float(rng.random())
                r = float(rng.uniform(r_lo, r_hi))
                k = float(math.exp(rng.uniform(math.log(k_lo), math.log(k_hi))))
                tid = FALSE_ALARM_ID0 + self.uav * _PER_UAV + self._false_alarms % _PER_UAV
                self._false_alarms += 1
                out.append(Threat(tid, x_m + rho * math.cos(phi), y_m + rho * math.sin(phi), r, k))
                conf.append(self._confidence(m.confidence_false))
        rates = log_rates
        if log_rates is not None and m.sigma_obs > 0:
            rates = log_rates + rng.normal(0.0, m.sigma_obs, log_rates.shape)
        return Look(rates, tuple(out), tuple(conf), n_false)

    def _confidence(self, mean: float) -> float:
        if mean >= 1.0:
            return 1.0
        assert self._rng is not None
        c = self.model.confidence_concentration
        return float(self._rng.beta(mean * c, (1.0 - mean) * c))
