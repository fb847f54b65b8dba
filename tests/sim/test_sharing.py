"""Late and lossy sharing in the lockstep fleet (sim.local.SharingParams): observations reach
the controller after their delay, in the order they were made, or never."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planners.errors import ValidationError
from sim.local import FleetParams, LocalFleet, SharingParams
from tests.support import link_sim


def _fleet(sharing: SharingParams, uavs: int = 2, stream: tuple[int, ...] = ()) -> LocalFleet:
    w = link_sim.world()
    x, y = w.grid.cell_to_world(w.grid.rows // 2, w.grid.cols // 2)
    starts = [(float(x) + 100.0 * i, float(y), 0.0) for i in range(uavs)]
    return LocalFleet(
        w.grid, w.truth, np.ones(w.grid.shape), (float(x), float(y)), starts,
        FleetParams(sharing=sharing), stream=stream,
    )  # fmt: skip


def _run(fleet: LocalFleet, steps: int) -> list[tuple[float, int, float]]:
    """(arrival time, UAV, x of the look) of every observation delivered."""
    out = []
    for _ in range(steps):
        for o in fleet.step():
            out.append((fleet.t, o.uav, o.x_m))
    return out


def test_instant_sharing_delivers_every_look_when_it_is_made_and_draws_nothing() -> None:
    fleet = _fleet(SharingParams())
    assert fleet._links is None
    got = _run(fleet, 20)
    assert len(got) == 2 * 11  # a look a second per UAV (at 0.5, 1, 2, ... 10 s)
    assert all(t == 0.5 or t == int(t) for t, _, _ in got)
    assert fleet.observations_lost == 0


def test_a_fixed_delay_delivers_each_look_that_much_later_in_order() -> None:
    now = _run(_fleet(SharingParams()), 40)
    late = _run(_fleet(SharingParams(delay_s=5.0)), 40)
    # the same looks (positions), 5 s later; those not yet due by the end are still in flight
    assert [(u, x) for _, u, x in late] == [(u, x) for t, u, x in now if t + 5.0 <= 20.0 + 1e-9]
    assert all(
        ta == pytest.approx(tb + 5.0) for (ta, _, _), (tb, _, _) in zip(late, now, strict=False)
    )


def test_loss_drops_looks_at_its_rate_and_jitter_keeps_each_uavs_order() -> None:
    fleet = _fleet(SharingParams(loss=0.3, jitter_s=3.0, seed=2), uavs=3)
    made = len(_run(_fleet(SharingParams(), uavs=3), 800))
    got = _run(fleet, 800)
    in_flight = sum(len(q) for q in fleet._in_flight)
    assert len(got) + fleet.observations_lost + in_flight == made
    assert fleet.observations_lost / made == pytest.approx(0.3, abs=0.05)
    for uav in (1, 2, 3):
        xs = [x for _, u, x in got if u == uav]
        times = [t for t, u, _ in got if u == uav]
        assert times == sorted(times)
        assert len(xs) > 200
    # the same seeds, the same deliveries; another trial's stream, others
    again = _fleet(SharingParams(loss=0.3, jitter_s=3.0, seed=2), uavs=3)
    assert _run(again, 800) == got
    other = _fleet(SharingParams(loss=0.3, jitter_s=3.0, seed=2), uavs=3, stream=(1,))
    assert _run(other, 800) != got


def test_bad_sharing_parameters_are_refused() -> None:
    for kw, message in (
        ({"loss": 1.0}, r"sharing\.loss must be in \[0, 1\)"),
        ({"delay_s": -1.0}, r"sharing\.delay_s must be"),
        ({"jitter_s": float("inf")}, r"sharing\.jitter_s must be"),
        ({"seed": -1}, r"sharing\.seed"),
    ):
        with pytest.raises(ValidationError, match=message):
            SharingParams(**kw)  # type: ignore[arg-type]
    assert SharingParams().instant and not dataclasses.replace(SharingParams(), loss=0.1).instant
