"""The simulator's benchmark runs and its receiver counts frames right (times not asserted)."""

from __future__ import annotations

from collections import Counter

from benchmarks.bench_mavlink_sim import _count_frames, measure
from gcs.wire.dialect import outrider as M


def test_frame_counter_counts_position_reports_per_system() -> None:
    frames = b""
    for sysid, n in ((3, 2), (9, 1)):
        mav = M.MAVLink(None, sysid, 1)
        for _ in range(n):
            frames += M.MAVLink_global_position_int_message(0, 1, 2, 3, 4, 5, 6, 7, 8).pack(mav)
        frames += M.MAVLink_heartbeat_message(1, 3, 0, 0, 3, 3).pack(mav)
    counts: Counter[int] = Counter()
    totals = [0]
    _count_frames(frames, counts, totals)
    assert counts == Counter({3: 2, 9: 1}) and totals == [5]


def test_a_short_capacity_run_with_two_vehicles() -> None:
    r = measure(2, duration_s=1.5, warmup_s=0.5)
    assert r["ok"], r
    assert r["worker"]["vehicles"] == 2 and r["worker"]["sim_s"] >= 1.9
