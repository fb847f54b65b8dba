"""Ground truth: the threat placement rule, the exposure field, detection."""

from __future__ import annotations

import numpy as np
import pytest

from planners.belief import ExposureBelief
from planners.errors import ValidationError
from planners.ugv import Route, UgvPlanner
from planners.worldgen import WorldGenParams, generate_world
from sim.world import WorldParams, sample_ground_truth, smooth_field


@pytest.fixture(scope="module")
def setup() -> tuple:
    terrain = generate_world(seed=3, params=WorldGenParams(size_m=3000.0))
    belief = ExposureBelief.from_terrain(terrain)
    route = UgvPlanner(terrain.speed_fraction(), 10.0).plan(
        (280, 20), (20, 280), belief.lambda_risk
    )
    assert isinstance(route, Route)
    return terrain, route


def test_at_least_three_zones_on_the_route_and_same_seed_same_world(setup: tuple) -> None:
    terrain, route = setup
    for seed in range(5):
        truth = sample_ground_truth(terrain, route.cells, np.random.default_rng(seed))
        assert len(truth.threats) == 10
        assert len(truth.zones_on(route.cells)) >= 3
        for t in truth.threats:
            assert 150 <= t.radius_m <= 350 and 4 <= t.multiplier <= 12
    a = sample_ground_truth(terrain, route.cells, np.random.default_rng(9))
    b = sample_ground_truth(terrain, route.cells, np.random.default_rng(9))
    np.testing.assert_array_equal(a.base_log_rate, b.base_log_rate)
    assert a.threats == b.threats


def test_exposure_field(setup: tuple) -> None:
    terrain, route = setup
    truth = sample_ground_truth(terrain, route.cells, np.random.default_rng(1))
    eps = truth.base_log_rate - terrain.prior_log_mean(np.log(0.003))
    sigma = terrain.prior_log_sigma()
    z = eps / sigma
    # a smooth field over a 3 km world has few independent patches: loose bounds
    assert abs(z.mean()) < 1.0 and 0.5 < z.std() < 1.5
    k = truth.threat_factor()
    t = truth.threats[0]
    r, c = terrain.grid.world_to_cell(t.x_m, t.y_m, clip=True)
    assert k[int(r), int(c)] == pytest.approx(t.multiplier) or k[int(r), int(c)] > t.multiplier
    assert k.min() == 1.0
    np.testing.assert_allclose(truth.rate(), truth.base_rate * k)


def test_detection_on_overlap_and_on_the_centre(setup: tuple) -> None:
    """PARAMETERS.md: a footprint detects a zone it overlaps (any part of it: the radius and
    half the soft edge, where the rate is raised); the first setup's rule, on the centre only,
    stays selectable."""
    terrain, route = setup
    truth = sample_ground_truth(terrain, route.cells, np.random.default_rng(2))
    assert truth.detection == "overlap"
    t = truth.threats[4]
    reach = t.radius_m + 25.0  # soft edge 50 m
    assert t in truth.detect(t.x_m + 150.0, t.y_m, 200.0)
    assert t in truth.detect(t.x_m + 250.0, t.y_m, 200.0)  # over the body, not the centre
    assert t in truth.detect(t.x_m, t.y_m - (reach + 199.0), 200.0)
    assert t not in truth.detect(t.x_m, t.y_m - (reach + 201.0), 200.0)
    centre = sample_ground_truth(
        terrain, route.cells, np.random.default_rng(2), WorldParams(detection="centre")
    )
    assert centre.threats == truth.threats  # the rule does not change the draw
    assert t in centre.detect(t.x_m + 150.0, t.y_m, 200.0)
    assert t not in centre.detect(t.x_m + 250.0, t.y_m, 200.0)
    with pytest.raises(ValidationError, match="detection"):
        WorldParams(detection="nadir")


def _fastest_and_ends(terrain) -> tuple[Route, list[tuple[float, ...]]]:
    """The time-optimal route between the setup's ends (a second compared route) and the
    ends' world points."""
    g = terrain.grid
    fastest = UgvPlanner(terrain.speed_fraction(), 10.0).plan(
        (280, 20), (20, 280), np.zeros(g.shape)
    )
    assert isinstance(fastest, Route)
    return fastest, [tuple(float(v) for v in g.cell_to_world(*c)) for c in ((280, 20), (20, 280))]


def test_zones_cross_every_route_and_keep_clear_of_the_ends(setup: tuple) -> None:
    terrain, route = setup
    fastest, ends = _fastest_and_ends(terrain)
    for seed in range(4):
        truth = sample_ground_truth(
            terrain,
            [route.cells, fastest.cells],
            np.random.default_rng(seed),
            WorldParams(clear_m=30.0),
            keep_clear_xy=ends,
        )
        assert len(truth.zones_on(route.cells)) >= 3
        assert len(truth.zones_on(fastest.cells)) >= 3
        for t in truth.threats:
            for x, y in ends:
                assert np.hypot(t.x_m - x, t.y_m - y) > truth.reach_m(t) + 30.0
        k = truth.threat_factor()
        for c in ((280, 20), (20, 280)):
            assert k[c] == 1.0  # the UGV starts and ends outside every zone


def test_the_batched_draws_meet_the_same_conditions(setup: tuple) -> None:
    """Drawn in batches only (max_draws 0): every accepted draw crosses each route with
    min_on_route zones and keeps clear of the ends, exactly (the distance-transform shortcut
    checked by the exact test); a trial accepted one by one keeps its draw."""
    terrain, route = setup
    fastest, ends = _fastest_and_ends(terrain)
    for seed in range(6):
        truth = sample_ground_truth(
            terrain,
            [route.cells, fastest.cells],
            np.random.default_rng(seed),
            WorldParams(clear_m=30.0, max_draws=0, min_on_route=4),
            keep_clear_xy=ends,
        )
        assert len(truth.zones_on(route.cells)) >= 4
        assert len(truth.zones_on(fastest.cells)) >= 4
        for t in truth.threats:
            assert 150 <= t.radius_m <= 350 and 4 <= t.multiplier <= 12
            for x, y in ends:
                assert np.hypot(t.x_m - x, t.y_m - y) > truth.reach_m(t) + 30.0
    one = sample_ground_truth(terrain, route.cells, np.random.default_rng(3))
    again = sample_ground_truth(
        terrain, route.cells, np.random.default_rng(3), WorldParams(batch_draws=0)
    )
    assert one.threats == again.threats  # the batches never touch a draw found one by one


def test_smooth_field_correlation() -> None:
    z = smooth_field((400, 400), 30.0, np.random.default_rng(0))
    assert abs(z.std() - 1.0) < 1e-9
    near = np.corrcoef(z[:, :-3].ravel(), z[:, 3:].ravel())[0, 1]
    far = np.corrcoef(z[:, :-90].ravel(), z[:, 90:].ravel())[0, 1]
    assert near > 0.9 and abs(far) < 0.2


def test_impossible_placement_is_an_error(setup: tuple) -> None:
    terrain, route = setup
    with pytest.raises(ValidationError, match="could not place"):
        sample_ground_truth(
            terrain,
            route.cells[:1],
            np.random.default_rng(0),
            WorldParams(n_threats=3, min_on_route=3, max_draws=5, batch_draws=5),
        )
