"""The sensor model (planners.sensor) and its draws (sim.sensor): noise-free is the truth and
draws nothing; each imperfection has the statistics the model says; the lockstep fleet and the
MAVLink payload report the same model."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from planners.belief import Footprint, Threat
from planners.errors import ValidationError
from planners.sensor import SensorModel
from sim.sensor import FALSE_ALARM_ID0, SensorNoise

ZONES = (Threat(0, 100.0, 0.0, 200.0, 6.0), Threat(1, 0.0, 300.0, 150.0, 4.0))
REACH = (425.0, 425.0)


def _rates(shape: tuple[int, int] = (41, 41)) -> np.ndarray:
    return np.linspace(-7.0, -4.0, shape[0] * shape[1]).reshape(shape)


def test_noise_free_reports_the_truth_itself_and_draws_nothing() -> None:
    m = SensorModel()
    assert m.noise_free
    s = SensorNoise(m, 1)
    mu = _rates()
    look = s.look(0.0, 0.0, 200.0, mu, ZONES, REACH)
    assert look.log_rates is mu  # the very array: every published run stays bit for bit
    assert look.threats == ZONES and look.confidences == (1.0, 1.0) and look.false_alarms == 0
    assert s._rng is None
    # a confidence for false alarms alone does not make a sensor noisy (it makes none)
    assert SensorModel(confidence_false=0.3).noise_free
    for noisy in (
        SensorModel(p_d_nadir=0.9),
        SensorModel(p_d_edge=0.5),
        SensorModel(size_full_m=100.0),
        SensorModel(false_alarms_per_km2=0.5),
        SensorModel(sigma_obs=0.3),
        SensorModel(position_sigma_m=10.0),
        SensorModel(confidence_true=0.9),
    ):
        assert not noisy.noise_free


def test_detection_probability_falls_with_distance_from_nadir_and_with_size() -> None:
    m = SensorModel(p_d_nadir=0.9, p_d_edge=0.3, size_full_m=200.0)
    assert m.p_d(0.0, 400.0, 250.0) == pytest.approx(0.9)
    assert m.p_d(200.0, 400.0, 250.0) == pytest.approx(0.6)
    assert m.p_d(400.0, 400.0, 250.0) == pytest.approx(0.3)
    assert m.p_d(900.0, 400.0, 250.0) == pytest.approx(0.3)  # beyond range: the edge's
    assert m.p_d(0.0, 400.0, 100.0) == pytest.approx(0.45)  # half the full size: half


def test_detections_are_kept_at_their_probability() -> None:
    m = SensorModel(p_d_nadir=0.8, p_d_edge=0.4)
    s = SensorNoise(m, 3, stream=(7, 1))
    zone = (Threat(5, 0.0, 212.5, 200.0, 6.0),)  # halfway to the edge: p_d 0.6
    n = 4000
    hits = sum(len(s.look(0.0, 0.0, 200.0, None, zone, (425.0,)).threats) for _ in range(n))
    p = m.p_d(212.5, 425.0, 200.0)
    assert p == pytest.approx(0.6)
    assert abs(hits / n - p) < 4 * math.sqrt(p * (1 - p) / n)


def test_false_alarms_come_at_their_rate_inside_the_footprint_with_ids_of_their_own() -> None:
    m = SensorModel(false_alarms_per_km2=2.0, confidence_false=0.4)
    s = SensorNoise(m, 2)
    n, r = 3000, 200.0
    expected = 2.0 * math.pi * r**2 / 1e6  # 0.25 per look
    fas: list[Threat] = []
    confs: list[float] = []
    for _ in range(n):
        look = s.look(1000.0, 2000.0, r, None, (), ())
        assert look.false_alarms == len(look.threats)
        fas.extend(look.threats)
        confs.extend(look.confidences)
    assert abs(len(fas) / n - expected) < 4 * math.sqrt(expected / n)
    ids = [t.threat_id for t in fas]
    assert len(set(ids)) == len(ids) and min(ids) >= FALSE_ALARM_ID0 and max(ids) < 2**32
    assert all(math.hypot(t.x_m - 1000.0, t.y_m - 2000.0) <= r for t in fas)
    assert all(150.0 <= t.radius_m <= 350.0 and 4.0 <= t.multiplier <= 12.0 for t in fas)
    # another UAV's false alarms never share an id with this one's
    other = SensorNoise(m, 3)
    theirs = {
        t.threat_id for _ in range(500) for t in other.look(0.0, 0.0, r, None, (), ()).threats
    }
    assert not theirs & set(ids)
    # a false alarm's confidence: Beta with the model's mean
    assert np.mean(confs) == pytest.approx(0.4, abs=0.03)
    assert all(0.0 < c < 1.0 for c in confs)


def test_log_rate_noise_position_error_and_confidence_have_the_models_spread() -> None:
    m = SensorModel(sigma_obs=0.3, position_sigma_m=25.0, confidence_true=0.8)
    s = SensorNoise(m, 1)
    mu = _rates((101, 101))
    look = s.look(0.0, 0.0, 200.0, mu, ZONES[:1], REACH[:1])
    assert look.log_rates is not None and look.log_rates is not mu
    noise = look.log_rates - mu
    assert np.std(noise) == pytest.approx(0.3, rel=0.03) and abs(np.mean(noise)) < 0.01
    assert np.array_equal(mu, _rates((101, 101)))  # the truth it was given is left alone
    dx, dy, conf = [], [], []
    for _ in range(2000):
        t = s.look(0.0, 0.0, 200.0, None, ZONES[:1], REACH[:1])
        dx.append(t.threats[0].x_m - ZONES[0].x_m)
        dy.append(t.threats[0].y_m - ZONES[0].y_m)
        conf.append(t.confidences[0])
        assert t.threats[0].threat_id == 0 and t.threats[0].radius_m == 200.0
    assert np.std(dx) == pytest.approx(25.0, rel=0.07) and np.std(dy) == pytest.approx(
        25.0, rel=0.07
    )
    assert np.mean(conf) == pytest.approx(0.8, abs=0.01)


def test_each_uav_has_its_own_reproducible_stream() -> None:
    m = SensorModel(p_d_nadir=0.7, false_alarms_per_km2=3.0, sigma_obs=0.2, seed=11)

    def run(uav: int, stream: tuple[int, ...]) -> list[tuple[object, ...]]:
        s = SensorNoise(m, uav, stream=stream)
        out = []
        for k in range(50):
            look = s.look(10.0 * k, 0.0, 200.0, _rates((5, 5)), ZONES, REACH)
            assert look.log_rates is not None
            out.append((look.threats, look.confidences, look.log_rates.tobytes()))
        return out

    assert run(1, (0, 3)) == run(1, (0, 3))
    assert run(1, (0, 3)) != run(2, (0, 3))
    assert run(1, (0, 3)) != run(1, (0, 4))  # another trial


def test_bad_sensor_parameters_are_refused_with_the_key() -> None:
    with pytest.raises(ValidationError, match=r"sensor.p_d_nadir must be in \[0, 1\]"):
        SensorModel(p_d_nadir=1.5)
    with pytest.raises(ValidationError, match=r"sensor\.sigma_obs"):
        SensorModel(sigma_obs=-0.1)
    with pytest.raises(ValidationError, match=r"sensor\.confidence_true"):
        SensorModel(confidence_true=0.0)
    with pytest.raises(ValidationError, match="false_alarm_multiplier"):
        SensorModel(false_alarm_multiplier=(0.5, 2.0))
    with pytest.raises(ValidationError, match="false_alarm_radius_m"):
        SensorModel(false_alarm_radius_m=(300.0, 100.0))
    with pytest.raises(ValidationError, match=r"unknown key\(s\) p_d"):
        SensorModel.from_mapping({"p_d": 0.5})
    with pytest.raises(ValidationError, match="false_alarm_radius_m must be"):
        SensorModel.from_mapping({"false_alarm_radius_m": 100.0})
    m = SensorModel.from_mapping({"p_d_nadir": 0.8, "false_alarm_radius_m": [50, 80]})
    assert m.p_d_nadir == 0.8 and m.false_alarm_radius_m == (50, 80)


def test_the_lockstep_fleet_and_the_payload_report_one_model() -> None:
    """The same model, stream and looks give the same detections, confidences and (to the
    wire's thousandths) log-rates in the lockstep fleet and through the MAVLink payload and
    the GCS's assembler."""
    from gcs.controller import Observation
    from gcs.link.messages import decode
    from gcs.live.loop import PayloadAssembler
    from gcs.wire.dialect import outrider as dialect
    from sim.local import FleetParams, LocalFleet
    from sim.mavlink.payload import SensorParams, SensorPayload
    from tests.support import link_sim

    w = link_sim.world()
    t0 = w.truth.threats[0]
    model = SensorModel(
        p_d_nadir=0.7, false_alarms_per_km2=4.0, sigma_obs=0.3, position_sigma_m=20.0,
        confidence_true=0.85, seed=5,
    )  # fmt: skip
    x, y = t0.x_m + 40.0, t0.y_m
    fleet = LocalFleet(
        w.grid, w.truth, np.ones(w.grid.shape), (x, y), [(x, y, 0.0)], FleetParams(sensor=model)
    )
    raw: list[object] = []
    payload = SensorPayload(
        truth=w.truth, send=raw.append, params=SensorParams(model=model), stream=1
    )
    mav = dialect.MAVLink(None, srcSystem=2, srcComponent=191)
    asm = PayloadAssembler(w.grid, {2: 1})
    lockstep: list[Observation] = []
    wire: list[Observation] = []
    for k in range(24):
        fleet.uavs[0] = dataclasses.replace(fleet.uavs[0], x_m=x, y_m=y)  # hold it over the zone
        got = fleet.step()
        if got:
            lockstep.extend(got)
            # the payload at the very position the fleet's UAV looked from
            o = got[0]
            raw.clear()
            payload.observe(1000 * (k + 1), o.x_m, o.y_m, 120.0)
            for m in raw:
                for p in mav.parse_buffer(m.pack(mav)) or ():  # type: ignore[attr-defined]
                    wire.extend(asm.feed([decode(p)]))
    wire.extend(asm.flush())
    assert len(lockstep) == len(wire) >= 5
    seen_conf = False
    for a, b in zip(lockstep, wire, strict=True):
        assert [t.threat_id for t in a.threats] == [t.threat_id for t in b.threats]
        for ta, tb in zip(a.threats, b.threats, strict=True):
            assert tb.x_m == pytest.approx(ta.x_m, abs=0.05) and tb.multiplier == pytest.approx(
                ta.multiplier, rel=1e-6
            )
        assert b.confidences == pytest.approx(a.confidences, abs=1e-6)
        seen_conf |= bool(a.confidences)
        fp = Footprint.disc(w.grid, a.x_m, a.y_m, a.radius_m)
        fp_wire = Footprint.disc(w.grid, b.x_m, b.y_m, b.radius_m)  # its centre in degE7
        assert fp is not None and fp_wire is not None
        assert a.mu_obs is not None and b.mu_obs is not None
        both = fp.mask & fp_wire.mask
        assert both.sum() > 0.99 * fp.mask.sum()
        assert np.max(np.abs(a.mu_obs[both] - b.mu_obs[both])) <= 0.0005 + 1e-9
    assert seen_conf
    # over a dozen looks at p_d 0.7 the zone was missed at least once, and false alarms came
    assert any(t0.threat_id not in {t.threat_id for t in o.threats} for o in lockstep)
    assert any(t.threat_id >= FALSE_ALARM_ID0 for o in lockstep for t in o.threats)
