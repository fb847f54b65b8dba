"""A small experiment (2 km world, 2 UAVs) the controller, log and replay tests share."""

from __future__ import annotations

from gcs.experiments.spec import Condition, ExperimentSpec
from planners.coordination import Regime

SMALL = ExperimentSpec(
    name="small",
    conditions=(Condition("Soft", uavs=2, regime=Regime.SOFT),),
    trials=2,
    seed=3,
    world_size_m=2000.0,
    start_goal_m=(900.0, 1300.0),
    uav_spread_m=300.0,
)
