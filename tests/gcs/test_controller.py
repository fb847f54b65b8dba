"""MissionController driven by the lockstep LocalFleet: missions end, decisions are
deterministic, threats trigger replans, lost UAVs drop out."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gcs.controller import ControllerConfig, Method, MissionController, Observation, Telemetry
from gcs.experiments.spec import Condition
from gcs.experiments.trial import load_terrain, run_trial_full, setup_trial
from planners.coordination import Regime
from planners.errors import ValidationError
from tests.support.small import SMALL


@pytest.mark.slow
def test_mission_runs_to_the_goal_and_is_deterministic() -> None:
    cond = SMALL.conditions[0]
    a, _, log, _, terrain = run_trial_full(SMALL, cond, 0)
    b = run_trial_full(SMALL, cond, 0)[0]
    assert a["reached_goal"]
    for key in ("O", "E", "T", "C_red", "IG", "replans", "detected", "plan_cycles"):
        assert a[key] == b[key], key
    assert a["cum_exposure"] == b["cum_exposure"]
    # every detected threat that was new triggered a replan (the UGV was still under way)
    assert log.replans <= len(log.detections_s)
    assert a["plan_cycles"] >= 2 * int(a["T"] // 5.0) - 2  # two UAVs every 5 s
    # the executed UGV trajectory never entered an impassable cell
    xy = np.array(log.ugv_xy)
    r, c = terrain.grid.world_to_cell(xy[:, 0], xy[:, 1])
    assert np.all(terrain.passable()[r, c])


@pytest.mark.slow
def test_static_never_replans_and_exposure_aware_beats_static_on_threats() -> None:
    static = Condition("Static", method=Method.STATIC, uavs=0)
    aware = Condition("Aware", uavs=2, regime=Regime.SOFT)
    spec = replace(SMALL, conditions=(static, aware))
    wins = 0
    for k in range(2):
        s = run_trial_full(spec, static, k)[0]
        e = run_trial_full(spec, aware, k)[0]
        assert s["replans"] == 0 and s["detected"] == 0 and s["plan_cycles"] == 0
        wins += e["E_threat"] <= s["E_threat"] + 1e-9
    assert wins >= 1


def _controller(n_uavs: int = 2) -> tuple[MissionController, object]:
    terrain = load_terrain(SMALL)
    setup = setup_trial(SMALL, terrain, 1, n_uavs)
    cfg = ControllerConfig(start_cell=setup.start, goal_cell=setup.goal, n_uavs=n_uavs)
    return MissionController(terrain, cfg), setup


def test_commands_follow_the_planning_period_and_a_lost_uav_drops_out() -> None:
    ctl, setup = _controller()
    g = ctl.grid
    ux, uy = g.cell_to_world(*setup.start)
    tel = [Telemetry(0, float(ux), float(uy), 0.0)] + [
        Telemetry(i + 1, x, y, yaw, 120.0) for i, (x, y, yaw) in enumerate(setup.uav_poses)
    ]
    first = ctl.step(0.0, tel)
    assert first.ugv is not None and len(first.uavs) == 2
    assert ctl.step(1.0, tel).uavs == ()  # not due yet
    due = ctl.step(5.0, tel)
    assert {c.uav for c in due.uavs} == {1, 2}
    lost = [tel[0], tel[1], replace(tel[2], active=False)]
    later = ctl.step(10.0, lost)
    assert {c.uav for c in later.uavs} == {1}
    own = ctl.coordinator.ownership
    assert own is not None and np.all(own.owner != 1)  # UAV 2 (index 1) owns nothing now


def test_max_plans_per_step_spreads_a_team_over_the_steps_longest_waiting_first() -> None:
    terrain = load_terrain(SMALL)
    setup = setup_trial(SMALL, terrain, 1, 5)
    cfg = ControllerConfig(
        start_cell=setup.start, goal_cell=setup.goal, n_uavs=5, max_plans_per_step=2
    )
    ctl = MissionController(terrain, cfg)
    g = ctl.grid
    ux, uy = g.cell_to_world(*setup.start)
    tel = [Telemetry(0, float(ux), float(uy), 0.0)] + [
        Telemetry(i + 1, x, y, yaw, 120.0) for i, (x, y, yaw) in enumerate(setup.uav_poses)
    ]
    planned = [{c.uav for c in ctl.step(t, tel).uavs} for t in (0.0, 0.5, 1.0, 1.5)]
    assert planned == [{1, 2}, {3, 4}, {5}, set()]  # two a step, then nobody is due
    # waiting for a first plan (the team starting) is not a missed cycle: counted apart
    assert ctl.missed_cycles == 0 and ctl.first_plan_wait_max_s == pytest.approx(1.0)
    assert ctl.plan_wait_max_s == 0.0
    # the spread holds: every UAV plans once a period, never more than two in a step
    seen: dict[int, list[float]] = {}
    for k in range(4, 4 + 40):
        t = 0.5 * k
        out = ctl.step(t, tel).uavs
        assert len(out) <= 2
        for c in out:
            seen.setdefault(c.uav, []).append(t)
    assert sorted(seen) == [1, 2, 3, 4, 5]
    assert all(np.allclose(np.diff(ts), 5.0) for ts in seen.values()), seen
    assert ctl.missed_cycles == 0
    # a cap too small for the team: plans come late, whole periods late count as missed
    slow = MissionController(terrain, replace(cfg, max_plans_per_step=1, planning_period_s=1.0))
    for k in range(12):
        slow.step(0.5 * k, tel)
    assert slow.missed_cycles > 0 and slow.plan_wait_max_s >= 1.0
    assert slow.first_plan_wait_max_s == pytest.approx(2.0)  # UAV 5's first, 4 steps on
    with pytest.raises(ValidationError, match="max_plans_per_step must be an integer >= 0"):
        replace(cfg, max_plans_per_step=-1)


def test_oracle_needs_the_known_field_and_bad_time_is_refused() -> None:
    terrain = load_terrain(SMALL)
    setup = setup_trial(SMALL, terrain, 0, 0)
    cfg = ControllerConfig(start_cell=setup.start, goal_cell=setup.goal, method=Method.ORACLE)
    with pytest.raises(ValidationError, match="oracle"):
        MissionController(terrain, cfg)
    ctl, _ = _controller()
    with pytest.raises(ValidationError, match="finite"):
        ctl.step(float("nan"), [])


def _scout_route_ahead(ctl: MissionController, now: float, every: int = 10) -> list[Observation]:
    """Footprints (coverage only) over every ``every``-th cell of the route still ahead."""
    assert ctl.route is not None
    g = ctl.grid
    cells = ctl.route.cells[every::every]
    x, y = g.cell_to_world(cells[:, 0], cells[:, 1])
    return [Observation(1, float(a), float(b), 200.0) for a, b in zip(x, y, strict=True)]


def test_without_a_mission_index_no_waypoint_is_taken_as_passed_before_it_is() -> None:
    """A GCS that has not heard the UGV's MISSION_CURRENT (a UGV not started yet, a lossy
    link) leaves the leg to the controller's geometry. Replans must not drop waypoints the
    UGV has not reached: each one did so before (the nearest leg was never leg 0), and a UGV
    waiting to start over a lossy link while the route changed every few seconds was sent
    straight across the terrain to a waypoint far ahead, and stopped there for good."""
    from planners.belief import Threat

    ctl, _setup = _controller(n_uavs=0)
    g = ctl.grid
    first = ctl.step(0.0, [])
    assert first.ugv is not None and ctl.route is not None
    wps = first.ugv.waypoints_xy
    ux, uy = wps[0]  # the first route starts at the UGV's cell

    def replan(t: float, x: float, y: float) -> tuple[float, float]:
        """A threat reported far from the route (a new id: the route is sent again)."""
        far = Threat(1000 + int(t), float(g.width_m) - 5.0, float(g.height_m) - 5.0, 5.0, 2.0)
        ugv = Telemetry(0, x, y, 0.0, waypoint_index=None)
        result = ctl.step(t, [ugv], [Observation(1, 0.0, 0.0, 0.0, None, (far,), (1.0,))])
        assert result.replanned and result.ugv is not None, t
        return result.ugv.continues_from, result.ugv.waypoints_xy

    for t in (1.0, 2.0, 3.0):  # standing at the start
        cf, now = replan(t, ux, uy)
        assert cf == 0 and now[0] == wps[0], (t, cf, now[:2])
    # half way along the first leg: driving to waypoint 1, which the next route starts with
    mx, my = (wps[0][0] + wps[1][0]) / 2, (wps[0][1] + wps[1][1]) / 2
    cf, now = replan(4.0, mx, my)
    assert cf == 1 and now[0] == wps[1]
    for t in (5.0, 6.0):  # still there: still driving to it
        cf, now = replan(t, mx, my)
        assert cf == 0 and now[0] == wps[1], (t, cf, now[:2])


@pytest.mark.parametrize("threshold", [0.10, 0.0])
def test_a_belief_change_along_the_route_ahead_replans_the_ugv(threshold: float) -> None:
    """PARAMETERS.md's optional trigger: observing the route ahead lowers its lambda_risk
    (sigma shrinks) by far more than 10%, which replans the UGV from the end of its committed
    prefix; with the trigger off (0) nothing is replanned."""
    terrain = load_terrain(SMALL)
    setup = setup_trial(SMALL, terrain, 1, 0)
    cfg = ControllerConfig(
        start_cell=setup.start, goal_cell=setup.goal, n_uavs=0, replan_belief_change=threshold
    )
    ctl = MissionController(terrain, cfg)
    ux, uy = ctl.grid.cell_to_world(*setup.start)
    ugv = Telemetry(0, float(ux), float(uy), 0.0, waypoint_index=1)
    first = ctl.step(0.0, [ugv])
    assert first.ugv is not None
    before = ctl.ugv_planner.evaluate(ctl.route.cells, ctl.belief.lambda_risk).exposure
    result = ctl.step(1.0, [ugv], _scout_route_ahead(ctl, 1.0))
    after = ctl.ugv_planner.evaluate(first.ugv.cells, ctl.belief.lambda_risk).exposure
    assert after < 0.9 * before  # the change the trigger is about really happened
    if threshold > 0:
        assert result.replanned and result.ugv is not None
        assert ctl.belief_replans == 1 and ctl.replans == 1
        assert result.ugv.continues_from == 1
        assert result.ugv.version == first.ugv.version + 1
        # the reference is taken again: the same belief does not replan twice
        assert ctl.step(2.0, [ugv], []).ugv is None
        assert not ctl.step(3.0, [ugv], _scout_route_ahead(ctl, 3.0)).replanned
    else:
        assert not result.replanned and result.ugv is None and ctl.replans == 0


def test_small_belief_changes_do_not_replan_and_a_bad_threshold_is_refused() -> None:
    terrain = load_terrain(SMALL)
    setup = setup_trial(SMALL, terrain, 1, 0)
    cfg = ControllerConfig(start_cell=setup.start, goal_cell=setup.goal, n_uavs=0)
    ctl = MissionController(terrain, cfg)
    ux, uy = ctl.grid.cell_to_world(*setup.start)
    ugv = Telemetry(0, float(ux), float(uy), 0.0, waypoint_index=1)
    ctl.step(0.0, [ugv])
    # one footprint near the goal end changes the route ahead's exposure by a few percent
    assert ctl.route is not None
    gx, gy = ctl.grid.cell_to_world(*ctl.route.cells[-1])
    assert not ctl.step(1.0, [ugv], [Observation(1, float(gx), float(gy), 100.0)]).replanned
    with pytest.raises(ValidationError, match="replan_belief_change"):
        ControllerConfig(start_cell=(0, 0), goal_cell=(1, 1), replan_belief_change=-0.1)


def _lockstep_inputs(
    cfg: ControllerConfig, k: int, after_replans: int = 1
) -> tuple[list[tuple[float, list[Telemetry], list[Observation]]], list[object]]:
    """The inputs and results of a lockstep run of ``cfg`` on trial ``k`` of SMALL, up to one
    step past its ``after_replans``-th UGV replan."""
    from sim.local import FleetParams, LocalFleet

    terrain = load_terrain(SMALL)
    setup = setup_trial(SMALL, terrain, k, cfg.n_uavs)
    ctl = MissionController(terrain, cfg)
    g = terrain.grid
    ux, uy = g.cell_to_world(*setup.start)
    fleet = LocalFleet(
        g, setup.truth, terrain.speed_fraction(), (float(ux), float(uy)),
        list(setup.uav_poses[: cfg.n_uavs]), FleetParams(),
    )  # fmt: skip
    inputs: list[tuple[float, list[Telemetry], list[Observation]]] = [(0.0, fleet.telemetry(), [])]
    results = [ctl.step(0.0, inputs[0][1], [])]
    fleet.apply(results[0])
    extra = None
    while fleet.t < SMALL.max_time_s and (extra is None or len(results) < extra):
        obs = fleet.step()
        inputs.append((fleet.t, fleet.telemetry(), obs))
        results.append(ctl.step(*inputs[-1]))
        fleet.apply(results[-1])
        if extra is None and ctl.replans >= after_replans:
            extra = len(results) + 1
    assert extra is not None, "this trial needs a UGV replan"
    return inputs, results


def test_a_route_change_beside_the_step_is_the_same_change_one_step_later() -> None:
    """``route_in_background``: the step a threat is detected in sends no route; the next step
    sends exactly the route the in-step controller sent (the same inputs, the same A*, the same
    waypoints and version), and the decisions before it are the same."""
    terrain = load_terrain(SMALL)
    setup = setup_trial(SMALL, terrain, 0, 2)
    cfg = ControllerConfig(start_cell=setup.start, goal_cell=setup.goal, n_uavs=2)
    inputs, in_step = _lockstep_inputs(cfg, 0)
    k = next(i for i, r in enumerate(in_step) if r.replanned)  # type: ignore[attr-defined]
    bg = MissionController(terrain, replace(cfg, route_in_background=True))
    out = [bg.step(*inp) for inp in inputs]
    for a, b in zip(in_step[:k], out[:k], strict=True):  # identical up to the change
        assert (a.ugv is None) == (b.ugv is None) and a.uavs == b.uavs  # type: ignore[attr-defined]
    want = in_step[k].ugv  # type: ignore[attr-defined]
    assert want is not None and out[k].ugv is None and not out[k].replanned
    got = out[k + 1].ugv
    assert got is not None and out[k + 1].replanned
    assert got.waypoints_xy == want.waypoints_xy and got.version == want.version
    assert got.continues_from == want.continues_from
    np.testing.assert_array_equal(got.cells, want.cells)
    assert bg.replans == 1
    # and the reward and regions it applied are the in-step controller's at that change
    ref = MissionController(terrain, cfg)
    for inp in inputs[: k + 1]:
        ref.step(*inp)
    np.testing.assert_array_equal(bg.rewards.corridor, ref.rewards.corridor)
    assert bg.regions is not None and ref.regions is not None
    np.testing.assert_array_equal(bg.regions.labels, ref.regions.labels)


def test_a_route_change_that_failed_beside_the_step_fails_the_next_step() -> None:
    terrain = load_terrain(SMALL)
    setup = setup_trial(SMALL, terrain, 0, 2)
    cfg = ControllerConfig(
        start_cell=setup.start, goal_cell=setup.goal, n_uavs=2, route_in_background=True
    )
    inputs, _ = _lockstep_inputs(replace(cfg, route_in_background=False), 0)
    bg = MissionController(terrain, cfg)

    def broken(*args: object) -> None:
        raise RuntimeError("planner blew up")

    bg._route_change = broken  # type: ignore[method-assign]
    with pytest.raises(RuntimeError, match="planner blew up"):
        for inp in inputs:
            bg.step(*inp)
    with pytest.raises(ValidationError, match="route_in_background must be true or false"):
        replace(cfg, route_in_background=1)  # type: ignore[arg-type]


def test_uav_plans_beside_the_step_are_the_same_plans_one_step_later() -> None:
    """``plans_in_background``: every UAV command is the in-step controller's of the step
    before (the same inputs, trees and seeds), for the whole run, route changes included."""
    terrain = load_terrain(SMALL)
    setup = setup_trial(SMALL, terrain, 0, 2)
    cfg = ControllerConfig(start_cell=setup.start, goal_cell=setup.goal, n_uavs=2)
    inputs, in_step = _lockstep_inputs(cfg, 0, after_replans=2)
    bg = MissionController(terrain, replace(cfg, plans_in_background=True))
    out = [bg.step(*inp) for inp in inputs]
    assert out[0].uavs == () and len(in_step[0].uavs) == 2  # type: ignore[attr-defined]
    sent = 0
    for k in range(1, len(inputs)):
        assert out[k].uavs == in_step[k - 1].uavs  # type: ignore[attr-defined]
        assert (out[k].ugv is None) == (in_step[k].ugv is None)  # type: ignore[attr-defined]
        sent += len(out[k].uavs)
    assert sent >= 4 and bg.replans == 2


def test_a_plan_grown_beside_the_step_is_not_sent_to_a_uav_held_since() -> None:
    from gcs.controller import HoldUav

    ctl, setup = _controller()
    ctl = MissionController(ctl.terrain, replace(ctl.config, plans_in_background=True))
    g = ctl.grid
    ux, uy = g.cell_to_world(*setup.start)
    tel = [Telemetry(0, float(ux), float(uy), 0.0)] + [
        Telemetry(i + 1, x, y, yaw, 120.0) for i, (x, y, yaw) in enumerate(setup.uav_poses)
    ]
    assert ctl.step(0.0, tel).uavs == ()  # both plans growing
    held = ctl.step(0.5, tel, operator=[HoldUav(1, 1)])
    assert [c.uav for c in held.uavs] == [1, 2]  # UAV 1's hold; UAV 2's plan as grown
    assert len(held.uavs[0].waypoints_xyz) == 1  # the hold: where it was
    assert len(held.uavs[1].waypoints_xyz) > 1


def test_the_bayesian_belief_refutes_a_false_alarm_on_the_route_and_the_route_comes_back() -> None:
    """A noisy sensor's detection on the route ahead (a candidate zone, not a certain one)
    moves the UGV off it; looks that then see nothing there refute it, and the replan takes
    the UGV back onto the route it had."""
    from planners.belief import Threat
    from planners.sensor import SensorModel

    terrain = load_terrain(SMALL)
    setup = setup_trial(SMALL, terrain, 1, 0)
    sensor = SensorModel(p_d_nadir=0.9, p_d_edge=0.9, false_alarms_per_km2=1.0)
    cfg = ControllerConfig(
        start_cell=setup.start, goal_cell=setup.goal, n_uavs=0, belief_model="bayes",
        sensor=sensor, replan_belief_change=0.0,
    )  # fmt: skip
    ctl = MissionController(terrain, cfg)
    ux, uy = ctl.grid.cell_to_world(*setup.start)
    ugv = Telemetry(0, float(ux), float(uy), 0.0, waypoint_index=1)
    first = ctl.step(0.0, [ugv])
    assert first.ugv is not None and ctl.route is not None
    planned = ctl.route.cells.copy()
    mid = planned[len(planned) // 2]
    x, y = (float(v) for v in ctl.grid.cell_to_world(*mid))
    alarm = Threat(2**31, x, y, 250.0, 20.0)
    seen = ctl.step(1.0, [ugv], [Observation(1, x + 50.0, y, 200.0, None, (alarm,), (0.6,))])
    p = ctl.belief.existence()[2**31]  # type: ignore[attr-defined]
    assert 0.05 < p < 0.95  # a candidate: one detection against 1 false alarm per km^2
    assert seen.new_threats == (2**31,) and seen.replanned and seen.ugv is not None
    assert ctl.belief.k_tau.max() == pytest.approx(1 + p * 19)
    moved = ctl.route.cells.copy()
    assert not np.array_equal(moved, planned)  # it went around the candidate
    assert 2**31 not in ctl.detected or p >= 0.5
    # two looks right over it that report nothing: refuted, k_tau is 1 again, replanned
    t = 2.0
    for dx in (0.0, 20.0):
        result = ctl.step(t, [ugv], [Observation(1, x + dx, y, 200.0)])
        t += 1.0
        if ctl.belief.existence()[2**31] < 0.05:  # type: ignore[attr-defined]
            break
    assert ctl.belief.threats == () and np.all(ctl.belief.k_tau == 1.0)
    assert result.new_threats == (2**31,) and result.replanned

    # the route came back: through the refuted candidate again, as good as the rest of the
    # first route from where the UGV now starts (A* may break a tie another way)
    def through(cells: np.ndarray) -> bool:
        cx, cy = ctl.grid.cell_to_world(cells[:, 0], cells[:, 1])
        return bool((np.hypot(cx - x, cy - y) <= 250.0).any())

    back = ctl.route.cells
    assert through(planned) and not through(moved) and through(back)
    start = int(np.flatnonzero((planned == back[0]).all(axis=1))[0])
    lam = ctl.belief.lambda_risk
    ev = ctl.ugv_planner.evaluate
    assert ev(back, lam).exposure == pytest.approx(ev(planned[start:], lam).exposure, rel=1e-3)


def test_a_bad_belief_model_is_refused() -> None:
    with pytest.raises(ValidationError, match="belief_model must be one of paper, bayes"):
        ControllerConfig(start_cell=(0, 0), goal_cell=(1, 1), belief_model="kalman")
