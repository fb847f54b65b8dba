"""``outrider scout``: N UAVs plan and fly informative paths ahead of the UGV, on a threat-free
world, in lockstep (the mission controller and the in-process fleet; gcs/experiments/scouting).

Every planning period each UAV replans on its effective reward under the chosen coordination
regime; regions are reassigned every t_TA; the UGV drives its route. It reports how much the
team sensed, how much of it twice and how much of the route, and draws a picture.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "scout",
        help="N UAVs plan informative paths ahead of the UGV's route",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--seed", type=int, default=0, help="procedural world seed")
    p.add_argument("--uavs", type=int, default=3, help="number of UAVs (1..16)")
    p.add_argument(
        "--regime", default="soft", help="coordination: none | sampling_bias | soft | hard"
    )
    p.add_argument(
        "--reward", default="gated", help="gated | weighted_entropy | additive | multiplicative"
    )
    p.add_argument("--duration", type=float, default=120.0, help="mission seconds to simulate")
    p.add_argument("--samples", type=int, default=150, help="tree samples per planning cycle")
    p.add_argument("--plan-seed", type=int, default=0, help="seed of the UAV planners")
    p.add_argument(
        "--out", type=Path, default=Path("runs/scout.png"), help="the picture (PNG) to write"
    )
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=_main)


def _main(a: argparse.Namespace) -> int:
    from gcs.experiments.scouting import ScoutConfig, plot_scouting, run_scouting
    from planners.coordination import Regime
    from planners.reward import RewardKind

    config = ScoutConfig(
        seed=a.seed,
        uavs=a.uavs,
        regime=Regime.from_key(a.regime),
        reward=RewardKind.from_key(a.reward),
        duration_s=a.duration,
        samples=a.samples,
        plan_seed=a.plan_seed,
    )
    result = run_scouting(config)
    out: Path | None = a.out
    if out is not None:
        plot_scouting(result, out)
        result.stats["picture"] = str(out)
    s = result.stats
    if a.json:
        print(json.dumps(s, indent=2))
        return 0
    print(
        f"{s['uavs']} UAVs, {s['regime']} coordination, {s['reward']} reward, "
        f"{s['cycles']} planning cycles in {s['mission_s']:g} s on {s['world']}"
    )
    print(
        f"observed {s['observed_km2']:.2f} km2, redundant {100 * s['redundant_share']:.1f}%,"
        f" route covered {100 * s['route_covered_share']:.0f}%, entropy reduced "
        f"{100 * s['entropy_reduction_share']:.1f}%"
    )
    if out is not None:
        print(f"picture {out}")
    return 0
