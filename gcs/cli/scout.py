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
from typing import TYPE_CHECKING, Any

from gcs.cli import options

if TYPE_CHECKING:
    from gcs.experiments.scouting import ScoutConfig

DEFAULT_OUT = Path("runs/scout.png")


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "scout",
        help="N UAVs plan informative paths ahead of the UGV's route",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    options.add_seed(p)
    p.add_argument("--uavs", type=options.positive_int, default=3, help="number of UAVs (1..16)")
    p.add_argument(
        "--regime", default="soft", help="coordination: none | sampling_bias | soft | hard"
    )
    p.add_argument(
        "--reward", default="gated", help="gated | weighted_entropy | additive | multiplicative"
    )
    options.add_duration(p, default=120.0)
    p.add_argument(
        "--samples",
        type=options.positive_int,
        default=150,
        help="tree samples per planning cycle (default 150)",
    )
    p.add_argument("--plan-seed", type=int, default=0, help="seed of the UAV planners (default 0)")
    options.add_out_picture(p, default=DEFAULT_OUT)
    options.add_json(p)
    options.set_run(p, config_from_args, run)


def config_from_args(a: argparse.Namespace) -> tuple[ScoutConfig, Path, bool]:
    """The scouting run, the picture to write and whether to print JSON."""
    from gcs.experiments.scouting import ScoutConfig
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
    return config, a.out, a.json


def run(job: tuple[ScoutConfig, Path, bool]) -> int:
    from gcs.experiments.scouting import plot_scouting, run_scouting

    config, out, as_json = job
    result = run_scouting(config)
    plot_scouting(result, out)
    s = result.stats
    s["picture"] = str(out)
    if as_json:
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
    print(f"picture {out}")
    return 0
