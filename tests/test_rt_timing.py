"""Timing records: preallocated, exact bookkeeping, summary and export."""

from __future__ import annotations

import json
import tracemalloc

import numpy as np
import pytest

from rt.errors import RtConfigError
from rt.timing import TimingRecorder, format_summary


def test_records_latency_compute_slack_and_misses_exactly():
    rec = TimingRecorder(10, 1e-3)
    assert rec.record(0, 10, 110, 1_000_000) is False
    assert rec.record(1_000_000, 1_000_050, 2_000_100, 2_000_000) is True
    a = rec.arrays()
    np.testing.assert_array_equal(a["wake_latency_ns"], [10, 50])
    np.testing.assert_array_equal(a["compute_ns"], [100, 1_000_050])
    np.testing.assert_array_equal(a["slack_ns"], [999_890, -100])
    np.testing.assert_array_equal(a["missed"], [False, True])
    assert rec.misses == 1 and rec.consecutive_misses == 1


def test_summary_percentiles_match_numpy_in_microseconds():
    rng = np.random.default_rng(1)
    rec = TimingRecorder(5000, 1e-3)
    lat = rng.integers(0, 100_000, 5000)
    comp = rng.integers(1_000, 50_000, 5000)
    for k in range(5000):
        d = k * 1_000_000
        rec.record(d, d + int(lat[k]), d + int(lat[k] + comp[k]), d + 1_000_000)
    s = rec.summary()
    assert s["cycles"] == 5000 and s["missed_deadlines"] == 0
    assert s["wake_latency_us"]["p99"] == pytest.approx(np.percentile(lat, 99) / 1e3)
    assert s["wake_latency_us"]["p999"] == pytest.approx(np.percentile(lat, 99.9) / 1e3)
    assert s["compute_us"]["max"] == pytest.approx(comp.max() / 1e3)
    assert "p99.9" in format_summary(s)


def test_ring_buffer_keeps_most_recent_cycles_in_order_and_counts_all():
    rec = TimingRecorder(4, 1e-3)
    for k in range(10):
        rec.record(k, k, k, k + 1)
    assert rec.cycles == 10
    np.testing.assert_array_equal(rec.arrays()["deadline_ns"], [6, 7, 8, 9])


def test_record_allocates_nothing_per_cycle():
    rec = TimingRecorder(100_000, 1e-3)
    for k in range(100):  # warm up
        rec.record(k, k + 1, k + 2, k + 3)
    tracemalloc.start()
    snap0 = tracemalloc.take_snapshot()
    for k in range(50_000):
        rec.record(k, k + 1, k + 2, k + 3)
    snap1 = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in snap1.compare_to(snap0, "filename")
                if "timing.py" in str(s.traceback))
    assert grown < 1024  # nothing that grows with the number of cycles


def test_json_and_npz_export(tmp_path):
    rec = TimingRecorder(8, 2e-3)
    for k in range(5):
        rec.record(k * 2_000_000, k * 2_000_000 + 7, k * 2_000_000 + 70, (k + 1) * 2_000_000)
    rec.save_json(tmp_path / "t.json")
    rec.save_npz(tmp_path / "t.npz")
    s = json.loads((tmp_path / "t.json").read_text())
    assert s["cycles"] == 5 and s["wake_latency_us"]["max"] == pytest.approx(0.007)
    z = np.load(tmp_path / "t.npz")
    np.testing.assert_array_equal(z["compute_ns"], [63] * 5)
    assert float(z["period_s"]) == 2e-3 and int(z["cycles"]) == 5


def test_empty_summary_and_bad_capacity():
    s = TimingRecorder(3, 1e-3).summary()
    assert s["cycles"] == 0 and s["wake_latency_us"]["p50"] is None
    assert "no cycles" in format_summary(s)
    with pytest.raises(RtConfigError, match="capacity"):
        TimingRecorder(0, 1e-3)
    with pytest.raises(RtConfigError, match="period_s"):
        TimingRecorder(3, float("nan"))
