"""Loop jitter: wake-up latency of our rt loop beside ``cyclictest``, same period and priority.

For each period (1 kHz and 4 kHz), in the same invocation, taking turns in ``SEGMENTS`` segments
(one at a time, so they do not compete for the two cores; the order rotated each segment, so a
disturbance of the shared host lasting a fraction of a second or more falls on every tool
alike): ``cyclictest`` (Debian's ``rt-tests``: one thread, ``clock_nanosleep``
on absolute deadlines, ``SCHED_FIFO`` at the given priority, memory locked), then our
``rt.loop.ControlLoop`` (``ours``: the Python loop, its callback the controller's ``update``)
running the real controller cycle (artra3, PID) against a replay driver with the same priority
and ``mlockall``, then ``rt.native_loop.NativeLoop`` (``native_loop``: the loop in a native
thread, no GIL per cycle, the native cycle and the native watchdog checks) on the same replayed
sequence, the same priority and ``mlockall``, and the same with a busy-wait tail of a fifth of
the period (``native_loop_busy_wait``: it sleeps to 0.8 of the period and spins onto the
deadline, a fifth of a core spent). Reported: wake-up latency p50 / p99 / p99.9 / max [µs],
missed deadlines beside cyclictest's wake-ups a period or more late with the p-value that the two
counts come from one rate, and the ratio of each of our tails to cyclictest's (the machine's own
floor).

cyclictest's figures come from its 1 µs histogram (``-h``), overflows counted at its reported
maximum; ours are exact percentiles of the loop's per-cycle records.
"""

from __future__ import annotations

import functools
import math
import os
import re
import shutil
import subprocess
from collections.abc import Callable
from typing import Any

import numpy as np

from bench.common import Skipped, make_controller, make_inputs, percentiles_us

PERIODS_S = (1e-3, 2.5e-4)
#: Segments per period and tool: the tools take turns (cyclictest, ours, the two native loops,
#: then rotated), so that a disturbance of a fraction of a second on the shared host falls on
#: all of them alike.
SEGMENTS = 40
#: The busy-wait tail of ``native_loop_busy_wait``, as a fraction of the period (a fifth of a
#: core spent spinning).
BUSY_WAIT_FRACTION = 0.2
#: The loops beside cyclictest, in the report's order.
LOOPS = ("ours", "native_loop", "native_loop_busy_wait")
DEFAULT_PRIORITY = 80
HIST_MAX_US = 5000
STAT_KEYS = ("p50", "p99", "p99_9", "max")
INSTALL_HINT = "cyclictest not found: apt-get install rt-tests"


def parse_cyclictest(text: str | list[str], period_us: float | None = None) -> dict[str, Any]:
    """Percentiles from cyclictest's histogram output (``-q -h N``).

    Args:
        text: cyclictest's standard output, or the outputs of several runs (segments of one
            measurement): their histograms are added.
        period_us: The period [µs]: counts the wake-ups a period or more late
            (``wakeups_past_next_deadline``, the closest cyclictest has to a missed deadline).

    Returns:
        ``{"n", "p50", "p99", "p99_9", "max", "mean", "overflows"}`` [µs].

    Raises:
        ValueError: When an output holds no histogram.
    """
    counts: dict[int, int] = {}
    overflows, max_us, weighted_avg, runs_n = 0, 0, 0.0, 0
    for one in [text] if isinstance(text, str) else text:
        bins = [(int(m.group(1)), int(m.group(2))) for m in
                (re.match(r"^(\d+)\s+(\d+)\s*$", line) for line in one.splitlines()) if m]
        if not bins:
            raise ValueError("no histogram in cyclictest output")

        def header(name: str, out: str = one) -> int | None:
            m = re.search(rf"# {name}:\s+(\d+)", out)
            return int(m.group(1)) if m else None

        for lat_us, c in bins:
            counts[lat_us] = counts.get(lat_us, 0) + c
        over = header("Histogram Overflows") or 0
        top = header("Max Latencies")
        if top is None:
            top = max((b for b, c in bins if c > 0), default=0)
        avg = header("Avg Latencies")
        n_one = sum(c for _, c in bins) + over
        if avg is not None:
            weighted_avg += avg * n_one
        runs_n += n_one
        overflows += over
        max_us = max(max_us, top)
    lat = np.array(sorted(counts), dtype=float)
    cnt = np.array([counts[k] for k in sorted(counts)], dtype=np.int64)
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
        "max": float(max_us), "mean": weighted_avg / runs_n if runs_n else None,
        "overflows": int(overflows),
    }


def run_cyclictest(period_s: float, duration_s: float, priority: int) -> dict[str, Any]:
    """Run cyclictest with the given period, priority and duration.

    Returns:
        ``{"output": its standard output (parse_cyclictest reads it), "command": ...}``, or
        ``{"skipped": reason}``.
    """
    exe = shutil.which("cyclictest")
    if exe is None:
        return Skipped(INSTALL_HINT).to_json()
    args = _cyclictest_command(exe, period_s, duration_s, priority)
    proc = subprocess.run(args, capture_output=True, text=True, timeout=duration_s * 5 + 30)
    if proc.returncode != 0:
        return Skipped(f"cyclictest failed ({proc.returncode}): {proc.stderr.strip()[-500:]}",
                       {"command": " ".join(args)}).to_json()
    return {"output": proc.stdout, "command": " ".join(args)}


def _cyclictest_command(exe: str, period_s: float, duration_s: float, priority: int) -> list[str]:
    loops = max(1, int(round(duration_s / period_s)))
    return [exe, "-m", "-t", "1", "-p", str(priority), "-i", str(int(round(period_s * 1e6))),
            "-l", str(loops), "-q", "-h", str(HIST_MAX_US)]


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
    ctrl, inputs = _setup(robot_name, period_s, "auto")
    ctrl.reset(inputs.q[0], inputs.v[0])
    driver = _replay_driver(ctrl.robot.nq, ctrl.robot.nv, inputs)
    update = ctrl.update

    def callback(state: Any, period: float) -> np.ndarray:
        return update(state.q, state.v, state.wrench, period)

    cycles = max(1, int(round(duration_s / period_s)))
    rt_cfg = RealtimeConfig(fifo_priority=priority, lock_memory=True)
    loop = ControlLoop(driver, period_s, watchdog=None, realtime=rt_cfg,
                       record_capacity=cycles + 16)
    result = loop.run(callback, max_cycles=cycles)
    return {**_loop_samples(loop, result), "robot": robot_name, "task": str(ctrl.task)}


def _loop_samples(loop: Any, result: Any) -> dict[str, Any]:
    """The per-cycle wake-up latency and compute time of one run (segment) of a loop, its
    missed deadlines and skipped periods, and what the real-time settings achieved."""
    arrays = loop.recorder.arrays()
    return {
        "wake_latency_ns": np.asarray(arrays["wake_latency_ns"]).copy(),
        "compute_ns": np.asarray(arrays["compute_ns"]).copy(),
        "missed_deadlines": int(result.timing["missed_deadlines"]),
        "skipped_periods": int(result.timing.get("skipped_periods", 0)),
        "realtime": result.realtime.as_dict(),
    }


def _loop_timing(segments: list[dict[str, Any]], period_s: float) -> dict[str, Any]:
    """Wake-up latency percentiles, misses, late wake-ups, skipped periods, compute time and
    the real-time settings over the segments of one loop (Python or native: the same recorder)."""
    wake = np.concatenate([g["wake_latency_ns"] for g in segments])
    out = {
        **percentiles_us(wake),
        "missed_deadlines": sum(g["missed_deadlines"] for g in segments),
        "wakeups_past_next_deadline": int(np.sum(wake >= period_s * 1e9)),
        "skipped_periods": sum(g["skipped_periods"] for g in segments),
        "compute_us": percentiles_us(np.concatenate([g["compute_ns"] for g in segments])),
        "realtime": segments[-1]["realtime"],
        "segments": len(segments),
    }
    for key in ("robot", "task", "busy_wait_us", "dropped_records"):
        if key in segments[-1]:
            out[key] = segments[-1][key] if key != "dropped_records" else sum(
                g[key] for g in segments)
    faults = [f for g in segments for f in g.get("faults", [])]
    if "faults" in segments[-1]:
        out["faults"] = faults
    return out


@functools.lru_cache(maxsize=4)
def _setup(robot_name: str, period_s: float, backend: str) -> tuple[Any, Any]:
    """The controller and replayed inputs of one loop, built once per invocation (not per
    segment: a segment is a fraction of a second)."""
    from controller import load_robot

    robot = load_robot(robot_name)
    ctrl = make_controller(robot, backend=backend)
    return ctrl, make_inputs(robot.model, robot.q_home, dt=period_s)


def run_native_loop(period_s: float, duration_s: float, priority: int,
                    robot_name: str = "artra3", busy_wait_s: float = 0.0) -> dict[str, Any]:
    """Run the native loop runner (the native cycle on a replayed sequence) for ``duration_s``.

    Args:
        busy_wait_s: :class:`rt.native_loop.NativeLoop`'s busy-wait tail [s] (0: sleep to the
            deadline, as cyclictest does).

    Returns:
        As :func:`run_our_loop`; or ``{"skipped": reason}`` where the native cycle is not built.
    """
    from rt.native_loop import NativeLoop
    from rt.realtime import RealtimeConfig

    ctrl, inputs = _setup(robot_name, period_s, "auto")
    if ctrl.backend != "native":
        return Skipped("the native cycle is not built here (see the warning)").to_json()
    ctrl.reset(inputs.q[0], inputs.v[0])
    cycles = max(1, int(round(duration_s / period_s)))
    rows = np.hstack([inputs.q, inputs.v, inputs.wrench])
    loop = NativeLoop(ctrl, period_s, replay=rows, max_consecutive_misses=0,
                      busy_wait_s=busy_wait_s,
                      realtime=RealtimeConfig(fifo_priority=priority, lock_memory=True))
    result = loop.run(max_cycles=cycles)
    return {
        **_loop_samples(loop, result),
        "faults": [f.as_dict() for f in result.faults],
        "dropped_records": result.timing["dropped_records"],
        "busy_wait_us": busy_wait_s * 1e6,
        "robot": robot_name,
        "task": str(ctrl.task),
    }


def run_native_loop_busy_wait(period_s: float, duration_s: float,
                              priority: int) -> dict[str, Any]:
    """:func:`run_native_loop` with a busy-wait tail of ``BUSY_WAIT_FRACTION`` of the period."""
    return run_native_loop(period_s, duration_s, priority,
                           busy_wait_s=BUSY_WAIT_FRACTION * period_s)


def equal_rate_p(a: int, b: int) -> float | None:
    """Two-sided exact p-value that counts ``a`` and ``b`` of rare events over equal exposure
    come from one rate (``a`` ~ Binomial(a + b, 1/2) given the total); None for 0 and 0."""
    n = a + b
    if n == 0:
        return None
    # Binomial(n, 1/2) is symmetric: the outcomes no likelier than a are the two tails beyond
    # min(a, b). Terms in logs (2**-n underflows, and 2.0**n overflows, past n = 1023).
    log_half = n * math.log(0.5)
    tail = math.fsum(math.exp(math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1)
                              + log_half) for k in range(min(a, b) + 1))
    return min(1.0, 2.0 * tail)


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
    segments = 2 if quick else SEGMENTS
    out: dict[str, Any] = {
        "config": {"duration_s": duration, "segments": segments, "priority": priority,
                   "quick": quick, "euid": os.geteuid(), "cpus": os.cpu_count()},
        "periods": {},
    }
    if shutil.which("cyclictest") is None:
        out["cyclictest_missing"] = INSTALL_HINT
    tools: dict[str, Callable[[float, float, int], Any]] = {
        "cyclictest": run_cyclictest, "ours": run_our_loop, "native_loop": run_native_loop,
        "native_loop_busy_wait": run_native_loop_busy_wait}
    for period in PERIODS_S:
        key = f"{1.0 / period:g}Hz"
        runs: dict[str, list[Any]] = {name: [] for name in tools}
        for k in range(segments):  # the order rotated by one each segment
            names = list(tools)[k % len(tools):] + list(tools)[: k % len(tools)]
            for name in names:
                runs[name].append(tools[name](period, duration / segments, priority))
        stats = {name: _merge(name, got, period) for name, got in runs.items()}
        ct = stats["cyclictest"]
        entry: dict[str, Any] = {"period_us": period * 1e6, **stats}
        for name in LOOPS:
            entry[f"ratio_{name}_to_cyclictest"] = _ratio(stats[name], ct)
            entry[f"misses_{name}_vs_cyclictest"] = _misses_vs(stats[name], ct)
        out["periods"][key] = entry
    return out


def _misses_vs(loop: dict[str, Any], ct: dict[str, Any]) -> dict[str, Any] | None:
    """A loop's missed deadlines beside cyclictest's wake-ups a period or more late (the same
    number of periods each), and the p-value that they come from one rate."""
    a, b = loop.get("missed_deadlines"), ct.get("wakeups_past_next_deadline")
    if a is None or b is None:
        return None
    return {"loop": a, "cyclictest": b, "equal_rate_p": equal_rate_p(a, b)}


def _merge(name: str, got: list[Any], period_s: float) -> dict[str, Any]:
    """One tool's statistics over its segments (the first skip, if any segment skipped)."""
    skipped = [g for g in got if isinstance(g, dict) and "skipped" in g]
    if skipped:
        return skipped[0]
    if name == "cyclictest":
        st = parse_cyclictest([g["output"] for g in got], period_s * 1e6)
        st["command"] = got[0]["command"] + f" (one of {len(got)} segments)"
        st["segments"] = len(got)
        return st
    return _loop_timing(got, period_s)


def format_report(section: dict[str, Any]) -> str:
    """Human-readable table of a jitter section."""
    cfg = section["config"]
    lines = [f"jitter: wake-up latency [µs], {cfg['duration_s']:g} s per period, "
             f"SCHED_FIFO priority {cfg['priority']}"]
    if "cyclictest_missing" in section:
        lines.append("  " + section["cyclictest_missing"])
    for key, p in section["periods"].items():
        lines.append(f"  {key} (period {p['period_us']:g} µs):")
        for name in ("cyclictest", *LOOPS):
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
            lines.append(f"    {name:<21} p50 {st['p50']:7.1f}  p99 {st['p99']:7.1f}  "
                         f"p99.9 {st['p99_9']:7.1f}  max {st['max']:8.1f}  (n={st['n']}){extra}")
        for name in LOOPS:
            r = p.get(f"ratio_{name}_to_cyclictest")
            if r:
                txt = "  ".join(f"{k} {v:.2f}" if v is not None else f"{k} —"
                                for k, v in r.items())
                m = p.get(f"misses_{name}_vs_cyclictest")
                if m:
                    pv = m["equal_rate_p"]
                    txt += (f"; missed {m['loop']} vs late {m['cyclictest']}"
                            f" (p {pv:.2g} for one rate)" if pv is not None else "; no misses")
                lines.append(f"    {name} / cyclictest: {txt}")
    return "\n".join(lines)
