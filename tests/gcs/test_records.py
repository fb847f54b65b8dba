"""Controller records (gcs/records.py): exact round trips and the differences replay reports."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs.controller import ControllerConfig, MissionController, Observation, Telemetry
from gcs.records import decode_input, encode_input, encode_output, first_difference
from planners.belief import Footprint, Threat
from planners.errors import ValidationError
from tests.support import link_sim


def _inputs() -> tuple[float, list[Telemetry], list[Observation]]:
    w = link_sim.world()
    g = w.grid
    x, y = g.cell_to_world(*w.start_cell)
    fp = Footprint.disc(g, float(x) + 0.1, float(y) + 1 / 3, 200.0)
    assert fp is not None
    mu = np.random.default_rng(0).normal(-5.0, 0.3, fp.mask.shape)
    tel = [
        Telemetry(0, float(x), float(y), 0.123456789, 0.0, 0.0, waypoint_index=None),
        Telemetry(1, float(x) + 60.0, float(y), -2.9, 120.5, 1234.5678, waypoint_index=3),
        Telemetry(2, float(x) + 120.0, float(y), 1.0, 120.0, 10.0, active=False),
    ]
    threat = Threat(7, 1.5, 2.5, 200.0, 4.0)
    obs = [
        Observation(1, float(x) + 0.1, float(y) + 1 / 3, 200.0, mu, (threat,)),
        Observation(2, float(x) + 120.0, float(y), 200.0, None, ()),
    ]
    return 12.3456789, tel, obs


def test_an_input_record_reads_back_bit_for_bit_through_json() -> None:
    now, tel, obs = _inputs()
    rec = json.loads(json.dumps(encode_input(now, tel, obs)))
    now2, tel2, obs2, _ = decode_input(rec)
    assert now2 == now and tel2 == tel
    for a, b in zip(obs, obs2, strict=True):
        assert (a.uav, a.x_m, a.y_m, a.radius_m, a.threats) == (
            b.uav,
            b.x_m,
            b.y_m,
            b.radius_m,
            b.threats,
        )
        if a.mu_obs is None:
            assert b.mu_obs is None
        else:
            assert b.mu_obs is not None and np.array_equal(a.mu_obs, b.mu_obs)


def test_a_controller_fed_decoded_inputs_decides_the_same() -> None:
    w = link_sim.world()
    cfg = ControllerConfig(w.start_cell, w.goal_cell, n_uavs=2, seed=3)
    a = MissionController(w.terrain, cfg)
    b = MissionController(w.terrain, cfg)
    now, tel, obs = _inputs()
    tel = [t for t in tel if t.vehicle != 2] + [Telemetry(2, tel[2].x_m, tel[2].y_m, 1.0, 120.0)]
    out_a = encode_output(0.0, a.step(0.0, tel, []))
    out_b = encode_output(
        0.0, b.step(*decode_input(json.loads(json.dumps(encode_input(0.0, tel, [])))))
    )
    assert first_difference(out_a, out_b) is None
    out_a = encode_output(now, a.step(now, tel, obs))
    out_b = encode_output(
        now, b.step(*decode_input(json.loads(json.dumps(encode_input(now, tel, obs)))))
    )
    assert first_difference(out_a, out_b) is None  # fmt: skip


def test_first_difference_names_the_place() -> None:
    a = {"now_s": 1.0, "uavs": [{"uav": 1, "waypoints_xyz": [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]}]}
    b = json.loads(json.dumps(a))
    assert first_difference(a, b) is None
    b["uavs"][0]["waypoints_xyz"][1][0] = 4.5
    assert first_difference(a, b) == "uavs[0].waypoints_xyz[1][0]: logged 4.0, re-run 4.5"
    b = json.loads(json.dumps(a))
    b["uavs"][0]["waypoints_xyz"].pop()
    assert "uavs[0].waypoints_xyz: logged 2 entries, re-run 1" == first_difference(a, b)
    assert "missing from the re-run" in str(first_difference(a, {"now_s": 1.0}))


def test_non_finite_values_are_refused_with_the_field_named() -> None:
    now, _tel, _obs = _inputs()
    bad = [Telemetry(0, float("nan"), 0.0, 0.0)]
    with pytest.raises(ValidationError, match="telemetry x_m"):
        encode_input(now, bad, [])
    with pytest.raises(ValidationError, match="bad controller input record"):
        decode_input({"now_s": 1.0, "telemetry": [{"vehicle": 0}], "observations": []})


def test_a_detection_only_observation_observes_no_cell() -> None:
    w = link_sim.world()
    ctl = MissionController(w.terrain, ControllerConfig(w.start_cell, w.goal_cell, n_uavs=1))
    x, y = w.grid.cell_to_world(*w.start_cell)
    tel = [Telemetry(0, float(x), float(y), 0.0), Telemetry(1, float(x), float(y), 0.0, 120.0)]
    ctl.step(0.0, tel, [])
    before = np.array(ctl.belief.coverage)
    t = Threat(99, float(x), float(y), 150.0, 5.0)
    res = ctl.step(1.0, tel, [Observation(1, float(x), float(y), 0.0, None, (t,))])
    assert np.array_equal(before, ctl.belief.coverage)
    assert res.new_threats == (99,)
    assert res.ugv is not None and res.ugv.continues_from is not None


def test_wire_log_rates_are_stored_small_and_read_back_exactly() -> None:
    from gcs.records import encode_observation

    values = np.array([[-5123, 0], [32767 - 1, -32768 + 1]], dtype=np.int64)
    mu = np.array([[float(v) * 1e-3 for v in row] for row in values])  # as the link decodes
    rec = json.loads(json.dumps(encode_observation(Observation(1, 0.0, 0.0, 10.0, mu))))
    assert "milli_i2" in rec["mu_obs"]
    back = decode_input({"now_s": 0.0, "telemetry": [], "observations": [rec]})[2][0].mu_obs
    assert back is not None and np.array_equal(back, mu)
    odd = mu + 1e-9  # not thousandths: kept as float64
    rec = encode_observation(Observation(1, 0.0, 0.0, 10.0, odd))
    assert "f8" in rec["mu_obs"]


def test_a_noisy_sensors_confidences_are_kept_and_a_noise_free_record_is_unchanged() -> None:
    t = (Threat(3, 10.0, 20.0, 150.0, 5.0), Threat(2**31 + 7, 30.0, 40.0, 200.0, 4.0))
    noisy = Observation(1, 0.0, 0.0, 200.0, None, t, (0.9, 0.35))
    clean = Observation(1, 0.0, 0.0, 200.0, None, t)
    rec = json.loads(json.dumps(encode_input(2.0, [], [noisy, clean], [])))
    assert rec["observations"][0]["confidences"] == [0.9, 0.35]
    assert "confidences" not in rec["observations"][1]  # as every record before it
    _, _, back, _ = decode_input(rec)
    assert back[0].confidences == (0.9, 0.35)
    assert back[1].confidences == ()
    assert back[0].threats[1].threat_id == 2**31 + 7
    # a look whose detections did not all arrive says so; a whole one's record is as before
    part = Observation(1, 0.0, 0.0, 200.0, None, t[:1], (), complete=False)
    rec = json.loads(json.dumps(encode_input(3.0, [], [part, clean], [])))
    assert rec["observations"][0]["complete"] is False and "complete" not in rec["observations"][1]
    _, _, back, _ = decode_input(rec)
    assert not back[0].complete and back[1].complete
    rec["observations"][0]["complete"] = "false"  # a hand-edited record: refused, not true
    with pytest.raises(ValidationError, match="observation complete must be true or false"):
        decode_input(rec)
    with pytest.raises(ValidationError, match=r"1 confidences for 2 threats"):
        Observation(1, 0.0, 0.0, 200.0, None, t, (0.5,))
    with pytest.raises(ValidationError, match=r"confidence must be in \[0, 1\]"):
        Observation(1, 0.0, 0.0, 200.0, None, t, (0.5, 1.5))
