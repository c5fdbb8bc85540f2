"""The native loop runner: the fixed-period loop in a C++ thread that does not take the GIL.

:class:`NativeLoop` runs :class:`~controller.law.ImpedanceController`'s native cycle
(``backend="native"``) against the shared-memory arm server (:class:`rt.shm_driver.ShmDriver`'s
block: the state read with the seqlock, the command written with it, the echo ring kept as the
driver keeps it) or against a replayed input sequence (the jitter benchmark), in a thread of the
extension (``controller/native/native_loop.hpp``):

- absolute deadlines ``t0 + k · period`` slept to with ``clock_nanosleep(CLOCK_MONOTONIC,
  TIMER_ABSTIME)``; the measured period handed to the controller (0 on the first cycle);
- the overrun policy of :class:`rt.loop.PeriodicSchedule` (``skip``: to the first deadline of
  the grid after the cycle's end, the periods jumped counted; ``catch_up``: every deadline kept);
- ``SCHED_FIFO`` at ``realtime.fifo_priority`` for the loop thread alone, and its CPU; a refusal
  (no privilege) is reported in ``realtime.messages`` and the loop runs under SCHED_OTHER.
  ``mlockall``, the timer slack and the gc freeze are :class:`rt.realtime.RealtimeSession`'s
  (process-wide) while :meth:`NativeLoop.run` runs;
- the watchdog's essential checks, natively: a non-finite sample, a sequence number unchanged
  for ``stale_cycles`` cycles, an arm-side fault status, a command echo that is not the one
  written, an input the controller refuses (implausible, or a non-finite intermediate: the cycle
  is rolled back as the Python law rolls it back), a non-finite torque or one beyond the
  watchdog's limit, ``max_consecutive_misses`` deadline misses in a row; with ``monitor=`` the
  latching sensor monitors of :class:`rt.monitors.MonitoredWatchdog` (an encoder glitch, whose
  q never becomes the stop's; a force beyond the sensor's range; a stuck force sensor);
- after the first fault, on an arm with brakes stop category 0 whatever the fault (the brake flag
  and zero torque); on an arm without them :class:`controller.stop.JointStop`'s controlled stop
  and hold, natively (the same maths: every joint decelerated to rest from the last trusted
  sample, then a joint PID about the stopped configuration with the model's gravity, its
  integral starting from the static load the arm carried — the written torque through
  rt.watchdog's low-pass), as :class:`rt.watchdog.Watchdog` does for a category-0 fault on
  such an arm; zero torque if no sample was ever trusted.

What the Python watchdog (:class:`rt.watchdog.Watchdog`, :class:`rt.monitors.MonitoredWatchdog`)
does and this one does not: stop categories 1 and 2 on an arm with brakes (the controlled stop
before the brakes, or instead of them), the restart of the hold when the brakes let go, the
monitors' non-latching responses (the force-spike hold, the
saturation and stall events), the server-process liveness check (here a dead server shows as a
stale sample), recovery (``Watchdog.reset``).

Python configures the loop, starts it, and drains the per-cycle records (cycle, deadline,
wake-up, end of cycle, sample sequence number, controller status, skipped periods, flags; the
measured period, the sample's time, the torque written and ``extra`` values of the sample, e.g.
the arm's endpoint) from a lock-free single-producer single-consumer ring while it runs; the
timing summary is :class:`rt.timing.TimingRecorder`'s, as for :class:`rt.loop.ControlLoop`.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np

from controller.stop import StopGains
from rt.clock import NS_PER_S
from rt.errors import RtConfigError
from rt.loop import LoopResult, OverrunPolicy, cycle_limit
from rt.monitors import MonitorConfig, MonitorReason
from rt.realtime import RealtimeConfig, RealtimeReport, RealtimeSession
from rt.timing import TimingRecorder
from rt.watchdog import STATIC_LOAD_TIME_S, FaultReason, FaultRecord

#: Integer fields of a record.
R_CYCLE, R_DEADLINE, R_WAKE, R_DONE, R_SEQ, R_STATUS, R_SKIPPED, R_FLAGS = range(8)
#: Record flags.
RF_MISSED, RF_FAULTED, RF_BRAKE, RF_STALE_READ = 1, 2, 4, 8
#: Native fault codes and the watchdog's reasons they are reported under.
FAULTS: dict[int, Any] = {
    1: FaultReason.STALE_STATE, 2: FaultReason.NONFINITE_STATE, 3: FaultReason.NONFINITE_TORQUE,
    4: FaultReason.TORQUE_LIMIT, 5: FaultReason.DEADLINE_MISSES, 6: FaultReason.DRIVER_FAULT,
    7: FaultReason.CALLBACK_ERROR, 8: FaultReason.DRIVER_FAULT,
    10: MonitorReason.ENCODER_GLITCH, 11: MonitorReason.FORCE_RANGE,
    12: MonitorReason.FORCE_STUCK}
_CTRL_STATUS = {2: "a non-finite intermediate (z)", 3: "a non-finite torque",
                4: "an input outside the controller's checks (implausible q, v or wrench)",
                5: "the allocator's J M^-1 is not finite", 6: "a non-finite allocated torque"}


def _detail(code: int, a: float, b: float, stale_cycles: int) -> str:
    if code == 1:
        return (f"sequence number stuck at {int(a)} for {int(b)} cycles "
                f"(limit {stale_cycles})")
    if code == 2:
        return "non-finite value in the sample (t, q, v or wrench)"
    if code == 3:
        return "non-finite torque from the controller"
    if code == 4:
        return f"tau[{int(a)}] = {b:.6g} N·m beyond the watchdog's limit"
    if code == 5:
        return f"{int(a)} consecutive deadline misses"
    if code == 6:
        from rt.driver import DriverStatus

        try:
            return f"arm side reports {DriverStatus(int(a)).name}"
        except ValueError:
            return f"arm side reports status {int(a)}"
    if code == 7:
        return f"the native cycle refused the sample: {_CTRL_STATUS.get(int(a), int(a))}"
    if code == 10:
        return (f"encoder glitch: q[{int(a)}] moved {b:+.6g} rad, beyond |Δq − vΔt| allowed; "
                "the glitched q is not the stop's")
    if code == 11:
        return f"|f| = {a:.6g} N beyond the sensor range {b:g} N"
    if code == 12:
        return f"wrench identical for {int(a)} samples (limit {int(b)}): a stuck force sensor"
    if code == 8:
        return (f"command echo: the arm applied command {int(a)} with a torque this loop did "
                f"not write (tau[{int(b)}], or a command number beyond the last written)")
    return f"native fault {code}"


class NativeLoop:
    """The fixed-period loop of the native cycle, in a native thread.

    Args:
        controller: An :class:`~controller.law.ImpedanceController` on the native backend,
            already reset (``controller.reset(q, v)``).
        period_s: The control period [s].
        driver: A started :class:`rt.shm_driver.ShmDriver` (its block is read and written; its
            command sequence, echo ring and brake flag are carried on and handed back), or None
            with ``replay`` given.
        replay: Instead of a driver, rows ``(q, v, wrench)`` read one per cycle (cyclically);
            commands go nowhere (recorded only), as to an arm without brakes. For benchmarks
            and tests of the loop itself.
        overrun_policy: ``"skip"`` or ``"catch_up"``.
        busy_wait_s: The last stretch before each deadline [s] spent spinning on the clock
            instead of sleeping (as :class:`rt.clock.MonotonicClock`'s ``busy_wait_s``): a
            wake-up late by up to this much still lands on the deadline, at the cost of a core
            busy for this long every period. 0 (default): sleep to the deadline.
        stale_cycles: Cycles a sequence number may stay unchanged before a fault.
        max_consecutive_misses: Deadline misses in a row before a fault (0: off).
        torque_limit: The watchdog's torque limit [N·m] (scalar or (nv,); default: the
            controller's).
        fault_hold_cycles: After a fault, cycles of the stop before :meth:`run` returns (None:
            the stop runs to the end of the run).
        realtime: ``fifo_priority`` and the first of ``cpus`` apply to the loop thread; the rest
            to the process while :meth:`run` runs.
        record_capacity: Records the ring holds between two drains (rounded up to a power of 2).
        stop_gains: The gains of the stop of an arm without brakes
            (:class:`controller.stop.StopGains`; default: its defaults): the controlled stop
            and hold of :class:`controller.stop.JointStop`, natively.
        monitor: The sensor monitors' thresholds (:class:`rt.monitors.MonitorConfig`): the
            native loop runs its latching checks — an encoder glitch, a force beyond the
            sensor's range, a stuck force sensor — with the same thresholds and faults as
            :class:`rt.monitors.MonitoredWatchdog` (its spike hold, saturation and stall events
            are the Python loop's only). None (default): off.

    Raises:
        RtConfigError: A controller not on the native backend, or an invalid setting.
    """

    def __init__(self, controller: Any, period_s: float, driver: Any = None, *,
                 replay: np.ndarray | None = None, overrun_policy: OverrunPolicy | str = "skip",
                 busy_wait_s: float = 0.0,
                 stale_cycles: int = 10, max_consecutive_misses: int = 5,
                 torque_limit: float | np.ndarray | None = None,
                 fault_hold_cycles: int | None = None, realtime: RealtimeConfig | None = None,
                 record_capacity: int = 1 << 16, stop_gains: StopGains | None = None,
                 monitor: MonitorConfig | None = None) -> None:
        if getattr(controller, "backend", None) != "native":
            raise RtConfigError("controller", getattr(controller, "backend", controller),
                                "an ImpedanceController on the native backend (backend='native')")
        if not (isinstance(period_s, (int, float)) and np.isfinite(period_s) and period_s > 0):
            raise RtConfigError("period_s", period_s, "a positive finite period [s]")
        period_ns = round(period_s * NS_PER_S)
        if period_ns < 1000:
            raise RtConfigError("period_s", period_s, "a period of at least 1 µs")
        policy = OverrunPolicy(overrun_policy)
        if not (isinstance(busy_wait_s, (int, float)) and 0.0 <= busy_wait_s < period_ns / NS_PER_S):
            raise RtConfigError("busy_wait_s", busy_wait_s,
                                f"a duration in [0, {period_ns / NS_PER_S:g}) s (shorter than the period)")
        busy_ns = round(busy_wait_s * NS_PER_S)
        if not isinstance(stale_cycles, int) or stale_cycles < 1:
            raise RtConfigError("stale_cycles", stale_cycles, "an integer >= 1 (cycles)")
        if not isinstance(max_consecutive_misses, int) or max_consecutive_misses < 0:
            raise RtConfigError("max_consecutive_misses", max_consecutive_misses,
                                "an integer >= 0 (0 disables the check)")
        if (driver is None) == (replay is None):
            raise RtConfigError("driver", driver, "a started ShmDriver, or replay rows (not both)")
        from controller import native

        self.controller = controller
        self.driver = driver
        self.period_s = period_ns / NS_PER_S
        self.period_ns = period_ns
        self.realtime = realtime if realtime is not None else RealtimeConfig()
        self.stale_cycles = stale_cycles
        nv = controller.robot.nv
        limit = controller.torque_limit if torque_limit is None else torque_limit
        limit = np.broadcast_to(np.asarray(limit, dtype=float), (nv,))
        self._extra = 3 if driver is not None else 0
        self._loop = native.load().Loop(controller._native, int(record_capacity), self._extra)
        self.busy_wait_s = busy_ns / NS_PER_S
        self._loop.set_schedule(period_ns, policy is OverrunPolicy.CATCH_UP, busy_ns)
        self._loop.set_watchdog(stale_cycles, max_consecutive_misses,
                                -1 if fault_hold_cycles is None else int(fault_hold_cycles),
                                [float(x) for x in limit])
        gains = StopGains() if stop_gains is None else stop_gains
        if not isinstance(gains, StopGains):
            raise RtConfigError("stop_gains", stop_gains, "a controller.stop.StopGains or None")
        self.stop_gains = gains
        self._loop.set_stop([float(gains.frequency_hz), float(gains.damping_ratio),
                             float(gains.integral_ratio), float(gains.integral_bound_fraction),
                             float(gains.decel_torque_fraction), float(gains.max_stop_time_s)],
                            [float(x) for x in limit], STATIC_LOAD_TIME_S)
        if monitor is not None:
            if not isinstance(monitor, MonitorConfig):
                raise RtConfigError("monitor", monitor, "a rt.monitors.MonitorConfig or None")
            self._loop.set_monitors(
                -1.0 if monitor.force_range_n is None else float(monitor.force_range_n),
                0 if monitor.stuck_cycles is None else int(monitor.stuck_cycles),
                -1.0 if monitor.encoder_jump_rad is None else float(monitor.encoder_jump_rad),
                float(monitor.period_s))
        self.monitor = monitor
        cpus = self.realtime.cpus
        self._loop.set_realtime(self.realtime.fifo_priority or 0, cpus[0] if cpus else -1)
        if driver is None:
            rows = np.ascontiguousarray(replay, dtype=float)
            self._loop.set_replay(rows)
        width = self._loop.record_width
        self._ri = self._rd = np.zeros((0, 0))
        self._n = 0
        self.records_i = np.zeros((0, 8), dtype=np.int64)
        self.records_d = np.zeros((0, width))
        self.recorder = TimingRecorder(1, self.period_s)

    def _attach_shm(self, drv: Any) -> None:
        from rt import shm_driver as sd
        from rt.shm import region_nbytes

        lay = drv._lay
        if lay is None:
            raise RtConfigError("driver", drv, "a started ShmDriver")
        self._block: np.ndarray | None = np.frombuffer(drv._block.buf, dtype=np.uint8)
        ns = sd.state_size(drv.nq, drv.nv)
        state_off = sd.STATE_OFFSET
        cmd_off = state_off + region_nbytes(ns)
        i_q = sd.S_ARRAYS
        idx = [sd.S_T, sd.S_SEQ, sd.S_STATUS, sd.S_CMD_SEQ, i_q, i_q + drv.nq + drv.nv + 6,
               i_q + drv.nq + 2 * drv.nv + 6, sd.C_SEQ, sd.C_FLAGS, sd.C_ARRAYS, sd.FLAG_BRAKE,
               int(drv.has_brakes)]
        self._loop.set_shm(self._block, self._block.ctypes.data, state_off, ns, cmd_off, idx,
                           drv._sent, drv._sent.ctypes.data, sd.ECHO_DEPTH, drv._cmd_seq,
                           drv._brake_flag)

    def __repr__(self) -> str:
        return f"NativeLoop(period={self.period_s * 1e3:g} ms, driver={self.driver!r})"

    def stop(self) -> None:
        """Ask the running loop to return after its current cycle."""
        self._loop.stop()

    def run(self, *, max_cycles: int | None = None, duration_s: float | None = None,
            start_ns: int | None = None, poll_s: float = 0.01) -> LoopResult:
        """Run until a limit, a stop or (with ``fault_hold_cycles``) a fault; drain the records.

        Args:
            max_cycles: Stop after this many cycles.
            duration_s: Stop after ``round(duration_s / period)`` cycles.
            start_ns: Deadline 0 on ``CLOCK_MONOTONIC`` [ns] (default: when the thread starts).
            poll_s: How often this thread drains the ring [s].

        Returns:
            A :class:`rt.loop.LoopResult` (timing summary as the Python loop's).
        """
        given = cycle_limit(self.period_s, max_cycles, duration_s)
        limit = -1 if given is None else given  # -1: the native runner's "no limit"
        width = self._loop.record_width
        cap = limit if limit > 0 else 1 << 16
        # The records go straight into arrays made before the start: nothing allocated per
        # cycle on this side either (a run without a cycle limit grows them, doubling).
        self._ri = np.zeros((cap, 8), dtype=np.int64)
        self._rd = np.zeros((cap, width))
        self._n = 0
        session_cfg = replace(self.realtime, fifo_priority=None, cpus=None)
        if self.driver is not None:
            self._attach_shm(self.driver)  # held for this run only (the block can be unmapped)
        with RealtimeSession(session_cfg) as report:
            try:
                self._loop.start(limit, int(start_ns or 0))
                while self._loop.running:
                    time.sleep(poll_s)
                    self._drain()
            finally:
                self._loop.stop()
                self._loop.join()
                if self.driver is not None:
                    self._loop.detach_shm()
                    self._block = None
            self._drain()
        self.records_i = self._ri[:self._n]
        self.records_d = self._rd[:self._n]
        self._hand_back()
        return LoopResult(int(self._loop.cycles), self._loop.stop_reason, self.faults(),
                          self._summary(max(1, self._n)), self._report(report))

    def _drain(self) -> None:
        while True:
            if self._n == len(self._ri):
                self._ri = np.concatenate([self._ri, np.zeros_like(self._ri)])
                self._rd = np.concatenate([self._rd, np.zeros_like(self._rd)])
            k = self._loop.drain(self._ri[self._n:], self._rd[self._n:])
            if k == 0:
                return
            self._n += k

    def _hand_back(self) -> None:
        """The driver carries on from the loop's last command (sequence, brake request)."""
        drv = self.driver
        if drv is not None:
            drv._cmd_seq = int(self._loop.cmd_seq)
            drv._brake_flag = int(self._loop.brake_flag)
            drv.read(drv.new_state())

    def _summary(self, capacity: int) -> dict[str, Any]:
        rec = TimingRecorder(max(1, capacity), self.period_s)
        ri = self.records_i
        for row in ri:
            rec.record(int(row[R_DEADLINE]), int(row[R_WAKE]), int(row[R_DONE]),
                       int(row[R_DEADLINE]) + self.period_ns)
        rec.add_skipped(int(ri[:, R_SKIPPED].sum()) if len(ri) else 0)
        self.recorder = rec
        out = rec.summary()
        out["dropped_records"] = int(self._loop.dropped)
        out["read_failures"] = int(self._loop.read_failures)
        return out

    def _report(self, session: RealtimeReport) -> RealtimeReport:
        rep = RealtimeReport(**{**session.as_dict()})
        rep.sched_fifo = bool(self._loop.fifo_ok)
        rep.priority = int(self.realtime.fifo_priority or 0) if rep.sched_fifo else 0
        if self.realtime.cpus:
            rep.affinity = [self.realtime.cpus[0]]
        note = str(self._loop.rt_note).strip("; ")
        if note:
            rep.messages.append(note)
        return rep

    def faults(self) -> list[FaultRecord]:
        """The faults of the last run, first first (each reason once)."""
        out = []
        for code, cycle, t, a, b in self._loop.fault_list():
            c = int(code)
            out.append(FaultRecord(FAULTS.get(c, FaultReason.DRIVER_FAULT), int(cycle), float(t),
                                   _detail(c, a, b, self.stale_cycles)))
        return out

    # -- the records --------------------------------------------------------------------------

    @property
    def tau(self) -> np.ndarray:
        """The torque written each recorded cycle (n, nv) [N·m]."""
        nv = self.controller.robot.nv
        return self.records_d[:, 2:2 + nv]

    @property
    def extra(self) -> np.ndarray:
        """The sample's extra values each cycle (shm: the arm's endpoint position (n, 3) [m])."""
        nv = self.controller.robot.nv
        return self.records_d[:, 2 + nv:]

    @property
    def state_t(self) -> np.ndarray:
        """The sample's time each recorded cycle [s]."""
        return self.records_d[:, 1]

    @property
    def periods(self) -> np.ndarray:
        """The measured period handed to the controller each cycle [s]."""
        return self.records_d[:, 0]
