"""``outrider scout``: the mission controller and the lockstep fleet scout for 1..6 UAVs,
deterministically, and hard region masking cuts redundant sensing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gcs.cli.main import main
from gcs.experiments.scouting import ScoutConfig, run_scouting
from planners.coordination import Regime
from planners.errors import ValidationError


@pytest.mark.slow
def test_hard_masking_cuts_redundancy_and_runs_are_repeatable() -> None:
    runs = {
        r: run_scouting(ScoutConfig(uavs=3, regime=r, duration_s=150.0, samples=80))
        for r in (Regime.NONE, Regime.HARD)
    }
    none, hard = runs[Regime.NONE].stats, runs[Regime.HARD].stats
    assert hard["redundant_share"] < 0.5 * none["redundant_share"]
    again = run_scouting(ScoutConfig(uavs=3, regime=Regime.HARD, duration_s=150.0, samples=80))
    assert again.stats == hard
    np.testing.assert_array_equal(again.observed_by, runs[Regime.HARD].observed_by)
    assert all(s > 0 for s in hard["per_uav_observed_km2"])
    # the UGV drove its route meanwhile, and the team covered most of what lies ahead of it
    assert hard["ugv_driven_m"] > 500 and hard["route_covered_share"] > 0.5
    assert hard["cycles"] >= 3 * int(150 / 5) - 3  # every UAV replanned every period


@pytest.mark.parametrize("uavs", [1, 6])
def test_cli_runs_for_one_and_six_uavs(
    uavs: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "scout.png"
    args = ["scout", "--uavs", str(uavs), "--duration", "30", "--samples", "40", "--out", str(out)]
    assert main([*args, "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["uavs"] == uavs and len(stats["per_uav_observed_km2"]) == uavs
    assert stats["observed_km2"] > 0.2 * uavs and 0 <= stats["redundant_share"] <= 1
    assert out.read_bytes()[:4] == b"\x89PNG"
    if uavs == 1:
        assert stats["redundant_share"] == 0.0


def test_bad_options_are_named(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scout", "--regime", "chaotic", "--out", "x.png"]) == 2
    assert "unknown" in capsys.readouterr().err
    with pytest.raises(ValidationError, match="uavs"):
        ScoutConfig(uavs=0)
