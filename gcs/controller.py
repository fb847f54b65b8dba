"""MissionController: the pure heart of the GCS (ARCHITECTURE.md, "The one seam that matters").

``controller.step(now_s, telemetry, observations) -> commands`` holds the shared exposure
belief and the planners, knows nothing about sockets, wall clocks or the simulator's truth,
and is deterministic for its seeds. Two fleets drive it: the in-process lockstep
:class:`sim.local.LocalFleet` and, over MAVLink, the GCS's fleet.

One step (ARCHITECTURE.md, "Data flow of one tick"):

1. footprints observed by the UAVs update the belief (coverage, sigma, mu); detected threat
   zones are added (k_tau);
2. a newly detected threat replans the UGV from the end of its committed prefix; the new route
   is sent as waypoints and reshapes the reward's corridor and the region graph;
3. every ``t_TA`` (or when the route or the team changed) regions are reassigned;
4. each active UAV whose planning period has come replans on its effective reward
   ``R_i = m_i R`` (its tree recycled) and gets new waypoints.

Operator inputs (``step(..., operator=[...])``, issue 18): a person at the GCS reports a
threat zone, adds or removes a no-go area for the UGV, moves the UGV's goal, holds or releases a
UAV, or ends the mission. They are inputs like telemetry (logged with the step, so ``replay
--verify`` reproduces every decision made after them) and each gets an
:class:`OperatorOutcome` in the step's result: applied, or refused with the reason.

* :class:`ReportThreat` -- a zone the belief takes as detected, id ``-1, -2, ...`` (payload
  detections keep their own ids); ``confidence`` c in (0, 1] scales its effect on the rate,
  ``k_eff = 1 + c (k - 1)``. The UGV replans as for a detection.
* :class:`AddNoGo` / :class:`RemoveNoGo` -- a named circle or polygon the UGV must not enter
  (on top of impassable terrain). Refused when it covers the goal, the UGV, or the end of the
  UGV's committed prefix (the UGV is already committed to drive there), or when no route
  around it exists. The UGV replans; a route that does not cross it is kept (nothing sent).
* :class:`SetGoal` -- a new goal for the UGV; refused when it is outside the grid, impassable,
  in a no-go area or unreachable. The UGV replans to it from its committed prefix.
* :class:`HoldUav` / :class:`ReleaseUav` -- a held UAV gets one command, its position when the
  hold was applied (the live GCS sends it as NAV_LOITER_UNLIM, so it flies there and stays:
  at the end of a plain waypoint mission ArduPilot Plane would return to launch), is not
  replanned and owns no region (its regions go to the others);
  released, it is replanned at once from scratch.
* :class:`EndMission` -- the result says ``ended``; the live GCS then ends the mission as at
  the goal (UAVs return to launch, the UGV holds).

The static and oracle baselines never replan: they refuse the inputs that move the route.

Methods (the exposure experiment's conditions, Table II): ``exposure`` is the paper's method;
``semantic`` plans the UGV on terrain traversability only, with a fixed high cost inside
detected threat zones and no exposure model (UAVs still scout, with the reward's exposure term
off); ``static`` never replans and has no UAVs; ``oracle`` plans once on a known exposure field
(given by the experiment driver) and has no UAVs.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from planners.bayes import BELIEF_MODELS, BayesianBelief, BayesParams
from planners.belief import BeliefParams, ExposureBelief, Footprint, Threat
from planners.coordination import (
    CoordinationParams,
    Coordinator,
    Regime,
    RegionGraph,
    build_regions,
    sampling_factors,
)
from planners.errors import ValidationError
from planners.ipp import CycleStats, IppParams, IppPlan, IppPlanner, IppWorkspace, RegionScale
from planners.reward import RewardMap, RewardParams, StagedCorridor, corridor_relevance
from planners.sensor import SensorModel
from planners.terrain import TerrainMap, TerrainTable
from planners.ugv import (
    NoPath,
    Route,
    UgvParams,
    UgvPlanner,
    blocked_cost,
    route_waypoint_indices,
)

__all__ = [
    "OPERATOR_INPUTS",
    "AddNoGo",
    "ControllerConfig",
    "EndMission",
    "HoldUav",
    "Method",
    "MissionController",
    "Observation",
    "OperatorInput",
    "OperatorOutcome",
    "ReleaseUav",
    "RemoveNoGo",
    "ReportThreat",
    "SetGoal",
    "StepResult",
    "Telemetry",
    "UavPathCommand",
    "UgvRouteCommand",
]

FloatArray = NDArray[np.float64]


class Method(enum.Enum):
    EXPOSURE = "exposure"
    SEMANTIC = "semantic"
    STATIC = "static"
    ORACLE = "oracle"

    @classmethod
    def from_key(cls, key: str) -> Method:
        try:
            return cls(key.strip().lower().replace("-", "_"))
        except ValueError:
            names = ", ".join(m.value for m in cls)
            raise ValidationError(f"unknown method {key!r} (known: {names})") from None


@dataclass(frozen=True)
class ControllerConfig:
    """What the controller needs to know about the mission.

    start_cell, goal_cell : UGV start and goal ``[row, col]``.
    n_uavs : team size N (forced to 0 for the static and oracle methods).
    planning_period_s : how often each UAV replans (PARAMETERS.md: 5 s).
    uav_alt_m : commanded UAV altitude above home [m].
    semantic_threat_cost : for ``semantic``, the risk value (per beta) inside detected threat
        zones, as a multiple of the road's prior lambda_risk.
    replan_belief_change : for ``exposure``, also replan when the belief exposure of the route
        still ahead (sum of lambda_risk dt over its cells) has changed by more than this fraction
        since the route was planned (PARAMETERS.md, "ours, optional": 10%); 0 disables it. A
        replan that finds the same route sends nothing and only takes the new reference.
    seed : seeds the UAV planners' generators (one child seed per UAV).
    max_plans_per_step : at most this many UAVs plan in one step (0: every UAV that is due, the
        paper's lockstep). The rest wait for the next step, the longest-waiting first, so a big
        team's plans spread over the steps instead of all landing in one (a live GCS's step
        latency); a UAV keeps flying its previous plan while it waits. A UAV held back a whole
        planning period or more counts as missed cycles (one per whole period;
        :attr:`MissionController.missed_cycles`); a UAV's wait for its first plan (the team
        starting, 3 by 3) is not a cycle it missed (it has no plan to keep flying yet) and is
        counted apart (:attr:`MissionController.first_plan_wait_max_s`).
    route_in_background : compute a UGV route change (the A* replan, the corridor layer, the
        region graph, the waypoints) beside the step instead of in it: from the belief and the
        UGV position of the step that asked for it, on a thread, and applied at the start of
        the next step, one step later whatever the timing (so a log still replays exactly).
        The step a threat is detected in stays short on a big world (the route change is
        ~0.1-0.2 s on 3.2 M cells, the time between steps 0.5 s); the UGV drives on along its
        committed prefix meanwhile. False (default): applied in the step that asked, as in
        the paper's lockstep (every published result).
    plans_in_background : the same for the UAV plans: the UAVs due in a step are chosen, the
        reward brought up to date and the regions assigned in the step, and their trees grown
        on a thread; the plans are sent at the start of the next step (a UAV flies its last
        plan 0.5 s longer, well inside the ``commit_m`` its new tree is rooted ahead). A plan
        for a UAV held in the meantime is not sent. False (default): sent in the step.
    """

    start_cell: tuple[int, int]
    goal_cell: tuple[int, int]
    n_uavs: int = 3
    method: Method = Method.EXPOSURE
    belief: BeliefParams = field(default_factory=BeliefParams)
    ugv: UgvParams = field(default_factory=UgvParams)
    reward: RewardParams = field(default_factory=RewardParams)
    ipp: IppParams = field(default_factory=IppParams)
    coordination: CoordinationParams = field(default_factory=CoordinationParams)
    terrain_table: TerrainTable = field(default_factory=TerrainTable)
    planning_period_s: float = 5.0
    uav_alt_m: float = 120.0
    semantic_threat_cost: float = 20.0
    replan_belief_change: float = 0.10
    seed: int = 0
    max_plans_per_step: int = 0
    route_in_background: bool = False
    plans_in_background: bool = False
    belief_model: str = "paper"
    sensor: SensorModel = field(default_factory=SensorModel)
    bayes: BayesParams = field(default_factory=BayesParams)

    def __post_init__(self) -> None:
        if self.belief_model not in BELIEF_MODELS:
            raise ValidationError(
                f"belief_model must be one of {', '.join(BELIEF_MODELS)}, got {self.belief_model!r}"
            )
        for name in ("route_in_background", "plans_in_background"):
            if not isinstance(getattr(self, name), bool):
                raise ValidationError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if (
            isinstance(self.max_plans_per_step, bool)
            or not isinstance(self.max_plans_per_step, int)
            or self.max_plans_per_step < 0
        ):
            raise ValidationError(
                f"max_plans_per_step must be an integer >= 0 (0: no limit), got "
                f"{self.max_plans_per_step!r}"
            )
        if not (math.isfinite(self.replan_belief_change) and self.replan_belief_change >= 0):
            raise ValidationError(
                f"replan_belief_change must be >= 0 (0 disables), got {self.replan_belief_change}"
            )
        if self.n_uavs < 0:
            raise ValidationError(f"n_uavs must be >= 0, got {self.n_uavs}")
        if not (math.isfinite(self.planning_period_s) and self.planning_period_s > 0):
            raise ValidationError("planning_period_s must be > 0")


@dataclass(frozen=True)
class Telemetry:
    """One vehicle's state as the GCS sees it. ``vehicle`` 0 is the UGV, 1..N the UAVs.

    odometer_m : distance travelled since the start (used to know how far a UAV has flown
        along its last plan). ``active`` False marks a lost vehicle.
    waypoint_index : for the UGV, the index (in its last route command) of the waypoint it is
        driving to (MAVLink's MISSION_CURRENT); None if unknown (then it is inferred).
    """

    vehicle: int
    x_m: float
    y_m: float
    yaw_rad: float
    alt_m: float = 0.0
    odometer_m: float = 0.0
    active: bool = True
    waypoint_index: int | None = None


@dataclass(frozen=True, eq=False)
class Observation:
    """What a UAV's sensor reported: a footprint, with the observed base log-rates over its
    window (or None: coverage only), and the threat zones it detected with the sensor's
    confidence in each (:mod:`sim.sensor`). ``radius_m`` 0 carries detections only (no cell is
    observed); ``complete`` False: some of the look's detections never arrived (so the
    measurement-likelihood belief counts no miss from it)."""

    uav: int
    x_m: float
    y_m: float
    radius_m: float
    mu_obs: FloatArray | None = None
    threats: tuple[Threat, ...] = ()
    confidences: tuple[float, ...] = ()  # the sensor's, one per threat; () = all 1
    complete: bool = True  # False: some of the look's detections were lost on the way

    def __post_init__(self) -> None:
        if self.confidences:
            if len(self.confidences) != len(self.threats):
                raise ValidationError(
                    f"observation of UAV {self.uav}: {len(self.confidences)} confidences for "
                    f"{len(self.threats)} threats"
                )
            for c in self.confidences:
                if not (isinstance(c, (int, float)) and 0.0 <= c <= 1.0):
                    raise ValidationError(
                        f"observation of UAV {self.uav}: a confidence must be in [0, 1], got {c!r}"
                    )
            if all(c == 1.0 for c in self.confidences):  # the noise-free sensor's: kept as ()
                object.__setattr__(self, "confidences", ())


# ---- operator inputs -------------------------------------------------------------------------


def _finite(what: str, **values: float) -> None:
    for name, v in values.items():
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise ValidationError(f"{what}: {name} must be a finite number, got {v!r}")


@dataclass(frozen=True)
class ReportThreat:
    """A threat zone the operator reports (world metres); see the module docstring."""

    input_id: int
    x_m: float
    y_m: float
    radius_m: float
    multiplier: float
    confidence: float = 1.0
    kind: ClassVar[str] = "report_threat"

    def __post_init__(self) -> None:
        _finite(
            "report_threat", x_m=self.x_m, y_m=self.y_m, radius_m=self.radius_m,
            multiplier=self.multiplier, confidence=self.confidence,
        )  # fmt: skip
        if self.radius_m <= 0:
            raise ValidationError(f"report_threat: radius_m must be > 0, got {self.radius_m}")
        if self.multiplier < 1:
            raise ValidationError(
                f"report_threat: multiplier must be >= 1 (a factor on the rate), "
                f"got {self.multiplier}"
            )
        if not 0 < self.confidence <= 1:
            raise ValidationError(
                f"report_threat: confidence must be in (0, 1], got {self.confidence}"
            )


@dataclass(frozen=True)
class AddNoGo:
    """A named area the UGV must not enter: a circle (``radius_m`` > 0 around ``x_m, y_m``)
    or a polygon (``polygon_xy``, at least 3 world vertices)."""

    input_id: int
    name: str
    x_m: float = 0.0
    y_m: float = 0.0
    radius_m: float = 0.0
    polygon_xy: tuple[tuple[float, float], ...] = ()
    kind: ClassVar[str] = "add_no_go"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip() or len(self.name) > 64:
            raise ValidationError(f"add_no_go: name must be 1-64 characters, got {self.name!r}")
        if self.polygon_xy:
            if self.radius_m:
                raise ValidationError("add_no_go: give a circle or a polygon, not both")
            if len(self.polygon_xy) < 3:
                raise ValidationError(
                    f"add_no_go: a polygon needs at least 3 vertices, got {len(self.polygon_xy)}"
                )
            for k, v in enumerate(self.polygon_xy):
                if len(v) != 2:
                    raise ValidationError(f"add_no_go: vertex {k} is not a point: {v!r}")
                _finite(f"add_no_go vertex {k}", x=v[0], y=v[1])
        else:
            _finite("add_no_go", x_m=self.x_m, y_m=self.y_m, radius_m=self.radius_m)
            if self.radius_m <= 0:
                raise ValidationError("add_no_go: a circle needs radius_m > 0 (or give polygon_xy)")


@dataclass(frozen=True)
class RemoveNoGo:
    input_id: int
    name: str
    kind: ClassVar[str] = "remove_no_go"


@dataclass(frozen=True)
class SetGoal:
    input_id: int
    x_m: float
    y_m: float
    kind: ClassVar[str] = "set_goal"

    def __post_init__(self) -> None:
        _finite("set_goal", x_m=self.x_m, y_m=self.y_m)


@dataclass(frozen=True)
class HoldUav:
    input_id: int
    uav: int  # 1..N
    kind: ClassVar[str] = "hold_uav"


@dataclass(frozen=True)
class ReleaseUav:
    input_id: int
    uav: int  # 1..N
    kind: ClassVar[str] = "release_uav"


@dataclass(frozen=True)
class EndMission:
    input_id: int
    reason: str = "ended by the operator"
    kind: ClassVar[str] = "end_mission"


OperatorInput = ReportThreat | AddNoGo | RemoveNoGo | SetGoal | HoldUav | ReleaseUav | EndMission
OPERATOR_INPUTS: dict[str, type[OperatorInput]] = {
    c.kind: c for c in (ReportThreat, AddNoGo, RemoveNoGo, SetGoal, HoldUav, ReleaseUav, EndMission)
}


@dataclass(frozen=True)
class OperatorOutcome:
    """What became of one operator input: ``applied``, and ``detail`` (what it did, or why
    it was refused)."""

    input_id: int
    kind: str
    applied: bool
    detail: str


@dataclass(frozen=True)
class UgvRouteCommand:
    """Drive this route: waypoints (world x, y) from the UGV's position to the goal.

    continues_from : for a replanned route, the index in the previous route command of this
        route's first waypoint (the one the UGV was driving to); None for the first route.
    """

    version: int
    waypoints_xy: tuple[tuple[float, float], ...]
    cells: NDArray[np.intp] = field(compare=False, repr=False)
    continues_from: int | None = None


@dataclass(frozen=True)
class UavPathCommand:
    """Fly these waypoints (world x, y, altitude above home)."""

    uav: int
    version: int
    waypoints_xyz: tuple[tuple[float, float, float], ...]
    stats: CycleStats | None = field(default=None, compare=False)


@dataclass(frozen=True)
class StepResult:
    ugv: UgvRouteCommand | None
    uavs: tuple[UavPathCommand, ...]
    replanned: bool
    new_threats: tuple[int, ...]
    operator: tuple[OperatorOutcome, ...] = ()
    ended: bool = False  # an operator ended the mission (this step or before)


@dataclass(frozen=True, eq=False)
class _RouteChange:
    """A computed UGV route change (:meth:`MissionController._route_change`); ``route`` None:
    the route stays (only its reference ``dt``, ``lam_ref`` is new)."""

    route: Route | None
    dt: FloatArray
    lam_ref: FloatArray
    corridor: FloatArray | None
    regions: RegionGraph | None
    waypoints: list[int]
    leg: int
    belief: bool
    staged: StagedCorridor | None = None  # the reward it makes, computed beside the step


class _Background:
    """A route change on a thread: ``fn(*args)``, then, once the step that started it is over
    (:attr:`step_over`; the reward's belief layers no longer change until the next step), the
    reward of its corridor staged into spare buffers (``rewards``). :meth:`result` waits for
    it (and raises what it raised)."""

    def __init__(
        self,
        fn: Callable[..., _RouteChange | None],
        args: tuple[object, ...],
        rewards: RewardMap,
    ) -> None:
        self._out: list[_RouteChange | None] = []
        self._err: list[BaseException] = []
        self.step_over = threading.Event()
        self._thread = threading.Thread(
            target=self._run, args=(fn, args, rewards), name="route-change", daemon=True
        )
        self._thread.start()

    def _run(
        self, fn: Callable[..., _RouteChange | None], args: tuple[object, ...], rewards: RewardMap
    ) -> None:
        try:
            change = fn(*args)
            if change is not None and change.corridor is not None:
                self.step_over.wait()
                change = dataclasses.replace(change, staged=rewards.stage_corridor(change.corridor))
            self._out.append(change)
        except BaseException as exc:  # handed to the step that applies it
            self._err.append(exc)

    def result(self) -> _RouteChange | None:
        self._thread.join()
        if self._err:
            raise self._err[0]
        return self._out[0]


class _Plans:
    """UAV plans grown on a thread (``plans_in_background``): ``(i, plan)`` for each
    ``(i, planner, kwargs)``, in order; :meth:`result` waits (and raises what it raised)."""

    def __init__(self, jobs: list[tuple[int, IppPlanner, dict[str, object]]]) -> None:
        self._out: list[tuple[int, IppPlan]] = []
        self._err: list[BaseException] = []
        self._thread = threading.Thread(target=self._run, args=(jobs,), name="uav-plans")
        self._thread.daemon = True
        self._thread.start()

    def _run(self, jobs: list[tuple[int, IppPlanner, dict[str, object]]]) -> None:
        try:
            for i, planner, kwargs in jobs:
                self._out.append((i, planner.plan(**kwargs)))  # type: ignore[arg-type]
        except BaseException as exc:  # handed to the step that sends them
            self._err.append(exc)

    def result(self) -> list[tuple[int, IppPlan]]:
        self._thread.join()
        if self._err:
            raise self._err[0]
        return self._out


class MissionController:
    """Belief + planners -> commands (see the module docstring)."""

    def __init__(
        self,
        terrain: TerrainMap,
        config: ControllerConfig,
        *,
        known_rate: FloatArray | None = None,
    ) -> None:
        self.terrain = terrain
        self.config = config
        self.grid = terrain.grid
        method = config.method
        if method is Method.ORACLE and known_rate is None:
            raise ValidationError("the oracle method needs the known exposure field")
        self.n_uavs = 0 if method in (Method.STATIC, Method.ORACLE) else config.n_uavs
        if config.belief_model == "bayes":
            self.belief: ExposureBelief = BayesianBelief(
                self.grid,
                terrain.prior_log_mean(config.belief.mu0, config.terrain_table),
                terrain.prior_log_sigma(config.terrain_table),
                config.belief,
                sensor=config.sensor,
                bayes=config.bayes,
            )
        else:
            self.belief = ExposureBelief.from_terrain(terrain, config.belief, config.terrain_table)
        speed = terrain.speed_fraction(config.terrain_table)
        floor = None if method is not Method.EXPOSURE else self.belief.lambda_risk_floor()
        self.ugv_planner = UgvPlanner(speed, self.grid.cell_size_m, config.ugv, lambda_floor=floor)
        self._known_rate = None if known_rate is None else np.asarray(known_rate, dtype=float)
        reward_params = config.reward
        self.rewards = RewardMap(
            self.grid, reward_params, passable=terrain.passable(config.terrain_table)
        )
        self.coordinator = Coordinator(config.coordination)
        rng = np.random.default_rng(config.seed)
        seeds = rng.integers(0, 2**63, size=max(self.n_uavs, 1))
        workspace = IppWorkspace(self.grid)  # the planners plan in turn: one set of buffers
        self.uav_planners = [
            IppPlanner(self.grid, np.random.default_rng(int(s)), config.ipp, workspace)
            for s in seeds[: self.n_uavs]
        ]
        self.route: Route | None = None
        self.route_version = 0
        self.regions: RegionGraph | None = None
        self._wp_idx: list[int] = []
        self._wp_xy: list[tuple[float, float]] = []
        self._leg_from = (0.0, 0.0)  # where the way to waypoint 0 starts: the route's first cell
        self._leg = 0
        self._next_plan_s = [0.0] * self.n_uavs
        self._odometer_at_plan: list[float | None] = [None] * self.n_uavs
        self._plan_version = [0] * self.n_uavs
        self._dirty: list[tuple[slice, slice]] = []
        self._reward_stale = True
        self.replans = 0
        self.belief_replans = 0  # of ``replans``: those the belief-change trigger started
        self._route_dt: FloatArray = np.zeros(0)
        self._route_lam_ref: FloatArray = np.zeros(0)
        self._belief_moved = False
        self.detected: dict[int, float] = {}  # threat id -> mission time of detection
        self.plan_stats: list[CycleStats] = []
        self.missed_cycles = 0  # whole planning periods UAVs waited for others' plans
        self.plan_wait_max_s = 0.0  # the longest a due UAV waited for the others' plans [s]
        self.first_plan_wait_max_s = 0.0  # ... for its first plan (the team starting) [s]
        self._waiting_since: dict[int, float] = {}  # UAV index -> when the cap first held it
        self._scales: list[RegionScale] = []  # each UAV's reward factors (Eq. 11), per ownership
        self._scales_of: object = None
        # operator inputs (module docstring)
        self.goal_cell: tuple[int, int] = (int(config.goal_cell[0]), int(config.goal_cell[1]))
        self.no_go: dict[str, NDArray[np.bool_]] = {}  # name -> cells (grid-shaped)
        self.no_go_areas: dict[str, AddNoGo] = {}  # name -> the input that added it
        self._blocked: NDArray[np.bool_] | None = None  # union of no_go, None when empty
        self.held: set[int] = set()  # UAV vehicle indices (1..N) on hold
        self._done_route: _RouteChange | None = None  # computed in this step, to apply
        self._pending_route: _Background | None = None  # computing beside the step
        self._pending_plans: _Plans | None = None  # UAV plans growing beside the step
        self.reported = 0  # operator-reported threats so far (ids -1, -2, ...)
        self.ended: str | None = None  # why the operator ended the mission

    # ---- the UGV's view of the belief ---------------------------------------------------------
    def _ugv_lambda(self) -> FloatArray:
        method = self.config.method
        if method is Method.ORACLE:
            assert self._known_rate is not None
            return self._known_rate
        if method is Method.STATIC:
            return self.belief.lambda_risk  # the prior: nothing is ever observed
        if method is Method.SEMANTIC:
            road_prior = math.exp(self.config.belief.mu0)
            lam = np.zeros(self.grid.shape)
            lam[self.belief.k_tau > 1.0] = self.config.semantic_threat_cost * road_prior
            return lam
        return self.belief.lambda_risk

    def _reward_layers(self) -> tuple[FloatArray, FloatArray]:
        if self.config.method is Method.SEMANTIC:  # no exposure model: exposure term off
            return self.belief.entropy, np.zeros(self.grid.shape)
        return self.belief.entropy, self.belief.lambda_risk

    # ---- helpers -------------------------------------------------------------------------------
    def _ugv_leg(self, t: Telemetry) -> int:
        """Index of the waypoint (of the last route command) the UGV is driving to.

        Without the vehicle's word (``waypoint_index`` None) it is inferred: the nearest leg
        from the last known one on (legs are straight segments; leg ``j`` ends at waypoint
        ``j``). Leg 0 runs from the route's first cell to waypoint 0: a replanned route's
        waypoint 0 is the one the UGV was driving to, the cell before it where the route
        starts; the first route's waypoint 0 is the start cell itself (a leg of length 0).
        A tie goes to the earlier leg: a waypoint taken as passed before it is would be
        dropped by the next replan (:meth:`_route_change` keeps the waypoints from the leg
        on), and the UGV sent past it."""
        n = len(self._wp_idx)
        if t.waypoint_index is not None:
            self._leg = min(max(int(t.waypoint_index), 0), n - 1)
            return self._leg
        best, best_d = self._leg, math.inf
        for j in range(self._leg, min(n, self._leg + 8)):
            (ax, ay) = self._wp_xy[j - 1] if j > 0 else self._leg_from
            (bx, by) = self._wp_xy[j]
            vx, vy = bx - ax, by - ay
            L2 = vx * vx + vy * vy
            u = 0.0 if L2 == 0 else min(1.0, max(0.0, ((t.x_m - ax) * vx + (t.y_m - ay) * vy) / L2))
            d = math.hypot(ax + u * vx - t.x_m, ay + u * vy - t.y_m)
            if d < best_d - 1e-9:
                best, best_d = j, d
        self._leg = best
        return self._leg

    def _command(
        self, cells: NDArray[np.intp], wp_idx: list[int], continues_from: int | None = None
    ) -> UgvRouteCommand:
        assert self.route is not None
        self._wp_idx = wp_idx
        x, y = self.grid.cell_to_world(cells[wp_idx, 0], cells[wp_idx, 1])
        self._wp_xy = [(float(a), float(b)) for a, b in zip(x, y, strict=True)]
        fx, fy = self.grid.cell_to_world(int(cells[0, 0]), int(cells[0, 1]))
        self._leg_from = (float(fx), float(fy))
        self._leg = 0
        self.route_version += 1
        return UgvRouteCommand(self.route_version, tuple(self._wp_xy), cells, continues_from)

    def _simplify(
        self, cells: NDArray[np.intp], cost: FloatArray, blocked: NDArray[np.bool_] | None
    ) -> list[int]:
        """The waypoints of a cell route on ``cost`` (the UGV planner's, of the belief it was
        planned on) around the ``blocked`` cells."""
        if blocked is not None:
            cost = blocked_cost(cost, blocked, keep=(int(cells[0, 0]), int(cells[0, 1])))
        idx = route_waypoint_indices(cells, cost, tolerance=self.config.ugv.waypoint_cost_tolerance)
        return [int(i) for i in idx]

    def _set_route(self, route: Route) -> None:
        self.route = route
        self._take_reference(route.cells)
        self.rewards.set_route(route.cells)
        self.regions = build_regions(self.grid, route.cells, self.config.coordination)

    def _take_reference(self, cells: NDArray[np.intp]) -> None:
        """Remember the route's step times and the belief along it (the trigger's reference)."""
        self._route_dt, self._route_lam_ref = self._reference(cells, self._ugv_lambda())

    def _reference(self, cells: NDArray[np.intp], lam: FloatArray) -> tuple[FloatArray, FloatArray]:
        cells = np.asarray(cells, dtype=np.intp)
        return self.ugv_planner.evaluate_steps(cells), np.asarray(lam)[cells[:-1, 0], cells[:-1, 1]]

    def _belief_changed(self) -> bool:
        """Has the belief exposure of the route still ahead moved by more than the threshold?"""
        assert self.route is not None
        j = self._leg
        s = self._wp_idx[j - 1] if j > 0 else 0
        cells = self.route.cells
        dt = self._route_dt[s:]
        if dt.size == 0:
            return False
        ref = float((self._route_lam_ref[s:] * dt).sum())
        lam = np.asarray(self._ugv_lambda())[cells[s:-1, 0], cells[s:-1, 1]]
        now = float((lam * dt).sum())
        return abs(now - ref) > self.config.replan_belief_change * ref

    def _replan(self, ugv: Telemetry, *, keep_if_same: bool = False, belief: bool = False) -> None:
        """Keep the waypoints of the next ``committed_prefix_m`` of the commanded route (the
        UGV drives on along the same legs, never back) and replan from the last one kept.
        ``keep_if_same``: if the new route is the old one, send nothing (take the reference).
        ``belief``: the belief-change trigger asked. The change is computed now, or beside the
        step with ``route_in_background``; :meth:`_route_changed` applies it."""
        assert self.route is not None
        j, m, end_cell = self._prefix_end(ugv)
        lam = self._ugv_lambda()  # nothing writes the belief until the change is applied
        args = (self.route.cells, list(self._wp_idx), j, m, end_cell, lam, self._blocked,
                self.goal_cell, keep_if_same, belief)  # fmt: skip
        if self.config.route_in_background:
            self._pending_route = _Background(self._route_change, args, self.rewards)
        else:
            self._done_route = self._route_change(*args)

    def _route_change(
        self,
        old: NDArray[np.intp],
        idx: list[int],
        j: int,
        m: int,
        end_cell: tuple[int, int],
        lam: FloatArray,
        blocked: NDArray[np.bool_] | None,
        goal: tuple[int, int],
        keep_if_same: bool,
        belief: bool,
    ) -> _RouteChange | None:
        """The new route, its reference, corridor layer, regions and waypoints: everything a
        route change needs, from its inputs alone (no controller state is read or written,
        so it may run beside the step). None: no path (the route is kept)."""
        start = idx[j - 1] if j > 0 else idx[0]
        cost = self.ugv_planner.cost(lam)  # once, for the A* and the waypoints
        suffix = self.ugv_planner.plan(end_cell, goal, lam, blocked=blocked, cost=cost)
        if isinstance(suffix, NoPath):
            return None
        cells = np.concatenate([old[start : idx[m]], suffix.cells], axis=0)
        if keep_if_same and np.array_equal(cells, old[start:]):
            return _RouteChange(None, *self._reference(old, lam), None, None, [], j, belief)
        r = self.ugv_planner.evaluate(cells, lam)
        route = Route(r.cells, r.time_s, r.exposure, r.cost, suffix.expanded)
        corridor = corridor_relevance(self.grid, route.cells, self.config.reward.corridor_width_m)
        regions = build_regions(self.grid, route.cells, self.config.coordination)
        kept = [i - start for i in idx[j : m + 1]]
        offset = idx[m] - start
        rest = [offset + i for i in self._simplify(suffix.cells, cost, blocked)[1:]]
        return _RouteChange(
            route, *self._reference(route.cells, lam), corridor, regions, kept + rest, j, belief
        )

    def _route_changed(self) -> UgvRouteCommand | None:
        """Apply the route change computed since the last step (or in this one): the command
        to send, None if the route stays."""
        change, self._done_route = self._done_route, None
        if self._pending_route is not None:
            change, self._pending_route = self._pending_route.result(), None
        if change is None:
            return None
        self._route_dt, self._route_lam_ref = change.dt, change.lam_ref
        if change.route is None:  # the same route: only the new reference
            return None
        assert change.corridor is not None and change.regions is not None
        self.route = change.route
        if change.staged is not None:
            self.rewards.commit(change.staged)
        else:
            self.rewards.set_corridor(change.corridor)
        self.regions = change.regions
        self.replans += 1
        self.belief_replans += change.belief
        return self._command(change.route.cells, change.waypoints, continues_from=change.leg)

    def _prefix_end(self, ugv: Telemetry) -> tuple[int, int, tuple[int, int]]:
        """The leg ``j`` the UGV drives, the last waypoint ``m`` of its committed prefix (the
        next ``committed_prefix_m`` of the commanded route) and that waypoint's cell."""
        assert self.route is not None
        j = self._ugv_leg(ugv)
        wps, idx = self._wp_xy, self._wp_idx
        ahead = math.hypot(wps[j][0] - ugv.x_m, wps[j][1] - ugv.y_m)
        m = j
        while m + 1 < len(idx) and ahead < self.config.ugv.committed_prefix_m:
            ahead += math.hypot(wps[m + 1][0] - wps[m][0], wps[m + 1][1] - wps[m][1])
            m += 1
        cells = self.route.cells
        return j, m, (int(cells[idx[m], 0]), int(cells[idx[m], 1]))

    def _plan_from(
        self,
        start: tuple[int, int],
        goal: tuple[int, int] | None = None,
        blocked: NDArray[np.bool_] | bool | None = True,
    ) -> Route | NoPath:
        """The UGV planner's route from ``start`` to the goal on the current belief, around
        the no-go areas (``blocked`` True: the current ones; False or None: none)."""
        mask = self._blocked if blocked is True else blocked
        return self.ugv_planner.plan(
            start,
            self.goal_cell if goal is None else goal,
            self._ugv_lambda(),
            blocked=mask if isinstance(mask, np.ndarray) else None,
        )

    # ---- operator inputs -----------------------------------------------------------------------
    def _uav_ok(self, uav: int) -> str | None:
        if isinstance(uav, bool) or not isinstance(uav, int) or not 1 <= uav <= self.n_uavs:
            return f"no UAV {uav!r} (this mission has UAVs 1..{self.n_uavs})"
        return None

    def _area_cells(self, a: AddNoGo) -> NDArray[np.bool_] | str:
        if a.polygon_xy:
            window = self.grid.polygon_window(a.polygon_xy)
        else:
            window = self.grid.disc_window(a.x_m, a.y_m, a.radius_m)
        if window is None:
            return "it covers no cell of the mission grid"
        mask = np.zeros(self.grid.shape, dtype=bool)
        mask[window[0], window[1]] = window[2]
        return mask

    def _cell_of(self, x: float, y: float) -> tuple[int, int] | None:
        if not bool(self.grid.contains_world(x, y)):
            return None
        r, c = self.grid.world_to_cell(x, y)
        return int(r), int(c)

    def _apply_operator(
        self,
        now_s: float,
        inputs: Sequence[OperatorInput],
        by_id: dict[int, Telemetry],
        new_threats: list[int],
    ) -> tuple[list[OperatorOutcome], list[UavPathCommand], bool, bool]:
        """Apply the inputs in order. Returns their outcomes, the hold commands, and whether
        the route must be replanned (an area or the goal changed) and must change (the goal)."""
        outcomes: list[OperatorOutcome] = []
        holds: list[UavPathCommand] = []
        route_changed = goal_changed = False
        method = self.config.method
        ugv = by_id.get(0)
        frozen_route = method in (Method.STATIC, Method.ORACLE)

        def done(inp: OperatorInput, applied: bool, detail: str) -> None:
            outcomes.append(OperatorOutcome(inp.input_id, inp.kind, applied, detail))

        def route_check(goal: tuple[int, int], blocked: NDArray[np.bool_] | None) -> str | None:
            """Why the UGV could not follow this goal and these areas (None: it can)."""
            if self.route is None:
                return None  # the first route is planned with them (and fails loudly)
            if ugv is None or not ugv.active:
                return "the UGV's position is not known now (link lost?); try again"
            _, _, end = self._prefix_end(ugv)
            if blocked is not None:
                here = self._cell_of(ugv.x_m, ugv.y_m)
                if here is not None and blocked[here]:
                    return "the UGV is inside it"
                if blocked[end]:
                    return (
                        "the UGV is committed to drive into it (the end of its committed "
                        f"prefix, {self.config.ugv.committed_prefix_m:g} m of route ahead, "
                        "lies inside)"
                    )
            plan = self._plan_from(end, goal, blocked)
            if isinstance(plan, NoPath):
                return f"no UGV route would remain ({plan.reason})"
            return None

        for inp in inputs:
            if self.ended is not None:
                done(inp, False, "the mission has ended")
            elif isinstance(inp, EndMission):
                self.ended = inp.reason or "ended by the operator"
                done(inp, True, self.ended)
            elif isinstance(inp, ReportThreat):
                if method in (Method.STATIC, Method.ORACLE):
                    done(inp, False, f"the {method.value} baseline takes no detections")
                    continue
                if not bool(self.grid.contains_world(inp.x_m, inp.y_m)):
                    done(inp, False, "its centre is outside the mission grid")
                    continue
                self.reported += 1
                k = 1.0 + inp.confidence * (inp.multiplier - 1.0)
                threat = Threat(-self.reported, inp.x_m, inp.y_m, inp.radius_m, k)
                if self.belief.add_threat(threat):
                    new_threats.append(threat.threat_id)
                    self.detected.setdefault(threat.threat_id, now_s)
                    window = self.grid.disc_window(threat.x_m, threat.y_m, threat.radius_m)
                    if window is not None:
                        self._dirty.append((window[0], window[1]))
                    self._belief_moved = True
                done(inp, True, f"threat {threat.threat_id}, multiplier {k:.6g}")
            elif isinstance(inp, AddNoGo):
                if frozen_route:
                    done(inp, False, f"the {method.value} baseline never replans")
                    continue
                if inp.name in self.no_go:
                    done(inp, False, f"a no-go area named {inp.name!r} exists; remove it first")
                    continue
                cells = self._area_cells(inp)
                if isinstance(cells, str):
                    done(inp, False, cells)
                    continue
                if cells[self.goal_cell]:
                    done(inp, False, "it covers the UGV's goal")
                    continue
                blocked = cells if self._blocked is None else (self._blocked | cells)
                why = route_check(self.goal_cell, blocked)
                if why is not None:
                    done(inp, False, why)
                    continue
                self.no_go[inp.name] = cells
                self.no_go_areas[inp.name] = inp
                self._blocked = blocked
                route_changed = True
                done(inp, True, f"no-go area {inp.name!r}: {int(cells.sum())} cells")
            elif isinstance(inp, RemoveNoGo):
                if inp.name not in self.no_go:
                    known = ", ".join(sorted(self.no_go)) or "none"
                    done(inp, False, f"no no-go area named {inp.name!r} (known: {known})")
                    continue
                del self.no_go[inp.name]
                del self.no_go_areas[inp.name]
                self._blocked = None
                for m in self.no_go.values():
                    self._blocked = m.copy() if self._blocked is None else (self._blocked | m)
                route_changed = True
                done(inp, True, f"no-go area {inp.name!r} removed")
            elif isinstance(inp, SetGoal):
                if frozen_route:
                    done(inp, False, f"the {method.value} baseline never replans")
                    continue
                cell = self._cell_of(inp.x_m, inp.y_m)
                if cell is None:
                    done(inp, False, "it is outside the mission grid")
                    continue
                if not np.isfinite(self.ugv_planner.speed_fraction[cell]) or not (
                    self.ugv_planner.speed_fraction[cell] > 0
                ):
                    done(inp, False, f"cell {cell} is impassable terrain")
                    continue
                if self._blocked is not None and self._blocked[cell]:
                    done(inp, False, f"cell {cell} is in a no-go area")
                    continue
                why = route_check(cell, self._blocked)
                if why is not None:
                    done(inp, False, why)
                    continue
                self.goal_cell = cell
                route_changed = goal_changed = True
                done(inp, True, f"goal cell {cell}")
            elif isinstance(inp, HoldUav):
                why = self._uav_ok(inp.uav)
                if why is None and inp.uav in self.held:
                    why = f"UAV {inp.uav} is already on hold"
                t = by_id.get(inp.uav)
                if why is None and (t is None or not t.active):
                    why = f"UAV {inp.uav}'s position is not known now (link lost?)"
                if why is not None:
                    done(inp, False, why)
                    continue
                assert t is not None
                i = inp.uav - 1
                self.held.add(inp.uav)
                self._plan_version[i] += 1
                holds.append(
                    UavPathCommand(
                        inp.uav, self._plan_version[i], ((t.x_m, t.y_m, self.config.uav_alt_m),)
                    )
                )
                done(inp, True, f"UAV {inp.uav} holds at ({t.x_m:.1f}, {t.y_m:.1f})")
            elif isinstance(inp, ReleaseUav):
                why = self._uav_ok(inp.uav)
                if why is None and inp.uav not in self.held:
                    why = f"UAV {inp.uav} is not on hold"
                if why is not None:
                    done(inp, False, why)
                    continue
                self.held.discard(inp.uav)
                self._next_plan_s[inp.uav - 1] = now_s
                self._odometer_at_plan[inp.uav - 1] = None
                done(inp, True, f"UAV {inp.uav} released")
            else:  # pragma: no cover - the union is closed
                raise ValidationError(f"unknown operator input {inp!r}")
        return outcomes, holds, route_changed, goal_changed

    # ---- one step ------------------------------------------------------------------------------
    def step(
        self,
        now_s: float,
        telemetry: Sequence[Telemetry],
        observations: Sequence[Observation] = (),
        operator: Sequence[OperatorInput] = (),
    ) -> StepResult:
        """Advance the mission to ``now_s`` given what the vehicles reported and what the
        operator asked (applied first, in order); returns commands."""
        try:
            return self._step(now_s, telemetry, observations, operator)
        finally:  # a route change started in this step may now stage its reward
            if self._pending_route is not None:
                self._pending_route.step_over.set()

    def _look(self, now_s: float, obs: Observation, changed: list[int]) -> None:
        """One look weighed by the measurement-likelihood belief: the tracks whose k_eff moved
        count as the paper's new detections (a replan); a track is detected once it is more
        likely there than not, under every id its detections carried."""
        belief = self.belief
        assert isinstance(belief, BayesianBelief)
        ids = belief.look(
            obs.x_m, obs.y_m, obs.radius_m, obs.threats, obs.confidences, complete=obs.complete
        )
        changed.extend(ids)
        self._dirty.extend(belief.take_repainted())
        for tid in (*ids, *belief.last_hits):
            track = belief.tracks.get(tid)  # None: merged into another track by this look
            if track is not None and track.p_exists >= 0.5:
                for label in sorted(track.labels):
                    self.detected.setdefault(label, now_s)

    def _step(
        self,
        now_s: float,
        telemetry: Sequence[Telemetry],
        observations: Sequence[Observation],
        operator: Sequence[OperatorInput],
    ) -> StepResult:
        if not math.isfinite(now_s):
            raise ValidationError(f"mission time must be finite, got {now_s}")
        by_id = {t.vehicle: t for t in telemetry}
        method = self.config.method
        # the UAV plans of the last step, grown beside it (plans_in_background; first: they
        # read the reward a route change replaces), and its route change (route_in_background)
        grown = self._plans_grown()
        ugv_cmd: UgvRouteCommand | None = self._route_changed()
        replanned = ugv_cmd is not None
        new_threats: list[int] = []
        outcomes: list[OperatorOutcome] = []
        holds: list[UavPathCommand] = []
        route_changed = goal_changed = False
        if operator:
            outcomes, holds, route_changed, goal_changed = self._apply_operator(
                now_s, operator, by_id, new_threats
            )
        for obs in observations:
            if method in (Method.STATIC, Method.ORACLE):
                continue
            # radius 0: detections only (their footprint was already applied or lost)
            fp = (
                Footprint.disc(self.grid, obs.x_m, obs.y_m, obs.radius_m)
                if obs.radius_m > 0
                else None
            )
            if fp is not None:
                mu = obs.mu_obs if method is Method.EXPOSURE else None
                self.belief.observe(fp, mu)
                self._dirty.append((fp.rows, fp.cols))
                self._belief_moved = True
            if isinstance(self.belief, BayesianBelief):
                self._look(now_s, obs, new_threats)
                continue
            for threat in obs.threats:
                if self.belief.add_threat(threat):
                    new_threats.append(threat.threat_id)
                    self.detected.setdefault(threat.threat_id, now_s)
                    window = self.grid.disc_window(threat.x_m, threat.y_m, threat.radius_m)
                    if window is not None:
                        self._dirty.append((window[0], window[1]))
        if self.ended is not None:
            return StepResult(None, tuple(holds), False, tuple(new_threats), tuple(outcomes), True)
        # (a mission ended by the operator sends no plans grown for it)
        ugv = by_id.get(0)
        if self.route is None:
            route = self._plan_from(self.config.start_cell)
            if isinstance(route, NoPath):
                raise ValidationError(f"no UGV route from start to goal: {route.reason}")
            self._set_route(route)
            cost = self.ugv_planner.cost(self._ugv_lambda())
            wps = self._simplify(route.cells, cost, self._blocked)
            ugv_cmd = self._command(route.cells, wps)
        elif ugv is not None and ugv.active:
            self._ugv_leg(ugv)
            if (new_threats and method in (Method.EXPOSURE, Method.SEMANTIC)) or route_changed:
                # an area that the route does not cross changes nothing (nothing is sent)
                self._replan(ugv, keep_if_same=not (new_threats or goal_changed))
            elif (
                self._belief_moved
                and method is Method.EXPOSURE
                and self.config.replan_belief_change > 0
                and self._belief_changed()
            ):
                self._replan(ugv, keep_if_same=True, belief=True)
            self._belief_moved = False
            if not self.config.route_in_background and (cmd := self._route_changed()) is not None:
                ugv_cmd, replanned = cmd, True
        grown = [c for c in grown if c.uav not in self.held]  # held since: its hold stands
        uav_cmds = holds + grown + self._plan_uavs(now_s, by_id)
        return StepResult(
            ugv_cmd, tuple(uav_cmds), replanned, tuple(new_threats), tuple(outcomes), False
        )

    def _plan_uavs(self, now_s: float, by_id: dict[int, Telemetry]) -> list[UavPathCommand]:
        if self.n_uavs == 0:
            return []
        due = [
            i
            for i in range(self.n_uavs)
            if (t := by_id.get(i + 1)) is not None
            and t.active
            and i + 1 not in self.held
            and now_s >= self._next_plan_s[i] - 1e-9
        ]
        for i in [k for k in self._waiting_since if k not in due]:
            del self._waiting_since[i]  # lost or held while it waited: no longer waiting
        if not due:
            return []
        cap = self.config.max_plans_per_step
        if cap and len(due) > cap:  # the longest-waiting first; the rest plan next step
            order = sorted(due, key=lambda i: (self._next_plan_s[i], i))
            for i in order[cap:]:
                self._waiting_since.setdefault(i, now_s)
            due = sorted(order[:cap])
        # bring the reward up to date with what was observed since the last cycle
        H, lam = self._reward_layers()
        if self._reward_stale or len(self._dirty) > 256:
            self.rewards.set_belief(H, lam)
        elif self._dirty:
            self.rewards.set_belief(H, lam, windows=self._dirty)
        self._dirty.clear()
        self._reward_stale = False
        poses = [  # a held UAV scouts no region: its regions go to the others
            (t.x_m, t.y_m, t.yaw_rad)
            if (t := by_id.get(i + 1)) is not None and t.active and i + 1 not in self.held
            else None
            for i in range(self.n_uavs)
        ]
        assert self.regions is not None
        own = self.coordinator.update(now_s, self.regions, poses)
        # R_i = m_i R (Eq. 11) is formed inside each planner's pass from the shared float32 R
        # and m_i's value per region: no (N, rows, cols) array (RegionScale)
        R32 = self.rewards.values32
        regime = self.config.coordination.regime
        if self._scales_of is not own:  # per ownership: checking the labels costs a grid pass
            factors = self.coordinator.factors()
            biased = (
                sampling_factors(own, outside=self.config.coordination.sampling_bias_outside)
                if regime is Regime.SAMPLING_BIAS
                else None
            )
            labels = own.regions.labels
            self._scales = [
                RegionScale(labels, factors[i], None if biased is None else biased[i])
                for i in range(self.n_uavs)
            ]
            self._scales_of = own
        jobs: list[tuple[int, IppPlanner, dict[str, object]]] = []
        for i in due:
            t = by_id[i + 1]
            last = self._odometer_at_plan[i]
            kwargs: dict[str, object] = {
                "pose": (t.x_m, t.y_m, t.yaw_rad),
                "reward": R32,
                "scale": self._scales[i],
                "flown_m": None if last is None else max(0.0, t.odometer_m - last),
            }
            jobs.append((i, self.uav_planners[i], kwargs))
            self._odometer_at_plan[i] = t.odometer_m
            period = self.config.planning_period_s
            since = self._waiting_since.pop(i, None)
            if since is not None and last is None:  # its first plan waited for the others'
                self.first_plan_wait_max_s = max(self.first_plan_wait_max_s, now_s - since)
            elif since is not None:  # it waited for the others (max_plans_per_step)
                waited = now_s - since
                self.plan_wait_max_s = max(self.plan_wait_max_s, waited)
                self.missed_cycles += int(waited / period + 1e-9)
            self._next_plan_s[i] = now_s + period
        if self.config.plans_in_background:
            # nothing changes R32, the scales or the trees until the next step joins it
            self._pending_plans = _Plans(jobs)
            return []
        return self._commands([(i, planner.plan(**kw)) for i, planner, kw in jobs])  # type: ignore[arg-type]

    def _plans_grown(self) -> list[UavPathCommand]:
        """The commands of the UAV plans grown beside the last step (none without)."""
        if self._pending_plans is None:
            return []
        done, self._pending_plans = self._pending_plans.result(), None
        return self._commands(done)

    def _commands(self, plans: list[tuple[int, IppPlan]]) -> list[UavPathCommand]:
        cmds = []
        for i, plan in plans:
            self._plan_version[i] += 1
            self.plan_stats.append(plan.stats)
            alt = self.config.uav_alt_m
            cmds.append(
                UavPathCommand(
                    i + 1,
                    self._plan_version[i],
                    tuple((float(x), float(y), alt) for x, y in plan.waypoints),
                    plan.stats,
                )
            )
        return cmds
