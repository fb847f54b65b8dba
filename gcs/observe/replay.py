"""``outrider replay LOG.mcap``: summarise a mission log, re-draw it, re-run its controller.

* always: a summary -- mission duration, steps, UGV distance driven (from its telemetry),
  replans, detections (each threat id with the time it was first reported), route versions and
  UAV plans sent, coverage and an exposure estimate where a belief snapshot has those layers,
  whether the log is truncated, and the GCS's own summary record when there is one;
* ``--verify``: rebuilds the controller from the log's mission (the same
  ``gcs.mission.build_controller`` the live GCS uses), feeds it every logged input in order and
  compares what it decides with the logged output; reports ``verified: N steps, all decisions
  identical`` or the first step that differs (index, mission time, where) and exits 1;
* ``--rrd FILE`` / ``--view``: re-draws the mission in Rerun (:class:`gcs.observe.view.MissionView`)
  with a time cursor: vehicles, trails, threats, the UGV route, UAV plans, belief layers.

``--json`` prints one JSON object (the summary, and ``verify`` when asked) instead of text.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.observe.log import MissionLogData, outrider_version
from gcs.records import (
    READABLE_RECORD_VERSIONS,
    decode_input,
    encode_output,
    first_difference,
)
from planners.errors import ValidationError

__all__ = ["Builder", "Mismatch", "VerifyResult", "draw", "rerun", "summarize", "verify"]

Builder = Callable[[str, str], tuple[Any, Any]]
"""``build(mission_text, mission_source) -> (MissionController, MissionWorld)``."""


# ---- summary ------------------------------------------------------------------------------------


def _ugv_track(
    steps: Sequence[tuple[Mapping[str, Any], Mapping[str, Any]]],
) -> list[tuple[float, float, float]]:
    out = []
    for inp, _ in steps:
        for t in inp.get("telemetry", ()):
            if t.get("vehicle") == 0 and t.get("active", True):
                out.append((float(inp["now_s"]), float(t["x_m"]), float(t["y_m"])))
                break
    return out


def summarize(data: MissionLogData) -> dict[str, Any]:
    """The replay summary of a log (see the module docstring) as a JSON-able dict."""
    steps = data.steps
    times = [float(i["now_s"]) for i, _ in steps]
    track = _ugv_track(steps)
    distance = sum(math.hypot(b[1] - a[1], b[2] - a[2]) for a, b in itertools.pairwise(track))
    detections: dict[int, float] = {}
    for inp, _ in steps:
        for obs in inp.get("observations", ()):
            for th in obs.get("threats", ()):
                detections.setdefault(int(th["threat_id"]), float(inp["now_s"]))
    routes = [o["ugv"] for _, o in steps if o.get("ugv") is not None]
    plans: dict[str, int] = {}
    for _, o in steps:
        for c in o.get("uavs", ()):
            key = str(c["uav"])
            plans[key] = plans.get(key, 0) + 1
    names = [n for n, _ in data.vehicles]
    plans_named = {
        (names[int(k)] if int(k) < len(names) else f"uav{k}"): v for k, v in sorted(plans.items())
    }
    out: dict[str, Any] = {
        "log": str(data.path),
        "mission_source": data.mission_source,
        "outrider_version": data.outrider_version,
        "vehicles": [n for n, _ in data.vehicles],
        "steps": len(steps),
        "start_s": times[0] if times else None,
        "end_s": times[-1] if times else None,
        "duration_s": (times[-1] - times[0]) if times else 0.0,
        "ugv_distance_m": distance,
        "replans": sum(1 for _, o in steps if o.get("replanned")),
        "detections": [
            {"threat_id": k, "first_s": v}
            for k, v in sorted(detections.items(), key=lambda kv: kv[1])
        ],
        "route_versions": len(routes),
        "last_route_version": routes[-1]["version"] if routes else None,
        "uav_plans": sum(plans.values()),
        "uav_plans_by_vehicle": plans_named,
        "snapshots": len(data.snapshots),
        "events": _event_counts(data.events),
        "truncated": data.truncated,
        "problem": data.problem,
        "damaged": list(data.damaged),
        "segments": [
            {
                "file": str(g.path),
                "steps": g.steps,
                "truncated": g.truncated,
                "problem": g.problem,
                "begun": g.begun,
            }
            for g in data.segments
        ],
        "gcs_summary": data.summary,
    }
    if data.snapshots:
        last = data.snapshots[-1][1]
        if "coverage" in last:
            out["coverage_mean"] = float(np.mean(last["coverage"]))
    est = _exposure_estimate(data, track)
    if est is not None:
        out["exposure_estimate"] = est
    return out


def _event_counts(events: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for e in events:
        k = str(e.get("kind"))
        counts[k] = counts.get(k, 0) + 1
    return counts


def _exposure_estimate(
    data: MissionLogData, track: Sequence[tuple[float, float, float]]
) -> float | None:
    """The UGV's exposure as the GCS believed it: the ``exposure`` layer (a rate per second) of
    the latest snapshot at or before each step, integrated along the UGV's telemetry track."""
    snaps = [(t, layers["exposure"]) for t, layers in data.snapshots if "exposure" in layers]
    if not snaps or data.grid is None or len(track) < 2:
        return None
    g = data.grid
    total, k = 0.0, -1
    for (t0, x, y), (t1, _, _) in itertools.pairwise(track):
        while k + 1 < len(snaps) and snaps[k + 1][0] <= t0 + 1e-9:
            k += 1
        if k < 0:
            continue
        r, c = g.world_to_cell(x, y, clip=True)
        total += float(snaps[k][1][int(r), int(c)]) * (t1 - t0)
    return total


def _state(s: Mapping[str, Any]) -> str:
    """Complete, TRUNCATED (the writer did not finish it) and/or DAMAGED (corrupt chunks
    skipped: their messages are missing, the rest was read)."""
    parts = []
    if s.get("damaged"):
        n = len(s["damaged"])
        parts.append(
            f"DAMAGED: {n} corrupt chunk{'s' if n > 1 else ''} skipped, the rest was read ("
            + "; ".join(s["damaged"])
            + ")"
        )
    if s["truncated"]:
        parts.append("TRUNCATED: " + str(s["problem"]))
    return "; ".join(parts) or "complete"


def format_summary(s: Mapping[str, Any]) -> str:
    lines = [
        f"log: {s['log']} ({_state(s)})",
        f"mission: {s['mission_source']} (outrider {s['outrider_version']}), "
        f"vehicles {', '.join(s['vehicles'])}",
        f"duration: {s['duration_s']:.1f} s in {s['steps']} steps",
        *(
            [
                f"segments: {len(s['segments'])}"
                + (
                    " (the GCS was resumed)"
                    if all(g.get("begun") == "resumed" for g in s["segments"][1:])
                    else ""
                )
                + ": "
                + "; ".join(
                    f"{Path(g['file']).name} {g['steps']} steps"
                    + (" (after a storage fault)" if g.get("begun") == "storage fault" else "")
                    + (" (cut: " + str(g["problem"]) + ")" if g["truncated"] else "")
                    for g in s["segments"]
                )
            ]
            if len(s.get("segments", ())) > 1
            else []
        ),
        f"UGV distance driven: {s['ugv_distance_m']:.0f} m",
        f"replans: {s['replans']}",
        f"route versions sent: {s['route_versions']}, UAV plans sent: {s['uav_plans']}"
        + (
            " (" + ", ".join(f"{k} {v}" for k, v in s["uav_plans_by_vehicle"].items()) + ")"
            if s["uav_plans_by_vehicle"]
            else ""
        ),
        f"detections: {len(s['detections'])}"
        + (
            " ("
            + ", ".join(f"#{d['threat_id']} at {d['first_s']:.1f} s" for d in s["detections"])
            + ")"
            if s["detections"]
            else ""
        ),
    ]
    if "coverage_mean" in s:
        lines.append(f"coverage (mean, last snapshot): {s['coverage_mean']:.3f}")
    if "exposure_estimate" in s:
        lines.append(
            f"exposure (belief estimate along the UGV track): {s['exposure_estimate']:.4g}"
        )
    if s["events"]:
        lines.append("events: " + ", ".join(f"{k} {v}" for k, v in s["events"].items()))
    if s["gcs_summary"] is not None:
        lines.append("GCS summary: " + json.dumps(s["gcs_summary"], sort_keys=True))
    return "\n".join(lines)


# ---- verify -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Mismatch:
    index: int
    now_s: float
    where: str


@dataclass(frozen=True)
class VerifyResult:
    steps: int  # steps re-run (up to and including a mismatch)
    total: int  # steps in the log
    mismatch: Mismatch | None
    logged_version: str
    current_version: str

    @property
    def ok(self) -> bool:
        return self.mismatch is None

    def message(self) -> str:
        note = ""
        if self.logged_version != self.current_version:
            note = (
                f" (log written by outrider {self.logged_version}, "
                f"re-run by {self.current_version})"
            )
        if self.mismatch is None:
            return f"verified: {self.total} steps, all decisions identical{note}"
        m = self.mismatch
        return f"step {m.index} (t={m.now_s:.3f} s) decides differently: {m.where}{note}"

    def as_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "steps": self.steps,
            "total": self.total,
            "mismatch": None if self.mismatch is None else vars(self.mismatch),
            "logged_version": self.logged_version,
            "current_version": self.current_version,
            "message": self.message(),
        }


def verify(data: MissionLogData, build: Builder) -> VerifyResult:
    """Re-run the controller built by ``build(mission_text, mission_source)`` on every logged
    input, in order, and compare each decision with the logged one
    (:func:`gcs.records.first_difference`); stops at the first difference."""
    return rerun(data, build)[2]


def rerun(data: MissionLogData, build: Builder) -> tuple[Any, Any, VerifyResult]:
    """:func:`verify`, returning the re-run controller and the mission's world too: after a
    verified re-run the controller is in the state the logged one was in after its last logged
    step (what a resumed GCS continues from)."""
    if data.record_version not in READABLE_RECORD_VERSIONS:
        known = ", ".join(str(v) for v in READABLE_RECORD_VERSIONS)
        raise ValidationError(
            f"{data.path}: records of version {data.record_version}; this Outrider reads "
            f"versions {known}"
        )
    controller, world = build(data.mission_text, data.mission_source)
    logged_version, current = data.outrider_version, outrider_version()

    def result(steps: int, mismatch: Mismatch | None) -> tuple[Any, Any, VerifyResult]:
        return (
            controller,
            world,
            VerifyResult(steps, len(data.steps), mismatch, logged_version, current),
        )

    for k, (inp, out) in enumerate(data.steps):
        try:
            now_s, telemetry, observations, operator = decode_input(inp)
        except ValidationError as exc:
            return result(k + 1, Mismatch(k, float(inp.get("now_s", math.nan)), str(exc)))
        try:
            step = controller.step(now_s, telemetry, observations, operator)
            where = first_difference(out, encode_output(now_s, step))
        except Exception as exc:  # the re-run failing where the logged run decided is a difference
            where = f"the re-run raised {type(exc).__name__}: {exc}"
        if where is not None:
            return result(k + 1, Mismatch(k, now_s, where))
    return result(len(data.steps), None)


# ---- Rerun --------------------------------------------------------------------------------------


def draw(data: MissionLogData, build: Builder, *, rrd: Path | None, spawn: bool) -> None:
    """Re-draw the mission in Rerun (:class:`gcs.observe.view.MissionView`): every step at its
    mission time, belief snapshots as layers (those the view draws), running totals as
    scalars. ``rrd`` writes that file, ``spawn`` streams to a local viewer."""
    from gcs.observe import view as view_module  # heavy: rerun

    known = set(getattr(view_module, "LAYER_NAMES", ()))

    def drawable(layers: Mapping[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in layers.items() if not known or k in known}

    controller, _world = build(data.mission_text, data.mission_source)
    grid = controller.grid
    cfg = controller.config
    sx, sy = grid.cell_to_world(*cfg.start_cell)
    gx, gy = grid.cell_to_world(*cfg.goal_cell)
    view = view_module.MissionView(
        grid,
        controller.terrain,
        [n for n, _ in data.vehicles],
        spawn=spawn,
        rrd=rrd,
        start_xy=(float(sx), float(sy)),
        goal_xy=(float(gx), float(gy)),
    )
    try:
        snaps = data.snapshots
        k = 0
        replans = 0
        threats: set[int] = set()
        distance = 0.0
        last_xy: tuple[float, float] | None = None
        for inp, out in data.steps:
            now = float(inp["now_s"])
            while k < len(snaps) and snaps[k][0] <= now + 1e-9:
                view.layers(snaps[k][0], drawable(snaps[k][1]))
                k += 1
            view.step(inp, out)
            replans += bool(out.get("replanned"))
            threats.update(int(t) for t in out.get("new_threats", ()))
            for t in inp.get("telemetry", ()):
                if t.get("vehicle") == 0:
                    xy = (float(t["x_m"]), float(t["y_m"]))
                    if last_xy is not None:
                        distance += math.hypot(xy[0] - last_xy[0], xy[1] - last_xy[1])
                    last_xy = xy
            view.scalars(now, {"replans": replans, "detections": len(threats),
                               "ugv_distance_m": distance})  # fmt: skip
        for t, layers in snaps[k:]:
            view.layers(t, drawable(layers))
    finally:
        view.close()
