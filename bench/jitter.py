"""Loop jitter: wake-up latency of our rt loop beside ``cyclictest``, same period and priority.

For each period (1 kHz and 4 kHz), in the same invocation and one after the other (so they do not
compete for the two cores): ``cyclictest`` (Debian's ``rt-tests``: one thread, ``clock_nanosleep``
on absolute deadlines, ``SCHED_FIFO`` at the given priority, memory locked), then our
``rt.loop.ControlLoop`` (``ours``: the Python loop, its callback the controller's ``update``)
running the real controller cycle (artra3, PID) against a replay driver with the same priority
and ``mlockall``, then ``rt.native_loop.NativeLoop`` (``native_loop``: the loop in a native
thread, no GIL per cycle, the native cycle and the native watchdog checks) on the same replayed
sequence, the same priority and ``mlockall``. Reported: wake-up latency p50 / p99 / p99.9 / max
[µs], missed deadlines, and the ratio of each of our tails to cyclictest's (the machine's own
floor).

cyclictest's figures come from its 1 µs histogram (``-h``), overflows counted at its reported
maximum; ours are exact percentiles of the loop's per-cycle records.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from typing import Any

import numpy as np

from bench.common import Skipped, make_controller, make_inputs, percentiles_us

PERIODS_S = (1e-3, 2.5e-4)
DEFAULT_PRIORITY = 80
HIST_MAX_US = 5000
STAT_KEYS = ("p50", "p99", "p99_9", "max")
INSTALL_HINT = "cyclictest not found: apt-get install rt-tests"


def parse_cyclictest(text: str, period_us: float | None = None) -> dict[str, Any]:
    """Percentiles from cyclictest's histogram output (``-q -h N``).

    Args:
        text: cyclictest's standard output.
        period_us: The period [µs]: counts the wake-ups a period or more late
            (``wakeups_past_next_deadline``, the closest cyclictest has to a missed deadline).

    Returns:
        ``{"n", "p50", "p99", "p99_9", "max", "mean", "overflows"}`` [µs].

    Raises:
        ValueError: When the output holds no histogram.
    """
    bins: list[tuple[int, int]] = []
    for line in text.splitlines():
        m = re.match(r"^(\d+)\s+(\d+)\s*$", line)
        if m:
            bins.append((int(m.group(1)), int(m.group(2))))

    def header(name: str) -> int | None:
        m = re.search(rf"# {name}:\s+(\d+)", text)
        return int(m.group(1)) if m else None

    if not bins:
        raise ValueError("no histogram in cyclictest output")
    lat = np.array([b[0] for b in bins], dtype=float)
    cnt = np.array([b[1] for b in bins], dtype=np.int64)
    overflows = header("Histogram Overflows") or 0
    max_us = header("Max Latencies")
    avg_us = header("Avg Latencies")
    if max_us is None:
        max_us = int(lat[cnt > 0].max()) if cnt.any() else 0
    if overflows:
        lat = np.append(lat, float(max_us))
        cnt = np.append(cnt, overflows)
    total = int(cnt.sum())
    cum = np.cumsum(cnt)

    def pct(p: float) -> float:
        return float(lat[int(np.searchsorted(cum, p / 100.0 * total, side="left"))])

    late = None if period_us is None else int(cnt[lat >= period_us].sum())
    return {
        "n": total, "p50": pct(50.0), "p99": pct(99.0), "p99_9": pct(99.9),
        "wakeups_past_next_deadline": late,
        "max": float(max_us), "mean": float(avg_us) if avg_us is not None else None,
        "overflows": int(overflows),
    }


def run_cyclictest(period_s: float, duration_s: float, priority: int) -> dict[str, Any]:
    """Run cyclictest with the given period, priority and duration.

    Returns:
        Its statistics, or ``{"skipped": reason}``.
    """
    exe = shutil.which("cyclictest")
    if exe is None:
        return Skipped(INSTALL_HINT).to_json()
    loops = max(1, int(round(duration_s / period_s)))
    args = [exe, "-m", "-t", "1", "-p", str(priority), "-i", str(int(round(period_s * 1e6))),
            "-l", str(loops), "-q", "-h", str(HIST_MAX_US)]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=duration_s * 5 + 30)
    if proc.returncode != 0:
        return Skipped(f"cyclictest failed ({proc.returncode}): {proc.stderr.strip()[-500:]}",
                       {"command": " ".join(args)}).to_json()
    stats = parse_cyclictest(proc.stdout, period_s * 1e6)
    stats["command"] = " ".join(args)
    return stats


def _replay_driver(nq: int, nv: int, inputs: Any) -> Any:
    from rt.driver import Driver

    class ReplayDriver(Driver):
        """Feeds a recorded input sequence, one sample per read; writes go nowhere."""

        def __init__(self) -> None:
            self.nq, self.nv = nq, nv
            self.k = 0
            self.n = len(inputs)
            self.last_tau = np.zeros(nv)

        def read(self, state: Any) -> bool:
            k = self.k % self.n
            state.q[:] = inputs.q[k]
            state.v[:] = inputs.v[k]
            state.wrench[:] = inputs.wrench[k]
            state.t = self.k * inputs.dt
            state.seq = self.k
            self.k += 1
            return True

        def write(self, tau: np.ndarray) -> None:
            self.last_tau[:] = tau

    return ReplayDriver()


def run_our_loop(period_s: float, duration_s: float, priority: int,
                 robot_name: str = "artra3") -> dict[str, Any]:
    """Run our control loop (the real controller cycle) for ``duration_s``.

    Returns:
        Wake-up latency statistics [µs], missed deadlines, compute time and what the real-time
        settings achieved; or ``{"skipped": reason}``.
    """
    try:
        from rt.loop import ControlLoop
        from rt.realtime import RealtimeConfig
    except ImportError as exc:
        return Skipped(f"rt.loop not importable: {exc}").to_json()
    from controller import load_robot

    robot = load_robot(robot_name)
    ctrl = make_controller(robot)
    inputs = make_inputs(robot.model, robot.q_home, dt=period_s)
    ctrl.reset(inputs.q[0], inputs.v[0])
    driver = _replay_driver(robot.nq, robot.nv, inputs)
    update = ctrl.update

    def callback(state: Any, period: float) -> np.ndarray:
        return update(state.q, state.v, state.wrench, period)

    cycles = max(1, int(round(duration_s / period_s)))
    rt_cfg = RealtimeConfig(fifo_priority=priority, lock_memory=True)
    loop = ControlLoop(driver, period_s, watchdog=None, realtime=rt_cfg,
                       record_capacity=cycles + 16)
    result = loop.run(callback, max_cycles=cycles)
    return {
        **_loop_timing(loop, result, period_s),
        "robot": robot_name,
        "task": str(ctrl.task),
    }


def _loop_timing(loop: Any, result: Any, period_s: float) -> dict[str, Any]:
    """Wake-up latency percentiles, misses, late wake-ups, skipped periods, compute time and
    the real-time settings of one run of a loop (Python or native: the same recorder)."""
    arrays = loop.recorder.arrays()
    return {
        **percentiles_us(arrays["wake_latency_ns"]),
        "missed_deadlines": int(result.timing["missed_deadlines"]),
        "wakeups_past_next_deadline": int(np.sum(arrays["wake_latency_ns"] >= period_s * 1e9)),
        "skipped_periods": int(result.timing.get("skipped_periods", 0)),
        "compute_us": percentiles_us(arrays["compute_ns"]),
        "realtime": result.realtime.as_dict(),
    }


def run_native_loop(period_s: float, duration_s: float, priority: int,
                    robot_name: str = "artra3") -> dict[str, Any]:
    """Run the native loop runner (the native cycle on a replayed sequence) for ``duration_s``.

    Returns:
        As :func:`run_our_loop`; or ``{"skipped": reason}`` where the native cycle is not built.
    """
    from controller import load_robot
    from rt.native_loop import NativeLoop
    from rt.realtime import RealtimeConfig

    robot = load_robot(robot_name)
    ctrl = make_controller(robot, backend="auto")
    if ctrl.backend != "native":
        return Skipped("the native cycle is not built here (see the warning)").to_json()
    inputs = make_inputs(robot.model, robot.q_home, dt=period_s)
    ctrl.reset(inputs.q[0], inputs.v[0])
    cycles = max(1, int(round(duration_s / period_s)))
    rows = np.hstack([inputs.q, inputs.v, inputs.wrench])
    loop = NativeLoop(ctrl, period_s, replay=rows, max_consecutive_misses=0,
                      realtime=RealtimeConfig(fifo_priority=priority, lock_memory=True))
    result = loop.run(max_cycles=cycles)
    return {
        **_loop_timing(loop, result, period_s),
        "faults": [f.as_dict() for f in result.faults],
        "dropped_records": result.timing["dropped_records"],
        "robot": robot_name,
        "task": str(ctrl.task),
    }


def _ratio(ours: dict[str, Any], ct: dict[str, Any]) -> dict[str, Any] | None:
    if "p50" in ct and "p50" in ours:
        return {s: (ours[s] / ct[s] if ct[s] > 0 else None) for s in STAT_KEYS}
    return None


def run(quick: bool = False, duration_s: float | None = None,
        priority: int = DEFAULT_PRIORITY) -> dict[str, Any]:
    """The jitter benchmark.

    Args:
        quick: 2 s per period and tool instead of 10 s.
        duration_s: Override the duration per period and tool [s].
        priority: ``SCHED_FIFO`` priority for both.

    Returns:
        The ``jitter`` section.
    """
    duration = duration_s if duration_s is not None else (2.0 if quick else 10.0)
    out: dict[str, Any] = {
        "config": {"duration_s": duration, "priority": priority, "quick": quick,
                   "euid": os.geteuid(), "cpus": os.cpu_count()},
        "periods": {},
    }
    if shutil.which("cyclictest") is None:
        out["cyclictest_missing"] = INSTALL_HINT
    for period in PERIODS_S:
        key = f"{1.0 / period:g}Hz"
        ct = run_cyclictest(period, duration, priority)
        ours = run_our_loop(period, duration, priority)
        nat = run_native_loop(period, duration, priority)
        out["periods"][key] = {"period_us": period * 1e6, "cyclictest": ct, "ours": ours,
                               "native_loop": nat,
                               "ratio_ours_to_cyclictest": _ratio(ours, ct),
                               "ratio_native_loop_to_cyclictest": _ratio(nat, ct)}
    return out


def format_report(section: dict[str, Any]) -> str:
    """Human-readable table of a jitter section."""
    cfg = section["config"]
    lines = [f"jitter: wake-up latency [µs], {cfg['duration_s']:g} s per period, "
             f"SCHED_FIFO priority {cfg['priority']}"]
    if "cyclictest_missing" in section:
        lines.append("  " + section["cyclictest_missing"])
    for key, p in section["periods"].items():
        lines.append(f"  {key} (period {p['period_us']:g} µs):")
        for name in ("cyclictest", "ours", "native_loop"):
            st = p.get(name)
            if st is None:
                continue
            if "skipped" in st:
                lines.append(f"    {name:<10} skipped: {st['skipped']}")
                continue
            extra = ""
            if st.get("wakeups_past_next_deadline") is not None:
                extra = f"  woke >= 1 period late {st['wakeups_past_next_deadline']}"
            if name != "cyclictest":
                rt = st["realtime"]
                extra += (f"{',' if extra else ' '} missed {st['missed_deadlines']}, compute p50 {st['compute_us']['p50']:.1f}"
                         f" p99 {st['compute_us']['p99']:.1f}, fifo={rt.get('sched_fifo')}"
                         f" mlock={rt.get('mlockall')}")
            lines.append(f"    {name:<11} p50 {st['p50']:7.1f}  p99 {st['p99']:7.1f}  "
                         f"p99.9 {st['p99_9']:7.1f}  max {st['max']:8.1f}  (n={st['n']}){extra}")
        for name in ("ours", "native_loop"):
            r = p.get(f"ratio_{name}_to_cyclictest")
            if r:
                txt = "  ".join(f"{k} {v:.2f}" if v is not None else f"{k} —"
                                for k, v in r.items())
                lines.append(f"    {name} / cyclictest: {txt}")
    return "\n".join(lines)
