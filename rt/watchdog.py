"""The watchdog: detect what must not reach the arm and stop the arm the declared way.

It watches, every cycle:

- the sensor sample: a sequence number that has not advanced for more than ``stale_cycles``
  cycles, any NaN or infinite value in q, v or the wrench, a fault reported by the arm side;
- the controller's torque: NaN or infinite values, any joint beyond its torque limit;
- the loop's timing: more than ``max_consecutive_misses`` deadline misses in a row;
- the controller itself: an exception raised by the callback.

The first fault latches the watchdog: from then on the controller's output is ignored and the
declared stop (IEC 60204-1 stop categories, :mod:`controller.stop`) is written instead, until
:meth:`Watchdog.reset`:

- **category 1** (default): a controlled stop (:class:`controller.stop.JointStop`: decelerate to
  rest within a bounded time and torque, then hold the stopped configuration with a joint PID
  about it plus the model's gravity, its integral bounded), then, once the arm has been at rest
  for ``rest_time_s``, the brakes are requested and, when the arm reports them engaged, the
  torque is removed. An arm without brakes is held with power on (category 2), as the stop's
  report says;
- **category 2**: the controlled stop and the hold, power kept;
- **category 0**: brakes at once and zero torque. Used whatever the configured category for the
  faults after which nothing can be computed from the arm's state (``uncontrolled_reasons``:
  non-finite or stale state, a callback error, an arm-side fault, repeated deadline misses); a
  controlled stop escalates to it when such a fault follows the latch. An arm without brakes
  gets the hold about the last trusted configuration instead (falling is not a stop).

Where the current sample cannot be trusted (non-finite, stale, an encoder glitch) the hold writes
the model's gravity at the stop reference plus its frozen integral, with no feedback on values
that are not there. The written torque is clipped to the torque limits, and if it is not finite
(a broken model) zero torque is written: no NaN ever leaves :meth:`Watchdog.filter_torque`.

Every fault is recorded once, with its reason, cycle, time and a detail naming the value at fault.
The hot path allocates nothing until a fault is recorded.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Protocol

import numpy as np

from controller.errors import InvalidValueError
from controller.stop import StopCategory, stop_category
from rt.driver import DriverStatus, RobotState
from rt.errors import RtConfigError


class StopLaw(Protocol):
    """The controlled stop the watchdog runs (:class:`controller.stop.JointStop`)."""

    @property
    def stopped(self) -> bool:
        """True once the stop's reference is at rest."""
        ...

    def start(self, q: np.ndarray, v: np.ndarray, tau_static: np.ndarray | None = None) -> None:
        """Begin the stop at (q, v); ``tau_static``: the static torque carried before."""
        ...

    def torque(self, q: np.ndarray, v: np.ndarray, dt: float, out: np.ndarray) -> np.ndarray:
        """The stop torque at a trusted sample, advancing by ``dt``."""
        ...

    def hold_torque(self, dt: float, out: np.ndarray) -> np.ndarray:
        """The stop torque without a trusted sample, advancing by ``dt``."""
        ...


class StopPhase(str, Enum):
    """Where the stop sequence is."""

    RUNNING = "running"  # no fault: the controller's torque is written
    STOPPING = "stopping"  # the controlled stop's deceleration
    HOLDING = "holding"  # at the stopped configuration, power on
    BRAKING = "braking"  # brakes requested, still holding with power
    BRAKED = "braked"  # brakes engaged, torque removed


#: Time constant of the static-load estimate (the low-pass of the written torque that starts the
#: stop's integral bumpless) [s]: long against the controller's noise and transients, short
#: against a payload change.
STATIC_LOAD_TIME_S = 0.2

#: The faults after which the arm's state cannot be used for a controlled stop: category 0.
#: Also when such a fault comes while a controlled stop runs: the stop escalates to category 0
#: (a hold cannot be computed from samples that stopped coming, nor at a rate the loop misses).
UNCONTROLLED_REASONS = frozenset({"nonfinite_state", "stale_state", "callback_error",
                                  "driver_fault", "deadline_misses"})


class FaultReason(str, Enum):
    """Why the watchdog faulted."""

    STALE_STATE = "stale_state"
    NONFINITE_STATE = "nonfinite_state"
    NONFINITE_TORQUE = "nonfinite_torque"
    TORQUE_LIMIT = "torque_limit"
    DEADLINE_MISSES = "deadline_misses"
    DRIVER_FAULT = "driver_fault"
    CALLBACK_ERROR = "callback_error"


@dataclass(frozen=True)
class FaultRecord:
    """One fault.

    Attributes:
        reason: The kind of fault (a :class:`FaultReason`, or a ``rt.monitors.MonitorReason``
            for the monitors' records).
        cycle: The loop cycle at which it was detected.
        t: The arm's timestamp of the last sample [s].
        detail: What was at fault, with its value.
    """

    reason: Enum
    cycle: int
    t: float
    detail: str

    def as_dict(self) -> dict[str, Any]:
        """The record as JSON-ready values."""
        return {"reason": self.reason.value, "cycle": self.cycle, "t": self.t,
                "detail": self.detail}


def _positive_vector(name: str, value: float | np.ndarray | list[float], nv: int,
                     allow_zero: bool) -> np.ndarray:
    arr = np.array(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(nv, float(arr[0]))
    if arr.shape != (nv,):
        raise RtConfigError(name, value, f"a scalar or a vector of {nv} values")
    ok = np.all(np.isfinite(arr)) and (np.all(arr >= 0.0) if allow_zero else np.all(arr > 0.0))
    if not ok:
        raise RtConfigError(name, value, "finite and " + ("non-negative" if allow_zero
                                                          else "positive") + " values")
    return arr


def _all_finite(arr: np.ndarray, scratch: np.ndarray) -> bool:
    """True iff every value of ``arr`` is finite; allocates nothing (``scratch``: a bool array
    of ``arr``'s shape).

    One dot product is finite iff every value is, or it overflowed: then check exactly.
    ``np.vdot`` overflows to inf without a RuntimeWarning (a ``sum`` would warn).
    """
    return math.isfinite(np.vdot(arr, arr)) or bool(np.isfinite(arr, out=scratch).all())


def _status_name(status: int) -> str:
    """The name of a :class:`DriverStatus` code, or ``unknown status N``."""
    try:
        return DriverStatus(status).name
    except ValueError:
        return f"unknown status {status}"


@dataclass(frozen=True)
class WatchdogConfig:
    """Limits and the declared stop.

    Attributes:
        torque_limit: Per-joint torque limit [N·m] (scalar or (nv,)); the controller's torque
            beyond it is a fault.
        stale_cycles: Consecutive cycles a sequence number may stay unchanged before a fault
            (1: it must advance every cycle, as with a lock-step driver; a free-running arm at
            the loop's rate repeats a sample now and then).
        max_consecutive_misses: Deadline misses in a row before a fault (0 disables the check).
        stop_category: The stop after a fault (IEC 60204-1): 0, 1 (default) or 2.
        uncontrolled_reasons: Fault reasons (values) that take category 0 whatever
            ``stop_category`` says.
        rest_velocity: Joint speed under which the arm counts as at rest [rad/s].
        rest_time_s: Time at rest before category 1 requests the brakes [s].
        brake_timeout_s: Time the brakes may take to report engaged before the stop keeps
            holding with power and records that they did not [s].
    """

    torque_limit: float | np.ndarray | list[float]
    stale_cycles: int = 10
    max_consecutive_misses: int = 5
    stop_category: StopCategory | int = StopCategory.CONTROLLED_THEN_BRAKE
    uncontrolled_reasons: frozenset[str] = UNCONTROLLED_REASONS
    rest_velocity: float = 0.01  # [rad/s]
    rest_time_s: float = 0.1  # [s]
    brake_timeout_s: float = 0.5  # [s]

    def __post_init__(self) -> None:
        if not isinstance(self.stale_cycles, int) or self.stale_cycles < 1:
            raise RtConfigError("stale_cycles", self.stale_cycles, "an integer >= 1 (cycles)")
        if not isinstance(self.max_consecutive_misses, int) or self.max_consecutive_misses < 0:
            raise RtConfigError("max_consecutive_misses", self.max_consecutive_misses,
                                "an integer >= 0 (0 disables the check)")
        try:
            object.__setattr__(self, "stop_category", stop_category(self.stop_category))
        except InvalidValueError as exc:
            raise RtConfigError("stop_category", self.stop_category, exc.valid) from None
        object.__setattr__(self, "uncontrolled_reasons", frozenset(
            getattr(r, "value", r) for r in self.uncontrolled_reasons))
        for name in ("rest_velocity", "rest_time_s", "brake_timeout_s"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise RtConfigError(name, val, "a positive finite value")


@dataclass
class _Counters:
    last_seq: int = -1
    last_cycle: int = -1
    unchanged: int = 0
    have_good_q: bool = False
    faults: list[FaultRecord] = field(default_factory=list)


class Watchdog:
    """Checks states, torques and timing; latches into the declared stop on the first fault.

    Args:
        nq: Size of q.
        nv: Size of v and of the torque.
        config: Limits and the stop category.
        stop: The controlled stop (``controller.stop.JointStop(robot)``); required for stop
            categories 1 and 2, and used by category 0 on an arm without brakes.

    Attributes:
        brakes_available: Whether the arm has brakes (set by :class:`rt.loop.ControlLoop` from
            its driver's ``has_brakes``).
        brake_request: The brake request of the stop (the loop sends it to the driver).
        phase: Where the stop sequence is (:class:`StopPhase`).
        category: The stop category in force since the latch (None while running).
        stop_events: ``(t [s], what)`` of the stop sequence, first first.

    Raises:
        RtConfigError: On invalid limits, or a controlled stop category without a stop law.
    """

    def __init__(self, nq: int, nv: int, config: WatchdogConfig,
                 stop: StopLaw | None = None) -> None:
        self.nq = int(nq)
        self.nv = int(nv)
        self.config = config
        self.torque_limit = _positive_vector("torque_limit", config.torque_limit, self.nv,
                                             allow_zero=False)
        self.torque_limit.flags.writeable = False
        self._neg_limit = -self.torque_limit
        if config.stop_category is not StopCategory.UNCONTROLLED and stop is None:
            raise RtConfigError("stop", None, "a controlled stop (stop=controller.stop."
                                f"JointStop(robot)) for stop category {int(config.stop_category)}"
                                " (or choose stop_category=0: brakes, zero torque)")
        self.stop = stop
        self.brakes_available = False
        self.brake_request = False
        self.phase = StopPhase.RUNNING
        self.category: StopCategory | None = None
        self.stop_events: list[tuple[float, str]] = []
        self._t_prev = math.nan
        self._t_phase = 0.0  # [s] arm time at which the phase began
        self._rest_since = math.nan
        self._brakes_failed = False
        self._power_hold_noted = False
        self._tau = np.zeros(self.nv)
        self._tau_static = np.zeros(self.nv)  # low-pass of the written torque: the static load
        self._have_static = False
        self._t_static = math.nan  # arm time of the last update of the estimate [s]
        self._tau_ro = self._tau.view()
        self._tau_ro.flags.writeable = False
        self._abs = np.zeros(self.nv)
        self._excess = np.zeros(self.nv)
        self._finite_tau = np.zeros(self.nv, dtype=np.bool_)
        self._finite_state = np.zeros(self.nq + self.nv + 6, dtype=np.bool_)
        self._q_good = np.zeros(self.nq)
        self._v_good = np.zeros(self.nv)
        self._state_trusted = False
        # Set by a subclass's check before check_state when the sample's q is implausible (an
        # encoder glitch): the sample then neither becomes the stop's q nor is trusted.
        self._q_suspect = False
        self._c = _Counters()
        self._reasons: set[Enum] = set()  # the reasons in the fault history
        self.faulted = False

    def __repr__(self) -> str:
        return (f"Watchdog(stop_category={int(self.config.stop_category)}, "
                f"torque_limit={np.array2string(self.torque_limit, precision=3)} N·m, "
                f"stale_cycles={self.config.stale_cycles}, "
                f"max_consecutive_misses={self.config.max_consecutive_misses}, "
                f"faulted={self.faulted}, phase={self.phase.value})")

    @property
    def faults(self) -> list[FaultRecord]:
        """The recorded faults, first first."""
        return self._c.faults

    @property
    def first_fault(self) -> FaultRecord | None:
        """The fault that latched the stop, or None."""
        return self._c.faults[0] if self._c.faults else None

    def begin_run(self) -> None:
        """A run of the loop starts: checks that measure time between samples start afresh.

        :class:`~rt.loop.ControlLoop` calls it when it puts deadline 0, so that a read before the
        run, or the real-time set-up, is not taken for a stalled loop. Nothing else is cleared.
        """

    def reset(self) -> None:
        """Clear the latch, the counters and the stop; release the brake request (the fault
        history is kept)."""
        faults = self._c.faults
        self._c = _Counters(faults=faults)
        self._state_trusted = False
        self.faulted = False
        self.phase = StopPhase.RUNNING
        self.category = None
        self.brake_request = False
        self._brakes_failed = self._power_hold_noted = False
        self._t_prev = math.nan
        self._have_static = False

    def fault(self, reason: FaultReason, cycle: int, t: float,
              detail: str | Callable[[], str]) -> None:
        """Record a fault and latch the stop (only the first of each reason while latched
        is recorded, so that a persistent condition does not grow the list every cycle).

        ``detail`` is the record's text, or a function returning it: the function is called only
        when the record is added, so a condition that persists while latched formats nothing.
        """
        if self.faulted and reason in self._reasons:
            return
        text = detail if isinstance(detail, str) else detail()
        self._c.faults.append(FaultRecord(reason, cycle, float(t), text))
        self._reasons.add(reason)
        self.faulted = True
        if (self.category is not None and self.category is not StopCategory.UNCONTROLLED
                and self.brakes_available and reason.value in self.config.uncontrolled_reasons):
            # The controlled stop can no longer be trusted to hold: brakes, zero torque.
            self.category = StopCategory.UNCONTROLLED
            self._enter(StopPhase.BRAKING, t, f"escalated to category 0 ({reason.value}): "
                                              "brakes, zero torque")

    # -- the sample -----------------------------------------------------------------------

    def check_state(self, state: RobotState, cycle: int) -> bool:
        """Check a sample; return True if the controller may use it.

        A sample is usable if it is finite, not stale, the arm side reports no fault and the
        watchdog has not faulted.
        """
        c = self._c
        d = state.data
        finite = _all_finite(d, self._finite_state) and math.isfinite(state.t)
        usable = finite and not self._q_suspect
        if usable:
            self._q_good[:] = state.q
            self._v_good[:] = state.v
            c.have_good_q = True
        elif not finite:
            self.fault(FaultReason.NONFINITE_STATE, cycle, state.t,
                       lambda: self._nonfinite_detail(state))
        if state.seq == c.last_seq:
            if cycle != c.last_cycle:  # a re-read within the same cycle is not staleness
                c.unchanged += 1
            if c.unchanged >= self.config.stale_cycles:
                self.fault(FaultReason.STALE_STATE, cycle, state.t,
                           lambda: f"sequence number stuck at {state.seq} for {c.unchanged} "
                                   f"cycles (limit {self.config.stale_cycles})")
        else:
            c.unchanged = 0
            c.last_seq = state.seq
        c.last_cycle = cycle
        if state.status != DriverStatus.OK:
            self.fault(FaultReason.DRIVER_FAULT, cycle, state.t,
                       lambda: f"arm side reports {_status_name(state.status)}")
        # Trusted for the stop's feedback: finite, plausible and fresh.
        self._state_trusted = usable and c.unchanged == 0
        return not self.faulted

    @staticmethod
    def _nonfinite_detail(state: RobotState) -> str:
        parts = []
        for name in ("q", "v", "wrench"):
            arr = getattr(state, name)
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                parts.append(f"{name}[{', '.join(map(str, bad))}] = "
                             f"{np.array2string(arr[bad])}")
        if not math.isfinite(state.t):
            parts.append(f"t = {state.t}")
        return "non-finite " + "; ".join(parts)

    def note_deadline_misses(self, consecutive: int, cycle: int, t: float) -> None:
        """Fault if ``consecutive`` deadline misses in a row exceed the limit."""
        limit = self.config.max_consecutive_misses
        if limit and consecutive >= limit:
            self.fault(FaultReason.DEADLINE_MISSES, cycle, t,
                       lambda: f"{consecutive} consecutive deadline misses (limit {limit})")

    # -- the torque -----------------------------------------------------------------------

    def filter_torque(self, tau: np.ndarray | None, state: RobotState,
                      cycle: int) -> np.ndarray:
        """Return the torque to write: the controller's if it is valid, else the safe torque.

        Args:
            tau: The controller's torque (nv,) [N·m], or None when the controller was not run.
            state: The cycle's sample (for the stop).
            cycle: The loop cycle (for fault records).

        Returns:
            A read-only view of the watchdog's torque buffer (nv,) [N·m], always finite and
            within the torque limits.
        """
        if tau is not None and not self.faulted:
            if tau.shape != (self.nv,):
                self.fault(FaultReason.NONFINITE_TORQUE, cycle, state.t,
                           f"torque of shape {tau.shape}, expected ({self.nv},)")
            elif not _all_finite(tau, self._finite_tau):
                bad = np.flatnonzero(~np.isfinite(tau))
                self.fault(FaultReason.NONFINITE_TORQUE, cycle, state.t,
                           f"non-finite torque tau[{', '.join(map(str, bad))}] = "
                           f"{np.array2string(tau[bad])} N·m")
            else:
                np.abs(tau, out=self._abs)
                np.subtract(self._abs, self.torque_limit, out=self._excess)
                if np.maximum.reduce(self._excess) > 0.0:
                    j = int(np.argmax(self._excess))
                    self.fault(FaultReason.TORQUE_LIMIT, cycle, state.t,
                               f"tau[{j}] = {tau[j]:.6g} N·m beyond its limit "
                               f"±{self.torque_limit[j]:.6g} N·m")
                else:
                    self._tau[:] = tau
                    self._low_pass(tau, state.t)
                    return self._tau_ro
        self.safe_torque(state)
        return self._tau_ro

    def _low_pass(self, tau: np.ndarray, t: float) -> None:
        """The static load estimate: the written torque through a first-order low-pass of
        time constant :data:`STATIC_LOAD_TIME_S` on the arm's clock (no allocation)."""
        dt = t - self._t_static
        self._t_static = t
        if not self._have_static:
            self._tau_static[:] = tau
            self._have_static = True
            return
        if not dt > 0.0:  # a repeated sample (or the first): no time has passed
            return
        np.subtract(tau, self._tau_static, out=self._abs)
        self._abs *= dt / (STATIC_LOAD_TIME_S + dt)
        self._tau_static += self._abs

    def safe_torque(self, state: RobotState) -> np.ndarray:
        """Advance the declared stop by one cycle; its torque into the output buffer (a
        read-only view is returned) and the brake request into :attr:`brake_request`."""
        out = self._tau
        t = state.t
        dt = t - self._t_prev if math.isfinite(t) and math.isfinite(self._t_prev) else 0.0
        dt = min(max(dt, 0.0), 0.05)  # a stale or reordered sample does not advance the stop
        if math.isfinite(t):
            self._t_prev = t
        if self.phase is StopPhase.RUNNING:
            self._begin_stop(t)
        if self.category is StopCategory.UNCONTROLLED and self.brakes_available:
            self.brake_request = True
            out[:] = 0.0
            if self.phase is not StopPhase.BRAKED and state.brake_engaged:
                self._enter(StopPhase.BRAKED, t, "brakes engaged")
            return self._tau_ro
        if self.stop is None or not self._c.have_good_q:
            out[:] = 0.0  # category 0 on an arm without brakes and no stop law: nothing else
            return self._tau_ro
        if self.phase is StopPhase.BRAKING and state.brake_engaged:
            self._enter(StopPhase.BRAKED, t, "brakes engaged: torque removed")
        if self.phase is StopPhase.BRAKED:
            if state.brake_engaged:
                out[:] = 0.0
                return self._tau_ro
            # The brakes let go (or never held): hold with power again, from where the arm is.
            self.brake_request = False
            self._restart_hold(t, "brakes released: holding with power")
        if self._state_trusted:
            self.stop.torque(state.q, state.v, dt, out)
        else:
            self.stop.hold_torque(dt, out)
        np.clip(out, self._neg_limit, self.torque_limit, out=out)
        if not np.isfinite(out, out=self._finite_tau).all():
            out[:] = 0.0  # a broken model: never a NaN
        self._sequence(state, t)
        return self._tau_ro

    def _begin_stop(self, t: float) -> None:
        """At the latch: choose the category from the first fault, start the stop law."""
        first = self.first_fault
        reason = first.reason.value if first is not None else ""
        cat = StopCategory(self.config.stop_category)
        if reason in self.config.uncontrolled_reasons:
            cat = StopCategory.UNCONTROLLED
        self.category = cat
        self._rest_since = math.nan
        if cat is StopCategory.UNCONTROLLED and self.brakes_available:
            self._enter(StopPhase.BRAKING, t, f"category 0 ({reason}): brakes, zero torque")
            return
        if self.stop is None or not self._c.have_good_q:
            self._enter(StopPhase.BRAKING, t, "no brakes and no stop law: zero torque")
            return
        note = "" if cat is not StopCategory.UNCONTROLLED else (
            f"category 0 ({reason}) without brakes: controlled stop and hold instead; ")
        # The last trusted sample: the state the stop starts from, moving or not.
        self.stop.start(self._q_good, self._v_good, self._tau_static if self._have_static else None)  # _tau: the torque written last cycle
        self._enter(StopPhase.STOPPING, t, f"{note}category {int(cat)}: controlled stop")

    def _restart_hold(self, t: float, what: str) -> None:
        assert self.stop is not None
        self.stop.start(self._q_good, np.zeros(self.nv))
        self._rest_since = math.nan
        self._enter(StopPhase.HOLDING, t, what)

    def _enter(self, phase: StopPhase, t: float, what: str) -> None:
        self.phase = phase
        self._t_phase = t
        self.stop_events.append((float(t), what))

    def _sequence(self, state: RobotState, t: float) -> None:
        """The controlled stop's phases: stopping -> holding -> (category 1) braking -> braked."""
        assert self.stop is not None
        if self.phase is StopPhase.STOPPING and self.stop.stopped:
            self._enter(StopPhase.HOLDING, t, "at the stop configuration: holding")
        if self.category is not StopCategory.CONTROLLED_THEN_BRAKE:
            return
        if not self.brakes_available or self._brakes_failed:
            if self.phase is StopPhase.HOLDING and not self._power_hold_noted:
                self._power_hold_noted = True
                why = "brakes failed" if self._brakes_failed else "no brakes"
                self.stop_events.append((float(t), f"{why}: holding with power (category 2)"))
            return
        if self.phase is StopPhase.HOLDING:
            at_rest = self._state_trusted and float(np.max(np.abs(state.v))) < \
                self.config.rest_velocity
            if not at_rest:
                self._rest_since = math.nan
            elif not math.isfinite(self._rest_since):
                self._rest_since = t
            elif t - self._rest_since >= self.config.rest_time_s:
                self.brake_request = True
                self._enter(StopPhase.BRAKING, t, "at rest: brakes requested")
        elif self.phase is StopPhase.BRAKING:
            if t - self._t_phase > self.config.brake_timeout_s:
                self.brake_request = False
                self._brakes_failed = True
                self._power_hold_noted = True
                self._restart_hold(t, f"brakes not engaged within "
                                      f"{self.config.brake_timeout_s:g} s: holding with power")
