"""``outrider ctl RUN_DIR ...``: steer a running mission from the GCS machine's shell.

    outrider ctl runs/demo threat 49.515 11.27 --radius 150 --multiplier 10 --confidence 0.8
    outrider ctl runs/demo no-go bridge --circle 49.52 11.275 120
    outrider ctl runs/demo no-go field --polygon 49.51,11.27 49.515,11.27 49.515,11.28
    outrider ctl runs/demo clear-no-go bridge
    outrider ctl runs/demo goal 49.535 11.30
    outrider ctl runs/demo hold uav1          # and: release uav1
    outrider ctl runs/demo end --reason "weather"

RUN_DIR is the running GCS's ``--out`` folder (``outrider demo`` and ``outrider gcs`` serve a
control socket there: ``control.json``). Positions are WGS84 degrees. Each input is one
controller input of the next step, logged with it, so ``outrider replay --verify`` re-runs
the decisions made after it; the same inputs come from Foxglove (``--foxglove``).

Prints what the controller did with it. Exit status: 0 applied; 1 refused by the controller
(the reason is printed); 2 a bad request or no GCS running there; 3 still queued when the
wait ran out (no controller step came; the input may still be applied).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.cli import options

VERBS = ("threat", "no-go", "clear-no-go", "goal", "hold", "release", "end")


@dataclass(frozen=True)
class CtlConfig:
    run_dir: Path
    request: dict[str, Any]
    json: bool = False


def _latlon(text: str) -> list[float]:
    lat, sep, lon = text.partition(",")
    try:
        if not sep:
            raise ValueError
        return [float(lat), float(lon)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON, got {text!r}") from None


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "ctl",
        help="steer a running mission: threats, no-go areas, goal, hold/release, end",
        description=options.module_doc(__name__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="the running GCS's --out")
    options.add_json(p)
    verbs = p.add_subparsers(dest="verb", metavar="VERB")
    verbs.required = True
    t = verbs.add_parser("threat", help="report a threat zone")
    t.add_argument("lat", type=float)
    t.add_argument("lon", type=float)
    t.add_argument("--radius", type=options.positive_float, required=True, help="[m]")
    t.add_argument(
        "--multiplier", type=float, required=True, help="k >= 1, the factor on the exposure rate"
    )
    t.add_argument("--confidence", type=options.fraction, default=None, help="in (0, 1]")
    n = verbs.add_parser("no-go", help="add a no-go area for the UGV")
    n.add_argument("name")
    shape = n.add_mutually_exclusive_group(required=True)
    shape.add_argument(
        "--circle", nargs=3, type=float, metavar=("LAT", "LON", "RADIUS_M"), help="a disc"
    )
    shape.add_argument(
        "--polygon", nargs="+", type=_latlon, metavar="LAT,LON", help="3 or more vertices"
    )
    c = verbs.add_parser("clear-no-go", help="remove a no-go area")
    c.add_argument("name")
    g = verbs.add_parser("goal", help="move the UGV's goal")
    g.add_argument("lat", type=float)
    g.add_argument("lon", type=float)
    for verb in ("hold", "release"):
        h = verbs.add_parser(verb, help=f"{verb} a UAV (its name or number)")
        h.add_argument("uav")
    verbs.add_parser(
        "status",
        help="the mission now: time, the UGV's distance to its goal, coverage, each vehicle",
    )
    e = verbs.add_parser("end", help="end the mission (UAVs return to launch, the UGV holds)")
    e.add_argument("--reason", default=None)
    options.set_run(p, config_from_args, run)


def config_from_args(a: argparse.Namespace) -> CtlConfig:
    req: dict[str, Any]
    if a.verb == "threat":
        req = {"kind": "report_threat", "lat": a.lat, "lon": a.lon, "radius_m": a.radius,
               "multiplier": a.multiplier}  # fmt: skip
        if a.confidence is not None:
            req["confidence"] = a.confidence
    elif a.verb == "no-go":
        req = {"kind": "add_no_go", "name": a.name}
        if a.circle is not None:
            req.update(lat=a.circle[0], lon=a.circle[1], radius_m=a.circle[2])
        else:
            req["polygon"] = a.polygon
    elif a.verb == "clear-no-go":
        req = {"kind": "remove_no_go", "name": a.name}
    elif a.verb == "goal":
        req = {"kind": "set_goal", "lat": a.lat, "lon": a.lon}
    elif a.verb in ("hold", "release"):
        req = {"kind": f"{a.verb}_uav", "uav": a.uav}
    elif a.verb == "status":
        req = {"kind": "status"}
    else:
        req = {"kind": "end_mission"}
        if a.reason:
            req["reason"] = a.reason
    return CtlConfig(run_dir=a.run_dir, request=req, json=a.json)


def run(cfg: CtlConfig) -> int:
    from gcs.net.control import ControlUnavailable, request

    try:
        reply = request(cfg.run_dir, cfg.request)
    except ControlUnavailable as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if cfg.json:
        print(json.dumps(reply))
    if "error" in reply:
        if not cfg.json:
            print(f"error: {reply['error']}", file=sys.stderr)
        return 2
    if cfg.request.get("kind") == "status":
        if not cfg.json:
            print(_status_text(reply.get("gcs_status")))
        return 0 if reply.get("gcs_status") is not None else 3
    status = reply.get("status")
    if not cfg.json:
        where = f" at t={reply['now_s']:.1f} s" if reply.get("now_s") is not None else ""
        detail = reply.get("detail") or "waiting for the next controller step"
        print(f"{reply.get('kind')} #{reply.get('input_id')} {status}{where}: {detail}")
    return {"applied": 0, "refused": 1}.get(str(status), 3)


def _status_text(st: dict[str, Any] | None) -> str:
    if st is None:
        return "no status yet (the mission has not taken its first step)"
    goal = st.get("goal_distance_m")
    lines = [
        f"t={st['now_s']:.1f} s  steps {st.get('steps')}  replans {st.get('replans')}  "
        f"threats {st.get('threats')}  coverage {100 * st.get('coverage', 0.0):.1f}%"
        + ("" if goal is None else f"  UGV {goal:.0f} m from its goal")
    ]
    for name, v in st.get("vehicles", {}).items():
        lines.append(
            f"  {name:<8} {v.get('mode', '?'):<10} {'armed' if v.get('armed') else 'disarmed':<8} "
            f"link {'up' if v.get('link_up') else 'LOST'}"
            + (f"  {v['rx_refused']} frames refused" if v.get("rx_refused") else "")
        )
    return "\n".join(lines)
