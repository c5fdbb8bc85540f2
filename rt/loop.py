"""The fixed-period control loop, written the way a C++ real-time loop is.

Schedule. Deadlines are absolute on the monotonic clock: deadline k is ``t0 + k * period`` (in
integer nanoseconds, so there is no drift however long the loop runs), computed as
``next += period`` and slept to with ``clock_nanosleep(TIMER_ABSTIME)`` (:mod:`rt.clock`), with an
optional busy-wait for the last stretch. A loop that scheduled from its wake-up time
(``next = now + period``) would drift by the wake-up latency every cycle.

Overruns. A cycle that finishes after the next deadline has missed it; the declared policy says what
happens next:

- ``OverrunPolicy.SKIP`` (ros2_control's choice): jump to the first deadline of the grid after the
  current time; the periods jumped over are counted as skipped. The loop stays on the grid and its
  rate, and never runs cycles back to back.
- ``OverrunPolicy.CATCH_UP``: keep every deadline; the cycles that are late run back to back until
  the loop is on time again. The cycle count then matches the elapsed time exactly.

Cycle. ``sleep until deadline -> read state -> watchdog check -> callback(state, period) ->
watchdog filter -> write torque (and the stop's brake request, when it changes) -> record
timing``. The callback receives the state and the
*measured* period (the time between this cycle's wake-up and the previous one's [s], 0 on the
first cycle, as libfranka's ``Duration``) and returns a :class:`Torques` (which can say
``motion_finished``) or a bare torque array. The loop itself does no control maths.

The external-loop form, :meth:`ControlLoop.read_once` / :meth:`ControlLoop.write_once`, runs the
same read/check/filter/write path without any timing, for tests and benchmarks that step the loop
themselves.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from rt.clock import NS_PER_S, Clock, MonotonicClock
from rt.driver import Driver, RobotState
from rt.errors import LoopAbortedError, RtConfigError
from rt.realtime import RealtimeConfig, RealtimeReport, RealtimeSession
from rt.timing import TimingRecorder
from rt.watchdog import FaultReason, FaultRecord, Watchdog


class OverrunPolicy(str, Enum):
    """What the schedule does after a cycle that finished past the next deadline."""

    SKIP = "skip"
    CATCH_UP = "catch_up"


class Torques:
    """A torque command that can say the motion is finished (libfranka's ``Torques``).

    Keep one per loop and fill ``tau`` in place: a callback that builds a new one every cycle
    allocates in the hot path.

    Args:
        tau: Joint torques (nv,) [N·m] (copied into the command's buffer), or an int nv for a
            zero command.
        motion_finished: True to end the loop after this command has been written.
    """

    __slots__ = ("motion_finished", "tau")

    def __init__(self, tau: np.ndarray | int, motion_finished: bool = False) -> None:
        self.tau = np.zeros(tau) if isinstance(tau, int) else np.array(tau, dtype=float)
        self.motion_finished = bool(motion_finished)

    def __repr__(self) -> str:
        return (f"Torques(tau={np.array2string(self.tau, precision=4)} N·m, "
                f"motion_finished={self.motion_finished})")


Callback = Callable[[RobotState, float], "Torques | np.ndarray"]
"""``callback(state, period_s)`` returns the command of the cycle."""


class PeriodicSchedule:
    """The deadlines of a fixed-period loop, with the overrun policy; no sleeping, no clock.

    Args:
        period_ns: The period [ns].
        policy: The overrun policy.

    Attributes:
        t0_ns: The first deadline [ns] (set by :meth:`start`).
        index: The deadline index n of the current deadline ``t0 + n * period``.
    """

    def __init__(self, period_ns: int, policy: OverrunPolicy | str = OverrunPolicy.SKIP) -> None:
        if not isinstance(period_ns, int) or period_ns <= 0:
            raise RtConfigError("period_ns", period_ns, "a positive integer [ns]")
        try:
            self.policy = OverrunPolicy(policy)
        except ValueError:
            raise RtConfigError("overrun_policy", policy,
                                f"one of {[p.value for p in OverrunPolicy]}") from None
        self.period_ns = period_ns
        self.t0_ns = 0
        self.index = 0

    def __repr__(self) -> str:
        return (f"PeriodicSchedule(period={self.period_ns} ns, policy={self.policy.value}, "
                f"index={self.index})")

    def start(self, t0_ns: int) -> None:
        """Put deadline 0 at ``t0_ns``."""
        self.t0_ns = int(t0_ns)
        self.index = 0

    @property
    def deadline_ns(self) -> int:
        """The current deadline ``t0 + index * period`` [ns]."""
        return self.t0_ns + self.index * self.period_ns

    @property
    def next_deadline_ns(self) -> int:
        """The deadline after the current one [ns], before any skipping."""
        return self.deadline_ns + self.period_ns

    def advance(self, now_ns: int) -> int:
        """Move to the next deadline given the time the cycle finished; return periods skipped.

        SKIP: the first deadline on the grid ``t0 + n * period`` at or after ``now_ns`` (a cycle
        that ends exactly on the next deadline is on time). CATCH_UP: always the next deadline.

        Args:
            now_ns: When the cycle finished [ns].
        """
        self.index += 1
        if self.policy is OverrunPolicy.SKIP:
            late = now_ns - self.deadline_ns
            if late > 0:
                skip = -(-late // self.period_ns)  # ceil
                self.index += skip
                return skip
        return 0


@dataclass
class LoopResult:
    """The outcome of :meth:`ControlLoop.run`.

    Attributes:
        cycles: Cycles run.
        stop_reason: ``"motion_finished"``, ``"max_cycles"``, ``"stopped"`` or ``"fault"`` (the
            safe torque was held for ``fault_hold_cycles`` after a fault). A run that went on to
            its end in the stop says ``"max_cycles"`` and lists its faults.
        faults: Fault records (first first).
        timing: ``TimingRecorder.summary()``.
        realtime: What the real-time settings achieved.
    """

    cycles: int
    stop_reason: str
    faults: list[FaultRecord]
    timing: dict[str, Any]
    realtime: RealtimeReport = field(default_factory=RealtimeReport)


def cycle_limit(period_s: float, max_cycles: int | None, duration_s: float | None) -> int | None:
    """The number of cycles a run may take: ``max_cycles`` and ``round(duration_s / period)``,
    the smaller of those given; ``None`` without either.

    Raises:
        RtConfigError: a limit given is not positive.
    """
    limit = None
    if duration_s is not None:
        if not (np.isfinite(duration_s) and duration_s > 0):
            raise RtConfigError("duration_s", duration_s, "a positive finite duration [s]")
        limit = max(1, round(duration_s / period_s))
    if max_cycles is not None:
        if max_cycles < 1:
            raise RtConfigError("max_cycles", max_cycles, "an integer >= 1")
        limit = max_cycles if limit is None else min(limit, max_cycles)
    return limit


class ControlLoop:
    """Runs a callback at a fixed period against a driver, behind a watchdog.

    Args:
        driver: The link to the arm, already started (use the driver as a context manager).
        period_s: The control period [s].
        watchdog: The watchdog; None runs without one (torques are then written unchecked, for
            benchmarks of the bare loop only).
        clock: The clock and absolute sleep (default: :class:`rt.clock.MonotonicClock`); inject a
            :class:`rt.clock.FakeClock` to check the schedule exactly.
        overrun_policy: ``"skip"`` or ``"catch_up"``.
        realtime: Real-time settings applied while :meth:`run` runs (default: gc frozen only).
        recorder: Timing records (default: preallocated for ``record_capacity`` cycles).
        record_capacity: Cycles kept by the default recorder.
        fault_hold_cycles: After a fault, cycles of safe torque written before :meth:`run`
            returns; None keeps running the stop until the end of the run.
        raise_on_fault: Raise :class:`rt.errors.LoopAbortedError` (carrying the fault records and
            the timing summary) when a run ends on a fault, instead of returning.

    Raises:
        RtConfigError: On an invalid period, policy or size.
    """

    def __init__(self, driver: Driver, period_s: float, *, watchdog: Watchdog | None = None,
                 clock: Clock | None = None, overrun_policy: OverrunPolicy | str = "skip",
                 realtime: RealtimeConfig | None = None, recorder: TimingRecorder | None = None,
                 record_capacity: int = 600_000, fault_hold_cycles: int | None = None,
                 raise_on_fault: bool = False) -> None:
        if not (isinstance(period_s, (int, float)) and np.isfinite(period_s) and period_s > 0):
            raise RtConfigError("period_s", period_s, "a positive finite period [s]")
        period_ns = round(period_s * NS_PER_S)
        if period_ns < 1000:
            raise RtConfigError("period_s", period_s, "a period of at least 1 µs")
        if fault_hold_cycles is not None and fault_hold_cycles < 0:
            raise RtConfigError("fault_hold_cycles", fault_hold_cycles, "None or >= 0")
        if watchdog is not None and (watchdog.nq, watchdog.nv) != (driver.nq, driver.nv):
            raise RtConfigError("watchdog", (watchdog.nq, watchdog.nv),
                                f"sizes matching the driver's (nq, nv) = ({driver.nq}, "
                                f"{driver.nv})")
        self.driver = driver
        self.period_s = period_ns / NS_PER_S
        self.period_ns = period_ns
        self.watchdog = watchdog
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.schedule = PeriodicSchedule(period_ns, overrun_policy)
        self.realtime = realtime if realtime is not None else RealtimeConfig()
        self.recorder = recorder if recorder is not None else TimingRecorder(
            record_capacity, self.period_s)
        self.fault_hold_cycles = fault_hold_cycles
        self.raise_on_fault = raise_on_fault
        self.state = driver.new_state()
        self.cycle = 0
        self.state_ok = False
        self._zero = np.zeros(driver.nv)
        self._stop = False
        self._brake_sent = False
        if watchdog is not None:
            watchdog.brakes_available = bool(driver.has_brakes)

    def __repr__(self) -> str:
        return (f"ControlLoop(period={self.period_s * 1e3:g} ms, "
                f"overrun={self.schedule.policy.value}, driver={self.driver!r}, "
                f"watchdog={self.watchdog!r})")

    @staticmethod
    def native(controller: Any, period_s: float, driver: Any = None, **kwargs: Any) -> Any:
        """The native loop runner instead of this Python loop: :class:`rt.native_loop.NativeLoop`.

        The fixed-period loop in a native thread (no GIL per cycle) running ``controller``'s
        native cycle (``backend="native"``) against ``driver`` (a started
        :class:`rt.shm_driver.ShmDriver`) behind the native watchdog checks; ``run(duration_s=
        ..., max_cycles=...)`` returns a :class:`LoopResult` as :meth:`run` does. This Python
        loop stays for Python callbacks and the full watchdog (stop categories 1 and 2, the
        monitors). Keyword arguments: :class:`rt.native_loop.NativeLoop`'s.
        """
        from rt.native_loop import NativeLoop

        return NativeLoop(controller, period_s, driver, **kwargs)

    def stop(self) -> None:
        """Ask :meth:`run` to return after the current cycle (safe to call from the callback)."""
        self._stop = True

    # -- external-loop form ----------------------------------------------------------------

    def read_once(self) -> RobotState:
        """Read the newest sample into :attr:`state` and check it.

        Sets :attr:`state_ok` (the controller may run on :attr:`state`: the watchdog has not
        faulted, and there is a sample). A read that fails leaves the previous sample in place;
        the controller runs on it and the watchdog counts its repeated sequence number against
        ``stale_cycles``.
        """
        self.driver.read(self.state)
        wd = self.watchdog
        have_sample = self.state.seq >= 0
        if wd is None:
            self.state_ok = have_sample
        else:
            self.state_ok = wd.check_state(self.state, self.cycle) and have_sample
        return self.state

    def write_once(self, command: Torques | np.ndarray | None) -> np.ndarray:
        """Filter a command through the watchdog and write it; advance the cycle counter.

        Args:
            command: The controller's command, or None for "no valid command this cycle" (the
                watchdog's safe torque is then written, or zero torque without a watchdog).

        Returns:
            The torque written (nv,) [N·m].
        """
        tau = command.tau if isinstance(command, Torques) else command
        wd = self.watchdog
        if wd is not None:
            out = wd.filter_torque(tau, self.state, self.cycle)
        else:
            out = tau if tau is not None else self._zero
        if wd is not None and wd.brake_request != self._brake_sent:
            self.driver.set_brake(wd.brake_request)  # before the write: it goes with it
            self._brake_sent = wd.brake_request
        self.driver.write(out)
        self.cycle += 1
        return out

    # -- fixed-period form -----------------------------------------------------------------

    def run(self, callback: Callback, *, max_cycles: int | None = None,
            duration_s: float | None = None,
            start_ns: int | Callable[[int], int] | None = None) -> LoopResult:
        """Run ``callback`` every period until it says finished, a limit, a stop or a fault.

        Args:
            callback: ``callback(state, period_s) -> Torques | ndarray``.
            max_cycles: Stop after this many cycles.
            duration_s: Stop after ``round(duration_s / period)`` cycles.
            start_ns: Deadline 0 on the loop's clock [ns], or a function of the clock's time
                returning it (called once the real-time settings are in force, since
                ``mlockall`` and the gc freeze can take tens of milliseconds); default: the
                clock's time at start. Used to put the loop at a chosen phase of another
                periodic process.

        Returns:
            The :class:`LoopResult`. The timing records are reset at the start of each run; the
            watchdog is not (a latched fault stays latched until ``watchdog.reset()``).

        Raises:
            RtConfigError: If a limit is given and is not positive.
            LoopAbortedError: If ``raise_on_fault`` and any fault was recorded.
        """
        limit = cycle_limit(self.period_s, max_cycles, duration_s)
        self._stop = False
        self.recorder.reset()  # the records and the summary are those of this run
        with RealtimeSession(self.realtime) as rt_report:
            reason, cycles = self._run(callback, limit, start_ns)
        faults = list(self.watchdog.faults) if self.watchdog is not None else []
        result = LoopResult(cycles, reason, faults, self.recorder.summary(), rt_report)
        if faults and self.raise_on_fault:
            first = faults[0]
            raise LoopAbortedError(
                f"control loop stopped on a fault: {first.reason.value}: {first.detail}",
                faults, result.timing)
        return result

    def _run(self, callback: Callback, limit: int | None,
             start_ns: int | Callable[[int], int] | None) -> tuple[str, int]:
        clock = self.clock
        sched = self.schedule
        rec = self.recorder
        wd = self.watchdog
        hold = self.fault_hold_cycles
        fault_cycles = 0
        cycles = 0
        prev_wake = -1
        now = clock.now_ns()
        if start_ns is None:
            sched.start(now)
        elif callable(start_ns):
            sched.start(int(start_ns(now)))
        else:
            sched.start(int(start_ns))
        if wd is not None:
            wd.begin_run()
        while True:
            deadline = sched.deadline_ns
            clock.sleep_until_ns(deadline)
            wake = clock.now_ns()
            period = 0.0 if prev_wake < 0 else (wake - prev_wake) / NS_PER_S
            prev_wake = wake
            state = self.read_once()
            command: Torques | np.ndarray | None = None
            finished = False
            if self.state_ok:
                try:
                    command = callback(state, period)
                except Exception as exc:
                    command = None
                    if wd is None:
                        raise
                    wd.fault(FaultReason.CALLBACK_ERROR, self.cycle, state.t,
                             f"{type(exc).__name__}: {exc}")
                else:
                    if isinstance(command, Torques):
                        finished = command.motion_finished
            self.write_once(command)
            done = clock.now_ns()
            rec.record(deadline, wake, done, sched.next_deadline_ns)
            cycles += 1
            if wd is not None:
                wd.note_deadline_misses(rec.consecutive_misses, self.cycle - 1, state.t)
                if wd.faulted:
                    if hold is not None and fault_cycles >= hold:
                        return "fault", cycles
                    fault_cycles += 1
            if finished:
                return "motion_finished", cycles
            if limit is not None and cycles >= limit:
                return "max_cycles", cycles
            if self._stop:
                return "stopped", cycles
            skipped = sched.advance(done)
            if skipped:
                rec.add_skipped(skipped)
