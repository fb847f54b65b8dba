"""The GCS half of ``outrider bench mavlink`` runs and its figures are sane (times are
reported by the benchmark, never asserted against targets here)."""

from __future__ import annotations

import math

import pytest

from benchmarks.bench_mavlink import bench_ingest, bench_ingest_capacity, bench_uploads


def test_upload_benchmark_runs() -> None:
    result = bench_uploads(repeats=1, items=20)
    assert result["failures"] == 0
    assert 0 < result["median_s"] <= result["verified_median_s"]


def test_ingest_capacity_benchmark_runs() -> None:
    rate = bench_ingest_capacity(n_vehicles=2, seconds_of_traffic=1.0)
    assert math.isfinite(rate) and rate > 0


@pytest.mark.slow
def test_ingest_benchmark_runs_against_the_simulator_worker() -> None:
    result = bench_ingest(4, duration_s=1.0, warmup_s=0.5)
    assert result["ingest_links_up"] == 4 and result["ingest_msgs_s"] > 4 * 40
    assert result["ingest_lost_frames"] == 0
