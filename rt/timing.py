"""Per-cycle timing records: preallocated, written without allocating, summarised and exported.

For each cycle k of a loop with deadlines ``d_k`` (the time the cycle should start):

- wake-up latency ``wake_k - d_k`` [ns]: how late the OS woke the loop;
- compute time ``done_k - wake_k`` [ns]: read + callback + watchdog + write;
- slack ``d_next - done_k`` [ns]: time left before the next deadline (negative: overrun);
- missed: the cycle finished after the next deadline (slack < 0).

The arrays are a ring of ``capacity`` cycles: a loop longer than the capacity keeps the most recent
ones, while the counters (cycles, misses, skipped periods) cover the whole run.
"""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np

from rt.errors import RtConfigError

_PERCENTILES = (50.0, 99.0, 99.9)


def _stats_us(values_ns: np.ndarray) -> dict[str, float | None]:
    """p50/p99/p99.9/max/mean of a nanosecond array, in microseconds (None when empty)."""
    if values_ns.size == 0:
        return {"p50": None, "p99": None, "p999": None, "max": None, "mean": None}
    p50, p99, p999 = np.percentile(values_ns, _PERCENTILES)
    return {
        "p50": float(p50) / 1e3,
        "p99": float(p99) / 1e3,
        "p999": float(p999) / 1e3,
        "max": float(values_ns.max()) / 1e3,
        "mean": float(values_ns.mean()) / 1e3,
    }


class TimingRecorder:
    """Preallocated timing records of a fixed-period loop.

    Args:
        capacity: Number of cycles kept (a ring buffer beyond that).
        period_s: The loop period [s] (stored in the summary).

    Raises:
        RtConfigError: If ``capacity`` < 1 or ``period_s`` is not a positive finite number.
    """

    def __init__(self, capacity: int, period_s: float) -> None:
        if not isinstance(capacity, (int, np.integer)) or capacity < 1:
            raise RtConfigError("capacity", capacity, "an integer >= 1 (cycles)")
        if not (np.isfinite(period_s) and period_s > 0.0):
            raise RtConfigError("period_s", period_s, "a positive finite period [s]")
        self.capacity = int(capacity)
        self.period_s = float(period_s)
        self.deadline_ns = np.zeros(self.capacity, dtype=np.int64)
        self.wake_latency_ns = np.zeros(self.capacity, dtype=np.int64)
        self.compute_ns = np.zeros(self.capacity, dtype=np.int64)
        self.slack_ns = np.zeros(self.capacity, dtype=np.int64)
        self.missed = np.zeros(self.capacity, dtype=np.bool_)
        self.cycles = 0
        self.misses = 0
        self.skipped_periods = 0
        self.consecutive_misses = 0

    def __repr__(self) -> str:
        return (f"TimingRecorder(cycles={self.cycles}, misses={self.misses}, "
                f"period={self.period_s * 1e3:g} ms, capacity={self.capacity})")

    def reset(self) -> None:
        """Forget every record (the arrays are kept)."""
        self.cycles = 0
        self.misses = 0
        self.skipped_periods = 0
        self.consecutive_misses = 0

    def record(self, deadline_ns: int, wake_ns: int, done_ns: int, next_deadline_ns: int) -> bool:
        """Record one cycle; allocates nothing.

        Args:
            deadline_ns: When the cycle should have started [ns].
            wake_ns: When it did start (the clock read after the sleep) [ns].
            done_ns: When its command was written [ns].
            next_deadline_ns: The deadline of the following cycle [ns] (before any skipping).

        Returns:
            True if the cycle missed its deadline (finished after ``next_deadline_ns``).
        """
        i = self.cycles % self.capacity
        slack = next_deadline_ns - done_ns
        missed = slack < 0
        self.deadline_ns[i] = deadline_ns
        self.wake_latency_ns[i] = wake_ns - deadline_ns
        self.compute_ns[i] = done_ns - wake_ns
        self.slack_ns[i] = slack
        self.missed[i] = missed
        self.cycles += 1
        if missed:
            self.misses += 1
            self.consecutive_misses += 1
        else:
            self.consecutive_misses = 0
        return missed

    def add_skipped(self, periods: int) -> None:
        """Count ``periods`` whole periods skipped by the overrun policy."""
        self.skipped_periods += periods

    def _ordered(self, arr: np.ndarray) -> np.ndarray:
        """The kept records of ``arr`` in cycle order (a copy: for export, not the hot path)."""
        n = min(self.cycles, self.capacity)
        if self.cycles <= self.capacity:
            return arr[:n].copy()
        start = self.cycles % self.capacity
        return np.concatenate((arr[start:], arr[:start]))

    def summary(self) -> dict[str, Any]:
        """Return count, p50/p99/p99.9/max of latency, compute time and slack [µs], and misses."""
        n = min(self.cycles, self.capacity)
        slack = self.slack_ns[:n]
        return {
            "period_us": self.period_s * 1e6,
            "cycles": self.cycles,
            "recorded": n,
            "missed_deadlines": self.misses,
            "skipped_periods": self.skipped_periods,
            "wake_latency_us": _stats_us(self.wake_latency_ns[:n]),
            "compute_us": _stats_us(self.compute_ns[:n]),
            "slack_us": {"min": float(slack.min()) / 1e3 if n else None,
                         "p50": float(np.percentile(slack, 50.0)) / 1e3 if n else None},
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """The kept raw records in cycle order [ns] (copies)."""
        return {
            "deadline_ns": self._ordered(self.deadline_ns),
            "wake_latency_ns": self._ordered(self.wake_latency_ns),
            "compute_ns": self._ordered(self.compute_ns),
            "slack_ns": self._ordered(self.slack_ns),
            "missed": self._ordered(self.missed),
        }

    def save_json(self, path: str | os.PathLike[str]) -> None:
        """Write :meth:`summary` as JSON to ``path``."""
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(self.summary(), fh, indent=2)
            fh.write("\n")

    def save_npz(self, path: str | os.PathLike[str]) -> None:
        """Write the raw arrays (:meth:`arrays`) and the period [s] to ``path`` (``.npz``)."""
        arrays: dict[str, np.ndarray] = {"period_s": np.array(self.period_s),
                                         "cycles": np.array(self.cycles, dtype=np.int64),
                                         **self.arrays()}
        np.savez(path, **arrays)  # type: ignore[arg-type]


def format_summary(summary: dict[str, Any]) -> str:
    """A short human-readable table of a :meth:`TimingRecorder.summary`."""
    lines = [(f"cycles {summary['cycles']}  missed deadlines {summary['missed_deadlines']}  "
             f"skipped periods {summary['skipped_periods']}  "
             f"(period {summary['period_us']:.0f} µs)")]
    for key, label in (("wake_latency_us", "wake-up latency"), ("compute_us", "compute time")):
        s = summary[key]
        if s["p50"] is None:
            lines.append(f"{label:>16}: no cycles")
            continue
        lines.append(f"{label:>16}: p50 {s['p50']:8.1f}  p99 {s['p99']:8.1f}  "
                     f"p99.9 {s['p999']:8.1f}  max {s['max']:8.1f} µs")
    return "\n".join(lines)
