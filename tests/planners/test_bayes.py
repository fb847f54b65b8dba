"""The measurement-likelihood belief (planners.bayes): the conjugate cell update against a
brute-force posterior, the existence of zones against the real sensor simulator, refutation,
and what the planners read from it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planners.bayes import BayesianBelief, BayesParams
from planners.belief import BeliefParams, Footprint, Threat, risk_surrogate
from planners.errors import ValidationError
from planners.grid import Grid
from planners.sensor import SensorModel
from sim.sensor import SensorNoise

GRID = Grid(60, 60, 30.0, "EPSG:32632", 600000.0, 5400000.0)  # 1.8 km square


def belief(
    sensor: SensorModel | None = None, *, sigma0: float = 0.5, **bayes: float | str
) -> BayesianBelief:
    mu0 = np.full(GRID.shape, math.log(0.003))
    return BayesianBelief(
        GRID, mu0, np.full(GRID.shape, sigma0), sensor=sensor, bayes=BayesParams(**bayes)
    )


def centre() -> tuple[float, float]:
    x0, y0, x1, y1 = GRID.bounds_xy
    return (x0 + x1) / 2, (y0 + y1) / 2


def test_the_cell_update_is_the_brute_force_posterior() -> None:
    """Prior N(m0, s0^2) on a cell's log-rate, looks y_i = l + N(0, sigma_obs^2): the
    posterior's mean and sd by numerical integration over l agree with the belief's."""
    sensor = SensorModel(sigma_obs=0.3)
    b = belief(sensor, sigma0=0.6)
    x, y = centre()
    fp = Footprint.disc(GRID, x, y, 100.0)
    assert fp is not None
    rng = np.random.default_rng(3)
    true_l = math.log(0.003) + 0.4
    looks = []
    for _ in range(4):
        obs = true_l + rng.normal(0.0, 0.3, fp.mask.shape)
        looks.append(obs)
        b.observe(fp, obs)
    m0, s0 = math.log(0.003), 0.6
    grid_l = np.linspace(m0 - 8 * s0, m0 + 8 * s0, 200_001)
    rows, cols = np.nonzero(fp.mask)
    for r, c in list(zip(rows, cols, strict=True))[:5]:
        logp = -0.5 * ((grid_l - m0) / s0) ** 2
        for obs in looks:
            logp = logp - 0.5 * ((obs[r, c] - grid_l) / 0.3) ** 2
        w = np.exp(logp - logp.max())
        w /= w.sum()
        mean = float((w * grid_l).sum())
        sd = math.sqrt(float((w * (grid_l - mean) ** 2).sum()))
        rr, cc = fp.rows.start + r, fp.cols.start + c
        assert b.mu[rr, cc] == pytest.approx(mean, abs=1e-6)
        assert b.sigma[rr, cc] == pytest.approx(sd, rel=1e-4)
        # and the rate read-outs are the paper's closed forms of that log-normal
        assert b.lambda_risk[rr, cc] == pytest.approx(
            float(risk_surrogate(np.array(mean), np.array(sd), np.array(1.0), 1.0)), rel=1e-4
        )
    # outside the footprint nothing moved
    assert b.mu[0, 0] == pytest.approx(m0) and b.sigma[0, 0] == pytest.approx(s0)


def test_the_update_does_not_depend_on_the_order_of_looks() -> None:
    sensor = SensorModel(sigma_obs=0.4)
    a, b = belief(sensor), belief(sensor)
    x, y = centre()
    fps = [Footprint.disc(GRID, x + dx, y, 150.0) for dx in (-60.0, 0.0, 90.0)]
    rng = np.random.default_rng(5)
    obs = [math.log(0.003) + rng.normal(0.0, 0.5, f.mask.shape) for f in fps if f is not None]
    for f, o in zip(fps, obs, strict=True):
        assert f is not None
        a.observe(f, o)
    for f, o in reversed(list(zip(fps, obs, strict=True))):
        assert f is not None
        b.observe(f, o)
    np.testing.assert_allclose(a.mu, b.mu, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.sigma, b.sigma, rtol=1e-12)


def test_an_exact_sensor_is_taken_as_one_of_sigma_min_and_coverage_only_moves_no_cell() -> None:
    b = belief(SensorModel())  # noise-free: sigma_obs 0
    assert b.sigma_o == BeliefParams().sigma_min
    x, y = centre()
    fp = Footprint.disc(GRID, x, y, 100.0)
    assert fp is not None
    before_mu, before_h = b.mu.copy(), b.entropy.copy()
    b.observe(fp, None)  # coverage only
    np.testing.assert_array_equal(b.mu, before_mu)
    np.testing.assert_array_equal(b.entropy, before_h)
    obs = np.full(fp.mask.shape, math.log(0.01))
    b.observe(fp, obs)
    r, c = fp.rows.start + fp.mask.shape[0] // 2, fp.cols.start + fp.mask.shape[1] // 2
    # one exact look pulls the log-mean all but the prior's share to the observation
    s0, so = 0.5, 0.05
    w = (1 / so**2) / (1 / s0**2 + 1 / so**2)
    assert b.mu[r, c] == pytest.approx(math.log(0.003) + w * (math.log(0.01) - math.log(0.003)))
    assert b.sigma[r, c] == pytest.approx(BeliefParams().sigma_min)  # sd 0.0497, floored


def test_entropy_is_one_unobserved_and_falls_with_each_look_more_slowly_for_a_noisier_sensor() -> (
    None
):
    x, y = centre()
    hs = {}
    for so in (0.1, 0.6):
        b = belief(SensorModel(sigma_obs=so))
        assert np.all(b.entropy == 1.0)
        fp = Footprint.disc(GRID, x, y, 100.0)
        assert fp is not None
        r, c = fp.rows.start + fp.mask.shape[0] // 2, fp.cols.start + fp.mask.shape[1] // 2
        seq = []
        for _ in range(4):
            b.observe(fp, np.full(fp.mask.shape, math.log(0.003)))
            seq.append(float(b.entropy[r, c]))
        assert all(0 < h1 < h0 <= 1 for h0, h1 in zip([1.0, *seq], seq, strict=False))
        hs[so] = seq
    assert all(n > q for n, q in zip(hs[0.6], hs[0.1], strict=True))


def test_the_lambda_risk_floor_bounds_every_later_update() -> None:
    sensor = SensorModel(sigma_obs=0.3)
    b = belief(sensor)
    floor = b.lambda_risk_floor()
    x, y = centre()
    fp = Footprint.disc(GRID, x, y, 200.0)
    assert fp is not None
    rng = np.random.default_rng(9)
    for _ in range(20):  # looks up to 3 marginal sds below the prior, all at once
        b.observe(
            fp, math.log(0.003) - 3 * math.hypot(0.5, 0.3) + rng.normal(0, 0.01, fp.mask.shape)
        )
        assert np.all(b.lambda_risk >= floor * (1 - 1e-12))


# ---- zones -----------------------------------------------------------------------------------


def zone_at(tid: int, x: float, y: float, r: float = 200.0, k: float = 8.0) -> Threat:
    return Threat(tid, x, y, r, k)


def test_without_false_alarms_one_detection_makes_a_zone_certain_and_k_tau_the_papers() -> None:
    b = belief(SensorModel())  # the paper's sensor
    x, y = centre()
    changed = b.look(x, y, 200.0, [zone_at(3, x + 50, y)])
    assert changed == [3]
    (t,) = b.threats
    assert t.threat_id == 3 and t.multiplier == pytest.approx(8.0)
    assert b.existence()[3] == pytest.approx(1.0)
    win = GRID.disc_window(x + 50, y, 200.0)
    assert win is not None
    rs, cs, m = win
    assert np.all(b.k_tau[rs, cs][m] == pytest.approx(8.0))
    assert b.k_tau[0, 0] == 1.0
    # seen again: nothing changes, nothing to replan for
    assert b.look(x, y, 200.0, [zone_at(3, x + 50, y)]) == []


def test_a_false_alarm_is_refuted_by_later_looks_and_leaves_k_tau() -> None:
    sensor = SensorModel(p_d_nadir=0.9, p_d_edge=0.9, false_alarms_per_km2=1.0)
    b = belief(sensor, zone_density_per_km2=1.0)
    x, y = centre()
    # a detection in a place never looked at before: the prior odds rho p / lam, about 0.9
    changed = b.look(x, y, 200.0, [zone_at(2**31, x + 30, y - 20)])
    assert changed == [2**31]
    p1 = b.existence()[2**31]
    assert 0.3 < p1 < 0.7
    k1 = b.threats[0].multiplier
    assert 1.0 < k1 < 8.0 and k1 == pytest.approx(1 + p1 * 7)
    # looks that see nothing there: each miss multiplies the odds by (1 - p_d) = 0.1
    changed = b.look(x, y, 200.0, [])
    assert b.existence()[2**31] == pytest.approx(p1 * 0.1 / (p1 * 0.1 + 1 - p1))
    b.look(x + 10, y, 200.0, [])
    assert b.existence()[2**31] < BayesParams().p_drop
    assert b.threats == () and np.all(b.k_tau == 1.0)
    assert b.counts["refuted"] == 1
    assert 2**31 in changed or b.version > 0


def test_a_real_zone_is_confirmed_by_repeated_detections_despite_false_alarms() -> None:
    sensor = SensorModel(
        p_d_nadir=0.7, p_d_edge=0.7, false_alarms_per_km2=2.0, position_sigma_m=20.0
    )
    b = belief(sensor, zone_density_per_km2=0.5)
    x, y = centre()
    rng = np.random.default_rng(1)
    ps = []
    for i in range(4):
        dx, dy = rng.normal(0, 20, 2)
        b.look(x, y + 10 * i, 200.0, [zone_at(7, x + 40 + dx, y + dy)])
        ps.append(b.existence()[7])
    assert len(b.tracks) == 1  # every displaced detection was associated with the one track
    assert ps == sorted(ps) and ps[0] < 0.5 < 0.99 < ps[-1]
    (t,) = b.tracks.values()
    assert math.hypot(t.x_m - (x + 40), t.y_m - y) < 25.0  # the mean of four 20 m errors


def test_a_zone_seen_twice_as_two_tracks_becomes_one_and_neither_is_missed_meanwhile() -> None:
    """A detection far off its zone's track (outside the gate) starts a second track; a later
    detection between them, inside both gates, is the same zone: the two become one, with
    both tracks' detections. A track with a detection in its gate that went to its neighbour
    is not missed (the look saw something there)."""
    sensor = SensorModel(
        p_d_nadir=0.7, p_d_edge=0.7, false_alarms_per_km2=1.0, position_sigma_m=10.0
    )
    b = belief(sensor, zone_density_per_km2=0.5)
    x, y = centre()
    b.look(x, y, 200.0, [zone_at(7, x, y)])
    b.look(x, y, 200.0, [zone_at(7, x + 45.0, y)])  # 45 m off: outside the 10 m sensor's gate
    assert len(b.tracks) == 2
    first, second = (b.tracks[i] for i in sorted(b.tracks))
    before = (first.log_odds, second.log_odds)
    # between the two: inside both gates; it goes to the nearer, the other is not missed
    b.look(x, y, 200.0, [zone_at(7, x + 25.0, y)])
    assert len(b.tracks) == 1 and b.counts["merged"] == 1
    (t,) = b.tracks.values()
    assert t.hits == 3 and t.log_odds >= max(before) and x < t.x_m < x + 45.0
    assert len(b.threats) == 1  # one zone in k_tau, not two


def test_a_confident_detection_counts_for_more_than_an_unsure_one() -> None:
    sensor = SensorModel(
        false_alarms_per_km2=1.0, confidence_true=0.8, confidence_false=0.4, p_d_nadir=0.8
    )
    x, y = centre()
    ps = []
    for c in (0.3, 0.6, 0.9):
        b = belief(sensor)
        b.look(x, y, 200.0, [zone_at(1, x, y)], [c])
        ps.append(b.existence()[1])
    assert ps[0] < ps[1] < ps[2]
    with pytest.raises(ValidationError, match="2 confidences for 1 detections"):
        belief(sensor).look(x, y, 200.0, [zone_at(1, x, y)], [0.5, 0.5])


def test_a_look_that_lost_detections_counts_no_miss_and_a_far_track_is_not_missed() -> None:
    sensor = SensorModel(p_d_nadir=0.9, p_d_edge=0.9, false_alarms_per_km2=1.0)
    b = belief(sensor)
    x, y = centre()
    b.look(x, y, 200.0, [zone_at(1, x, y)])
    p = b.existence()[1]
    b.look(x, y, 200.0, [], complete=False)
    assert b.existence()[1] == p
    b.look(x + 800.0, y, 200.0, [])  # 800 m away: beyond 200 + 200 + 25 m of reach
    assert b.existence()[1] == p
    b.look(x, y, 0.0, [])  # detections only
    assert b.existence()[1] == p


def test_an_operator_report_is_a_certain_zone_of_its_own() -> None:
    sensor = SensorModel(p_d_nadir=0.9, false_alarms_per_km2=1.0)
    b = belief(sensor)
    x, y = centre()
    assert b.add_threat(Threat(-1, x, y, 150.0, 5.0)) is True
    assert b.add_threat(Threat(-1, x, y, 150.0, 5.0)) is False
    for _ in range(5):  # looks that see nothing do not refute it
        b.look(x, y, 200.0, [])
    assert b.existence()[-1] == pytest.approx(1.0)
    b.look(x, y, 200.0, [zone_at(9, x + 5, y)])  # nor does a detection merge into it
    assert set(b.tracks) == {-1, 9}


def _run_trial(seed: int, model: SensorModel, *, rho_km2: float = 1.0) -> list[tuple[float, bool]]:
    """A 1.8 km world with Poisson(rho) zones, one lawnmower pass of looks through the real
    sensor simulator; per track, its existence probability and whether it is a real zone."""
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = GRID.bounds_xy
    n = int(rng.poisson(rho_km2 * (x1 - x0) * (y1 - y0) / 1e6))
    zones = [
        Threat(i, float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)),
               float(rng.uniform(150, 350)), float(np.exp(rng.uniform(np.log(4), np.log(12)))))
        for i in range(n)
    ]  # fmt: skip
    b = belief(model, zone_density_per_km2=rho_km2)
    sensor = SensorNoise(model, 1, stream=[seed])
    radius, edge = 200.0, 50.0
    for yy in np.arange(y0 + radius, y1, 1.5 * radius):
        for xx in np.arange(x0 + radius, x1, 1.5 * radius):
            reach = {z.threat_id: radius + z.radius_m + edge / 2 for z in zones}
            seen = [z for z in zones if math.hypot(z.x_m - xx, z.y_m - yy) <= reach[z.threat_id]]
            look = sensor.look(xx, yy, radius, None, seen, [reach[z.threat_id] for z in seen])
            b.look(float(xx), float(yy), radius, look.threats, look.confidences)
    real = set()
    for z in zones:  # a real zone is the track near it that took the most detections
        near = [t for t in b.tracks.values() if math.hypot(z.x_m - t.x_m, z.y_m - t.y_m) < 60]
        if near:
            real.add(max(near, key=lambda t: t.hits).track_id)
    return [(t.p_exists, t.track_id in real) for t in b.tracks.values()]


@pytest.mark.parametrize(("fa", "conf_true"), [(2.0, 0.4), (0.5, 0.8)])
def test_existence_probabilities_are_calibrated_against_the_sensor_simulator(
    fa: float, conf_true: float
) -> None:
    """Many small worlds flown through the real sensor simulator: among the tracks the belief
    gives probability P, about P are real zones (expected calibration error over ten bins),
    and it tells them apart far better than taking every detection as a zone."""
    model = SensorModel(
        p_d_nadir=0.8, p_d_edge=0.5, false_alarms_per_km2=fa, position_sigma_m=20.0,
        confidence_true=conf_true, confidence_false=0.4,
    )  # fmt: skip
    rows = [r for seed in range(40) for r in _run_trial(seed, model)]
    p = np.array([a for a, _ in rows])
    real = np.array([b for _, b in rows], dtype=np.float64)
    assert len(p) > 150 and 0.2 < real.mean() < 0.8  # both kinds, plenty of each
    bins = np.minimum((p * 10).astype(int), 9)
    ece = sum(abs(p[bins == k].sum() - real[bins == k].sum()) for k in range(10)) / len(p)
    brier = float(((p - real) ** 2).mean())
    taken_as_zones = float(((1.0 - real) ** 2).mean())  # the paper's belief: every one is real
    assert ece < 0.06, ece
    assert brier < 0.25 * taken_as_zones, (brier, taken_as_zones)


def test_the_confidence_likelihood_is_the_beta_density() -> None:
    from scipy import stats

    from planners.bayes import _log_beta_pdf

    for c, a, b in ((0.3, 17.0, 3.0), (0.9, 8.0, 12.0), (1e-6, 2.5, 2.5), (0.999999, 12.0, 8.0)):
        assert _log_beta_pdf(c, a, b) == pytest.approx(float(stats.beta.logpdf(c, a, b)), rel=1e-12)


def test_parameters_are_checked() -> None:
    with pytest.raises(ValidationError, match=r"bayes\.p_drop must be in"):
        BayesParams(p_drop=1.5)
    with pytest.raises(ValidationError, match=r"bayes\.detection must be one of"):
        BayesParams(detection="near")
    with pytest.raises(ValidationError, match=r"bayes\.zone_density_per_km2 must be > 0"):
        BayesParams(zone_density_per_km2=0.0)
    with pytest.raises(ValidationError, match=r"needs sensor\.sigma_obs > 0 or belief\.sigma_min"):
        mu0 = np.zeros(GRID.shape)
        BayesianBelief(GRID, mu0, mu0 + 0.5, BeliefParams(sigma_min=0.0))


def test_the_confirmation_value_draws_looks_to_an_unresolved_candidate_until_it_is_resolved() -> (
    None
):
    """confirm_weight > 0: over a candidate zone's disc the entropy layer (what the UAV reward
    values) is at least confirm_weight * h_b(P), the information a look would give about
    whether it exists; once a look resolves it, the layer falls back to the cells' own."""
    sensor = SensorModel(p_d_nadir=0.9, p_d_edge=0.9, false_alarms_per_km2=1.0, sigma_obs=0.2)
    x, y = centre()
    beliefs = {w: belief(sensor, zone_density_per_km2=1.0, confirm_weight=w) for w in (0.0, 0.8)}
    for b in beliefs.values():
        fp = Footprint.disc(GRID, x, y, 400.0)
        assert fp is not None
        for _ in range(3):  # the cells are well known
            b.observe(fp, np.full(fp.mask.shape, math.log(0.003)))
        b.look(x, y, 200.0, [zone_at(2**31, x + 20, y, r=150.0)])
    r, c = (int(v) for v in GRID.world_to_cell(x + 20, y))
    p = beliefs[0.8].existence()[2**31]
    hb = -(p * math.log2(p) + (1 - p) * math.log2(1 - p))
    assert 0.5 < hb <= 1.0
    assert beliefs[0.0].entropy[r, c] < 0.2  # off: only the cells' own (well observed)
    assert beliefs[0.8].entropy[r, c] == pytest.approx(0.8 * hb)
    far = GRID.world_to_cell(x - 600, y)
    assert beliefs[0.8].entropy[far] == beliefs[0.0].entropy[far] == 1.0
    # a look that misses it refutes it: nothing left to resolve
    b = beliefs[0.8]
    b.look(x + 20, y, 200.0, [])
    b.look(x + 25, y, 200.0, [])
    assert b.existence()[2**31] < BayesParams().p_drop
    assert b.entropy[r, c] == pytest.approx(beliefs[0.0].entropy[r, c], abs=0.05)
    assert b.take_repainted()  # the windows a reward cache must refresh
    with pytest.raises(ValidationError, match=r"bayes\.confirm_weight must be in \[0, 1\]"):
        BayesParams(confirm_weight=2.0)
