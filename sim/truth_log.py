"""What really happened in a simulation: the UGV's true exposure, logged by the simulator.

The GCS never sees the ground truth; to say how well a mission went, the simulator integrates
the true exposure rate along the UGV's true path (PARAMETERS.md, metric E):
``E = sum over ticks of lambda_true(cell of the UGV) * dt`` while the UGV is armed, with the
base part (``lambda_base``) and the threat part (the rest) kept apart, and its distance.

:class:`TruthRecorder` is called once per simulator tick and writes a JSON file (atomically:
temporary file + ``os.replace``) every ``write_period_s`` of wall time and when closed::

    {"version": 1, "world_seed", "truth_seed", "threats": [{id, x_m, y_m, lat, lon, radius_m,
     multiplier}], "ugv": {"sysid", "name"}, "samples": {"t_s": [...], "x_m": [...],
     "y_m": [...], "E": [...], "E_base": [...], "distance_m": [...], "armed": [...]}}

``samples`` are taken every ``sample_period_s`` of simulated time (vehicle boot time of the
UGV: the GCS's mission clock reads the same), so the exposure of any time window of the
mission is ``E(t1) - E(t0)`` (:func:`exposure_between`).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from gcs.clock import WallClock
from planners.errors import ValidationError

__all__ = ["TruthRecorder", "exposure_between", "read_truth_log"]


class TruthRecorder:
    def __init__(
        self,
        path: Path,
        sim: Any,
        *,
        sample_period_s: float = 1.0,
        write_period_s: float = 2.0,
    ) -> None:
        self.path = Path(path)
        self.sim = sim
        world = sim.world
        self.grid = world.grid
        self.true_rate = world.truth.base_rate * world.truth.threat_factor()
        self.base_rate = world.truth.base_rate
        ugvs = [v for v in sim.vehicles if v.kind == "ugv"]
        self.ugv = ugvs[0] if ugvs else None
        self.sample_period_s = sample_period_s
        self.write_period_s = write_period_s
        self._clock = WallClock()
        self._next_write = write_period_s
        self._next_sample = 0.0
        self.E = 0.0
        self.E_base = 0.0
        self.distance_m = 0.0
        self._last_xy: tuple[float, float] | None = None
        self.samples: dict[str, list[Any]] = {
            k: [] for k in ("t_s", "x_m", "y_m", "E", "E_base", "distance_m", "armed")
        }
        self._header = {
            "version": 1,
            "world_seed": int(sim.config.world_seed),
            "truth_seed": int(sim.config.truth_seed),
            "threats": [self._threat(t) for t in world.truth.threats],
            "ugv": None
            if self.ugv is None
            else {"sysid": int(self.ugv.sysid), "name": self.ugv.spec.name},
        }
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.write()

    def _threat(self, t: Any) -> dict[str, float]:
        lat, lon = self.grid.world_to_latlon(t.x_m, t.y_m)
        return {
            "id": int(t.threat_id),
            "x_m": float(t.x_m),
            "y_m": float(t.y_m),
            "lat": float(lat),
            "lon": float(lon),
            "radius_m": float(t.radius_m),
            "multiplier": float(t.multiplier),
        }

    def tick(self, now: float, dt: float) -> None:
        """After the simulator's tick to ``now`` (``dt`` simulated seconds)."""
        v = self.ugv
        if v is None:
            return
        s = v.autopilot.state
        armed = bool(v.autopilot.armed)
        if armed:
            r, c = self.grid.world_to_cell(s.x_m, s.y_m, clip=True)
            self.E += float(self.true_rate[int(r), int(c)]) * dt
            self.E_base += float(self.base_rate[int(r), int(c)]) * dt
        if self._last_xy is not None:
            self.distance_m += math.hypot(s.x_m - self._last_xy[0], s.y_m - self._last_xy[1])
        self._last_xy = (s.x_m, s.y_m)
        t_boot = now - v.boot_s
        if t_boot + 1e-9 >= self._next_sample:
            self._next_sample = t_boot + self.sample_period_s
            for key, val in (
                ("t_s", round(t_boot, 6)),
                ("x_m", round(s.x_m, 3)),
                ("y_m", round(s.y_m, 3)),
                ("E", self.E),
                ("E_base", self.E_base),
                ("distance_m", round(self.distance_m, 3)),
                ("armed", armed),
            ):
                self.samples[key].append(val)
        if self._clock.now() >= self._next_write:
            self._next_write = self._clock.now() + self.write_period_s
            self.write()

    def write(self) -> None:
        doc = dict(self._header, samples=self.samples)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(doc), encoding="utf-8")
        os.replace(tmp, self.path)

    def close(self) -> None:
        self.write()


def read_truth_log(path: Path) -> dict[str, Any]:
    """The truth log written by ``outrider sim --truth-log``."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValidationError(f"{path}: truth log not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValidationError(f"{path}: not a truth log ({exc})") from None
    if not isinstance(doc, dict) or doc.get("version") != 1 or "samples" not in doc:
        raise ValidationError(f"{path}: not a version-1 truth log")
    return doc


def exposure_between(doc: dict[str, Any], t0_s: float, t1_s: float) -> dict[str, float]:
    """True exposure of the UGV between vehicle times ``t0_s`` and ``t1_s`` (interpolated
    between samples): E, E_base, E_threat and the distance driven."""
    s = doc["samples"]
    t = np.asarray(s["t_s"], dtype=float)
    if t.size == 0:
        return {"E": 0.0, "E_base": 0.0, "E_threat": 0.0, "distance_m": 0.0}

    def at(key: str, when: float) -> float:
        return float(np.interp(when, t, np.asarray(s[key], dtype=float)))

    E = at("E", t1_s) - at("E", t0_s)
    Eb = at("E_base", t1_s) - at("E_base", t0_s)
    return {
        "E": E,
        "E_base": Eb,
        "E_threat": E - Eb,
        "distance_m": at("distance_m", t1_s) - at("distance_m", t0_s),
    }
