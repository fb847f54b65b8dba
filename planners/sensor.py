"""The UAV sensor's model: how likely a look detects a threat zone, how many false alarms it
makes, how noisy its log-rates and positions are, and the confidence it reports.

The parameters (the mission file's ``[sensor]`` table, PARAMETERS.md "Sensor model") are
shared by the simulators that play the sensor (:mod:`sim.sensor`) and by any belief that
models it; the defaults are the paper's noise-free sensor. Pure: no I/O, no randomness.

* ``p_d(d, r) = (p_d_nadir + (p_d_edge - p_d_nadir) min(1, d / D)) * s(r)``: the detection
  probability of a zone of radius ``r`` whose centre is ``d`` from nadir (``D`` the farthest a
  detected centre can be), ``s(r) = min(1, r / size_full_m)`` (``size_full_m`` 0: 1);
* ``false_alarms_per_km2``: the Poisson rate of false alarms per km^2 of footprint and look,
  with radius uniform in ``false_alarm_radius_m`` and multiplier log-uniform in
  ``false_alarm_multiplier``;
* ``sigma_obs``: the standard deviation of the Gaussian noise on each observed log-rate;
* ``position_sigma_m``: the standard deviation of a detection's centre on each axis;
* ``confidence_true`` / ``confidence_false``: the mean of the Beta-distributed confidence
  reported with a real detection / a false alarm (``confidence_concentration`` = a + b);
* ``seed``: the sensor simulators' random streams.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from planners.errors import ValidationError

__all__ = ["SensorModel"]


@dataclass(frozen=True)
class SensorModel:
    """The sensor's imperfections (module docstring); the defaults are noise-free."""

    p_d_nadir: float = 1.0
    p_d_edge: float = 1.0
    size_full_m: float = 0.0
    false_alarms_per_km2: float = 0.0
    false_alarm_radius_m: tuple[float, float] = (150.0, 350.0)
    false_alarm_multiplier: tuple[float, float] = (4.0, 12.0)
    sigma_obs: float = 0.0
    position_sigma_m: float = 0.0
    confidence_true: float = 1.0
    confidence_false: float = 0.5
    confidence_concentration: float = 20.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("p_d_nadir", "p_d_edge"):
            v = getattr(self, name)
            if not (_is_num(v) and 0.0 <= v <= 1.0):
                raise ValidationError(f"sensor.{name} must be in [0, 1], got {v!r}")
        for name in ("confidence_true", "confidence_false"):
            v = getattr(self, name)
            if not (_is_num(v) and 0.0 < v <= 1.0):
                raise ValidationError(f"sensor.{name} must be in (0, 1], got {v!r}")
        for name in ("size_full_m", "false_alarms_per_km2", "sigma_obs", "position_sigma_m"):
            v = getattr(self, name)
            if not (_is_num(v) and math.isfinite(v) and v >= 0.0):
                raise ValidationError(f"sensor.{name} must be a finite number >= 0, got {v!r}")
        c = self.confidence_concentration
        if not (_is_num(c) and math.isfinite(c) and c > 0.0):
            raise ValidationError(f"sensor.confidence_concentration must be > 0, got {c!r}")
        _range("false_alarm_radius_m", self.false_alarm_radius_m, lambda lo: lo > 0, "0 < low")
        _range(
            "false_alarm_multiplier", self.false_alarm_multiplier, lambda lo: lo >= 1, "1 <= low"
        )
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValidationError(f"sensor.seed must be an integer >= 0, got {self.seed!r}")

    @property
    def noise_free(self) -> bool:
        """Exactly the truth, and no random number drawn (the paper's sensor)."""
        return (
            self.p_d_nadir == 1.0
            and self.p_d_edge == 1.0
            and self.size_full_m == 0.0
            and self.false_alarms_per_km2 == 0.0
            and self.sigma_obs == 0.0
            and self.position_sigma_m == 0.0
            and self.confidence_true == 1.0
        )

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], where: str = "sensor") -> SensorModel:
        """From a mission file's ``[sensor]`` table (unknown keys are an error)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(table) - known)
        if unknown:
            raise ValidationError(
                f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})"
            )
        kw: dict[str, Any] = {}
        for k, v in table.items():
            if k in ("false_alarm_radius_m", "false_alarm_multiplier"):
                if not isinstance(v, (list, tuple)):
                    raise ValidationError(f"{where}.{k} must be [low, high], got {v!r}")
                v = tuple(v)
            kw[k] = v
        try:
            return cls(**kw)
        except ValidationError as exc:
            raise ValidationError(str(exc).replace("sensor.", f"{where}.", 1)) from None

    def p_d(self, distance_m: float, reach_m: float, radius_m: float) -> float:
        """Probability of detecting a zone of ``radius_m`` whose centre is ``distance_m`` from
        nadir, ``reach_m`` the farthest a detected centre can be."""
        frac = min(1.0, distance_m / reach_m) if reach_m > 0 else 0.0
        p = self.p_d_nadir + (self.p_d_edge - self.p_d_nadir) * frac
        if self.size_full_m > 0:
            p *= min(1.0, radius_m / self.size_full_m)
        return p


def _is_num(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _range(name: str, pair: object, low_ok: Any, rule: str) -> None:
    ok = (
        isinstance(pair, tuple)
        and len(pair) == 2
        and all(_is_num(v) and math.isfinite(v) for v in pair)
        and low_ok(pair[0])
        and pair[0] <= pair[1]
    )
    if not ok:
        raise ValidationError(
            f"sensor.{name} must be [low, high] with {rule} <= high, got {pair!r}"
        )
