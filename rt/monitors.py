"""Sensor plausibility monitors composed with the watchdog.

:class:`rt.watchdog.Watchdog` checks what any sample must satisfy (finite, fresh, arm side OK) and
what any torque must satisfy (finite, within limits). The checks here need knowledge of the
sensors and of the previous samples, so they live beside it: :class:`MonitoredWatchdog` is a
:class:`~rt.watchdog.Watchdog` whose :meth:`~MonitoredWatchdog.check_state` and
:meth:`~MonitoredWatchdog.filter_torque` run a :class:`SensorMonitor` first, then the watchdog's
own checks. It drops into :class:`rt.loop.ControlLoop` unchanged.

Declared behaviour per check (``MonitorConfig`` holds the thresholds):

==========================  =======================================================  ========
check                        detection                                                 response
==========================  =======================================================  ========
force out of range           ``|f| > force_range_n`` (the sensor's range)              latch
force spike                  ``|f − f_held| > spike_threshold_n`` that reverts within  hold
                             ``confirm_cycles``; the held (previous) wrench is given
                             to the controller meanwhile, so it never sees the spike
too many spikes              ``max_spikes`` spikes within ``spike_window_s``           latch
force step                   a jump that persists ``confirm_cycles``: accepted as      event
                             real (a payload dropped, a contact made), one record
stuck force sensor           the wrench bit-for-bit identical for ``stuck_cycles``     latch
                             new samples (a live sensor's noise changes it every
                             sample; a repeated seq is staleness, not a stuck sensor)
encoder glitch               ``|Δq − v Δt| > encoder_jump_rad · k²`` on any joint,      latch
                             k = max(1, Δt / period) (a stall's gap allows more)
                             sample; the glitched q never becomes the stop's q
actuator saturation          a torque at its limit for ``saturation_cycles`` in a row  event
                             (control continues: the controller's anti-windup holds
                             its integral)
controller stall             ``check_state`` calls more than ``stall_factor`` periods  event
                             apart on the loop's clock
==========================  =======================================================  ========

"latch" faults the watchdog (its declared stop from then on: a controlled stop, a hold and the
brakes, :mod:`rt.watchdog`); "hold" and "event" are recorded in :attr:`MonitoredWatchdog.events`
and control goes on. A long stall is also caught where it matters, on the arm side: the arm
server brakes after ``max_missed_commands`` and reports ``COMMAND_TIMEOUT``, which the watchdog
latches as a driver fault.

The hot path allocates nothing until something is recorded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from rt.clock import NS_PER_S, Clock
from rt.driver import RobotState
from rt.errors import RtConfigError
from rt.watchdog import FaultRecord, StopLaw, Watchdog, WatchdogConfig, _all_finite


class MonitorReason(str, Enum):
    """Why a monitor recorded a fault or an event (values distinct from ``FaultReason``'s)."""

    FORCE_RANGE = "force_out_of_range"
    FORCE_SPIKE = "force_spike"
    FORCE_SPIKES = "force_spikes"
    FORCE_STEP = "force_step"
    FORCE_STUCK = "force_sensor_stuck"
    ENCODER_GLITCH = "encoder_glitch"
    SATURATION = "actuator_saturation"
    STALL = "controller_stall"


class MonitorEvent(FaultRecord):
    """A non-latching observation (the loop goes on); the fields of a fault record."""


@dataclass(frozen=True)
class MonitorConfig:
    """Thresholds of the sensor monitors (None disables a check).

    Attributes:
        period_s: The control period [s] (the stall and encoder checks use it).
        force_range_n: Force sensor range [N]: beyond it a sample is implausible.
        spike_threshold_n: Force jump [N] between consecutive accepted samples held back
            until confirmed.
        confirm_cycles: Cycles a jump must persist to be accepted as real.
        max_spikes: Spikes within ``spike_window_s`` that latch a fault.
        spike_window_s: Window of the spike count [s].
        stuck_cycles: Consecutive bit-identical wrenches that mean a stuck sensor.
        encoder_jump_rad: Largest plausible ``|Δq − v Δt|`` in one sample [rad].
        saturation_cycles: Consecutive cycles at the torque limit before an event.
        stall_factor: A gap between samples of more than this many periods is a stall.
    """

    period_s: float = 1e-3
    force_range_n: float | None = 500.0  # [N]
    spike_threshold_n: float | None = 20.0  # [N]
    confirm_cycles: int = 5
    max_spikes: int = 3
    spike_window_s: float = 1.0  # [s]
    stuck_cycles: int | None = 50
    encoder_jump_rad: float | None = 0.02  # [rad]
    saturation_cycles: int | None = 200
    stall_factor: float | None = 3.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise RtConfigError("period_s", self.period_s, "a positive finite period [s]")
        for name in ("force_range_n", "spike_threshold_n", "encoder_jump_rad", "stall_factor"):
            val = getattr(self, name)
            if val is not None and not (isinstance(val, (int, float)) and math.isfinite(val)
                                        and val > 0):
                raise RtConfigError(name, val, "None or a positive finite value")
        for name in ("confirm_cycles", "max_spikes", "stuck_cycles", "saturation_cycles"):
            val = getattr(self, name)
            if val is None and name in ("stuck_cycles", "saturation_cycles"):
                continue
            if not isinstance(val, int) or val < 1:
                raise RtConfigError(name, val, "an integer >= 1 (cycles)")
        if not (math.isfinite(self.spike_window_s) and self.spike_window_s > 0):
            raise RtConfigError("spike_window_s", self.spike_window_s, "a positive duration [s]")


class MonitoredWatchdog(Watchdog):
    """A watchdog with sensor plausibility monitors in front of its own checks.

    Args:
        nq: Size of q.
        nv: Size of v and of the torque.
        config: The watchdog's limits and stop category.
        stop: The controlled stop (``controller.stop.JointStop(robot)``).
        monitor: The monitors' thresholds.
        clock: The loop's clock (for the stall check); None disables the stall check.

    Attributes:
        events: Non-latching monitor records, first first.
        spikes_rejected: Force samples held back and never given to the controller.
        saturation_limit: The actuators' present torque limit (nv,) [N·m] for the saturation
            check; the watchdog's limit at start. Lower it in place when they are derated.
    """

    def __init__(self, nq: int, nv: int, config: WatchdogConfig,
                 stop: StopLaw | None = None, monitor: MonitorConfig | None = None,
                 clock: Clock | None = None) -> None:
        super().__init__(nq, nv, config, stop)
        self.monitor = monitor if monitor is not None else MonitorConfig()
        self.clock = clock
        self.events: list[MonitorEvent] = []
        self.spikes_rejected = 0
        self.saturation_limit = self.torque_limit.copy()
        self._sat_margin = np.zeros(nv)
        self._prev_q = np.zeros(nq)
        self._prev_t = math.nan
        self._have_prev = False
        self._dq = np.zeros(nq)
        self._v_dt = np.zeros(nq)  # v Δt (nq == nv where the encoder check runs)
        self._held = np.zeros(6)  # the last accepted wrench
        self._candidate = np.zeros(6)
        self._pending = 0  # cycles a jump has persisted
        self._have_held = False
        self._last_raw = np.zeros(6)
        self._raw_equal = np.zeros(6, dtype=np.bool_)
        self._same = 0
        self._stuck_seq = -1
        self._spike_times: list[float] = []
        self._sat = 0
        self._sat_reported = False
        self._last_check_ns = -1

    def __repr__(self) -> str:
        return f"Monitored{super().__repr__()}"

    def reset(self) -> None:
        """Clear the latch, the counters and the monitors' memory (history is kept)."""
        super().reset()
        self._have_prev = self._have_held = False
        self._pending = self._same = self._sat = 0
        self._sat_reported = False
        self._spike_times.clear()
        self._last_check_ns = -1

    def begin_run(self) -> None:
        """Forget when the previous sample was checked: the first sample of a run is no stall."""
        super().begin_run()
        self._last_check_ns = -1

    def event(self, reason: MonitorReason, cycle: int, t: float, detail: str) -> None:
        """Record a non-latching observation."""
        self.events.append(MonitorEvent(reason, cycle, float(t), detail))

    # -- the sample -----------------------------------------------------------------------

    def check_state(self, state: RobotState, cycle: int) -> bool:
        """Run the monitors on ``state`` (possibly holding its wrench), then the watchdog."""
        self._q_suspect = False  # set on an encoder glitch: the watchdog then keeps its last q
        self._check_stall(state, cycle)
        if _all_finite(state.data, self._finite_state):  # q, v and the wrench
            self._check_encoders(state, cycle)
            self._check_wrench(state, cycle)
        return super().check_state(state, cycle)

    def _check_stall(self, state: RobotState, cycle: int) -> None:
        m = self.monitor
        if self.clock is None or m.stall_factor is None:
            return
        now = self.clock.now_ns()
        if self._last_check_ns >= 0:
            gap = (now - self._last_check_ns) / NS_PER_S
            if gap > m.stall_factor * m.period_s:
                self.event(MonitorReason.STALL, cycle, state.t,
                           f"{gap * 1e3:.3f} ms since the previous sample "
                           f"({gap / m.period_s:.1f} periods; limit {m.stall_factor:g})")
        self._last_check_ns = now

    def _check_encoders(self, state: RobotState, cycle: int) -> None:
        m = self.monitor
        if m.encoder_jump_rad is not None and self._have_prev and self.nq == self.nv:
            dt = state.t - self._prev_t
            if math.isfinite(dt) and dt >= 0.0:
                dq = self._dq
                with np.errstate(over="ignore", invalid="ignore"):  # huge q: inf is a glitch
                    np.subtract(state.q, self._prev_q, out=dq)
                    np.multiply(state.v, dt, out=self._v_dt)
                    dq -= self._v_dt
                np.abs(dq, out=dq)
                j = int(np.argmax(dq))
                # v Δt predicts Δq only over a short gap: after a stall of k periods the arm's
                # acceleration adds up to k² times as much, so the bound grows with it.
                gaps = max(1.0, dt / m.period_s)
                if dq[j] > m.encoder_jump_rad * gaps * gaps:
                    self._q_suspect = True
                    moved = float(state.q[j]) - float(self._prev_q[j])  # Python: inf, no warning
                    self.fault(MonitorReason.ENCODER_GLITCH, cycle, state.t,  # type: ignore[arg-type]
                               lambda: f"q[{j}] moved {moved:+.6g} rad in "
                                       f"{dt * 1e3:.3f} ms while v[{j}] = {state.v[j]:.6g} rad/s "
                                       f"(|Δq − vΔt| = {dq[j]:.6g} > {m.encoder_jump_rad:g} rad)")
        if not self._q_suspect:
            self._prev_q[:] = state.q
            self._prev_t = state.t
            self._have_prev = True

    def _check_wrench(self, state: RobotState, cycle: int) -> None:
        m = self.monitor
        w = state.wrench
        # Stuck: bit-identical new samples (a live sensor's noise changes every sample); a
        # sample read again (the same seq, a stale link) is the staleness check's business.
        if m.stuck_cycles is not None and state.seq != self._stuck_seq:
            self._stuck_seq = state.seq
            if np.equal(w, self._last_raw, out=self._raw_equal).all():
                self._same += 1
                if self._same >= m.stuck_cycles:
                    self.fault(MonitorReason.FORCE_STUCK, cycle, state.t,  # type: ignore[arg-type]
                               lambda: f"wrench identical for {self._same} samples "
                                       f"(limit {m.stuck_cycles}): f = {np.array2string(w[:3])} N")
            else:
                self._same = 0
                self._last_raw[:] = w
        f_norm = math.hypot(w[0], w[1], w[2])  # no overflow warning for huge finite values
        if m.force_range_n is not None and f_norm > m.force_range_n:
            self.fault(MonitorReason.FORCE_RANGE, cycle, state.t,  # type: ignore[arg-type]
                       lambda: f"|f| = {f_norm:.6g} N beyond the sensor range "
                               f"{m.force_range_n:g} N")
            return
        if m.spike_threshold_n is None:
            return
        if not self._have_held:
            self._held[:] = w
            self._have_held = True
            return
        jump = self._force_distance(w, self._held)
        if jump <= m.spike_threshold_n:
            if self._pending:  # the jump reverted: it was a spike
                self._spike(state, cycle)
            self._pending = 0
            self._held[:] = w
            return
        # A jump: hold the previous wrench until it persists for confirm_cycles.
        if self._pending and not self._force_distance(w, self._candidate) <= m.spike_threshold_n:
            self._spike(state, cycle)  # a different jump: the previous one was a spike
            self._pending = 0
        if self._pending == 0:
            self._candidate[:] = w
        self._pending += 1
        if self._pending >= m.confirm_cycles:
            self.event(MonitorReason.FORCE_STEP, cycle, state.t,
                       f"force step of {jump:.4g} N accepted after {self._pending} samples")
            self._pending = 0
            self._held[:] = w
            return
        self.spikes_rejected += 1
        w[:] = self._held  # the controller sees the last accepted wrench

    @staticmethod
    def _force_distance(a: np.ndarray, b: np.ndarray) -> float:
        """``|a[:3] - b[:3]|``, the distance of two forces [N], without allocating an array.

        In Python floats, which overflow to inf without numpy's RuntimeWarning.
        """
        return math.hypot(float(a[0]) - float(b[0]), float(a[1]) - float(b[1]),
                          float(a[2]) - float(b[2]))

    def _spike(self, state: RobotState, cycle: int) -> None:
        m = self.monitor
        self.event(MonitorReason.FORCE_SPIKE, cycle, state.t,
                   f"force jump of {self._pending} sample(s) rejected (|Δf| > "
                   f"{m.spike_threshold_n:g} N, reverted)")
        times = self._spike_times
        times.append(state.t)
        while times and times[0] < state.t - m.spike_window_s:
            times.pop(0)
        if len(times) >= m.max_spikes:
            self.fault(MonitorReason.FORCE_SPIKES, cycle, state.t,  # type: ignore[arg-type]
                       lambda: f"{len(times)} force spikes within {m.spike_window_s:g} s "
                               f"(limit {m.max_spikes}): force sensor implausible")

    # -- the torque -----------------------------------------------------------------------

    def filter_torque(self, tau: np.ndarray | None, state: RobotState,
                      cycle: int) -> np.ndarray:
        """Count cycles at the torque limit (an event after ``saturation_cycles``), then
        the watchdog's own torque checks."""
        n = self.monitor.saturation_cycles
        if n is not None and tau is not None and not self.faulted and tau.shape == (self.nv,):
            np.abs(tau, out=self._abs)
            self._abs -= self.saturation_limit
            np.multiply(self.saturation_limit, 1e-9, out=self._sat_margin)
            self._abs += self._sat_margin
            if float(self._abs.max()) >= 0.0:
                self._sat += 1
                if self._sat >= n and not self._sat_reported:
                    j = int(np.argmax(self._abs))
                    self.event(MonitorReason.SATURATION, cycle, state.t,
                               f"tau[{j}] at its limit ±{self.saturation_limit[j]:.6g} N·m for "
                               f"{self._sat} cycles")
                    self._sat_reported = True
            else:
                self._sat = 0
                self._sat_reported = False
        return super().filter_torque(tau, state, cycle)
