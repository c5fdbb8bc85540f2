"""The watchdog: detect what must not reach the arm and put the loop into a declared safe mode.

It watches, every cycle:

- the sensor sample: a sequence number that has not advanced for more than ``stale_cycles``
  cycles, any NaN or infinite value in q, v or the wrench, a fault reported by the arm side;
- the controller's torque: NaN or infinite values, any joint beyond its torque limit;
- the loop's timing: more than ``max_consecutive_misses`` deadline misses in a row;
- the controller itself: an exception raised by the callback.

The first fault latches the watchdog: from then on the controller's output is ignored and the
safe torque is written instead, until :meth:`Watchdog.reset`. The safe mode is declared in the
configuration:

- ``SafeMode.GRAVITY_DAMPING``: ``tau = g(q) - D v``, gravity compensation from the controller's
  model (``ImpedanceController.gravity_torque``) plus joint damping ``D`` [N·m·s/rad]. Where the
  current sample cannot be trusted (non-finite, or stale), the last finite q is used and the
  damping term is dropped (damping a stale velocity is not damping);
- ``SafeMode.ZERO_TORQUE``: ``tau = 0``.

The safe torque is clipped to the torque limits, and if it is not finite (a broken gravity model)
zero torque is written: no NaN ever leaves :meth:`Watchdog.filter_torque`.

Every fault is recorded once, with its reason, cycle, time and a detail naming the value at fault.
The hot path allocates nothing until a fault is recorded.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from rt.driver import DriverStatus, RobotState
from rt.errors import RtConfigError

GravityFn = Callable[[np.ndarray, np.ndarray], Any]
"""``gravity(q, out)`` writes the gravity torque g(q) [N·m] into ``out`` (nv,)."""


class SafeMode(str, Enum):
    """What the watchdog writes once it has faulted."""

    GRAVITY_DAMPING = "gravity_damping"
    ZERO_TORQUE = "zero_torque"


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
    """Limits and the declared safe mode.

    Attributes:
        torque_limit: Per-joint torque limit [N·m] (scalar or (nv,)); the controller's torque
            beyond it is a fault.
        stale_cycles: Consecutive cycles a sequence number may stay unchanged before a fault
            (1: it must advance every cycle, as with a lock-step driver; a free-running arm at
            the loop's rate repeats a sample now and then).
        max_consecutive_misses: Deadline misses in a row before a fault (0 disables the check).
        safe_mode: What to write after a fault.
        damping: Joint damping D of the safe mode [N·m·s/rad] (scalar or (nv,)).
    """

    torque_limit: float | np.ndarray | list[float]
    stale_cycles: int = 10
    max_consecutive_misses: int = 5
    safe_mode: SafeMode = SafeMode.GRAVITY_DAMPING
    damping: float | np.ndarray | list[float] = 2.0  # [N·m·s/rad]

    def __post_init__(self) -> None:
        if not isinstance(self.stale_cycles, int) or self.stale_cycles < 1:
            raise RtConfigError("stale_cycles", self.stale_cycles, "an integer >= 1 (cycles)")
        if not isinstance(self.max_consecutive_misses, int) or self.max_consecutive_misses < 0:
            raise RtConfigError("max_consecutive_misses", self.max_consecutive_misses,
                                "an integer >= 0 (0 disables the check)")
        try:
            object.__setattr__(self, "safe_mode", SafeMode(self.safe_mode))
        except ValueError:
            raise RtConfigError("safe_mode", self.safe_mode,
                                f"one of {[m.value for m in SafeMode]}") from None


@dataclass
class _Counters:
    last_seq: int = -1
    last_cycle: int = -1
    unchanged: int = 0
    have_good_q: bool = False
    faults: list[FaultRecord] = field(default_factory=list)


class Watchdog:
    """Checks states, torques and timing; latches into the safe mode on the first fault.

    Args:
        nq: Size of q.
        nv: Size of v and of the torque.
        config: Limits and safe mode.
        gravity: ``gravity(q, out)`` writing g(q) [N·m] into ``out``; required for
            ``SafeMode.GRAVITY_DAMPING``.

    Raises:
        RtConfigError: On invalid limits or a gravity safe mode without a gravity function.
    """

    def __init__(self, nq: int, nv: int, config: WatchdogConfig,
                 gravity: GravityFn | None = None) -> None:
        self.nq = int(nq)
        self.nv = int(nv)
        self.config = config
        self.torque_limit = _positive_vector("torque_limit", config.torque_limit, self.nv,
                                             allow_zero=False)
        self._neg_limit = -self.torque_limit
        self.damping = _positive_vector("damping", config.damping, self.nv, allow_zero=True)
        if config.safe_mode is SafeMode.GRAVITY_DAMPING and gravity is None:
            raise RtConfigError("gravity", None, "a gravity(q, out) function for safe mode "
                                "'gravity_damping' (or choose safe_mode='zero_torque')")
        self.gravity = gravity
        self._tau = np.zeros(self.nv)
        self._tau_ro = self._tau.view()
        self._tau_ro.flags.writeable = False
        self._abs = np.zeros(self.nv)
        self._excess = np.zeros(self.nv)
        self._finite_tau = np.zeros(self.nv, dtype=np.bool_)
        self._finite_state = np.zeros(self.nq + self.nv + 6, dtype=np.bool_)
        self._damp = np.zeros(self.nv)
        self._q_good = np.zeros(self.nq)
        self._state_trusted = False
        # Set by a subclass's check before check_state when the sample's q is implausible (an
        # encoder glitch): the sample then neither becomes the safe mode's q nor is trusted.
        self._q_suspect = False
        self._c = _Counters()
        self._reasons: set[Enum] = set()  # the reasons in the fault history
        self.faulted = False

    def __repr__(self) -> str:
        return (f"Watchdog(safe_mode={self.config.safe_mode.value}, "
                f"torque_limit={np.array2string(self.torque_limit, precision=3)} N·m, "
                f"stale_cycles={self.config.stale_cycles}, "
                f"max_consecutive_misses={self.config.max_consecutive_misses}, "
                f"faulted={self.faulted})")

    @property
    def faults(self) -> list[FaultRecord]:
        """The recorded faults, first first."""
        return self._c.faults

    @property
    def first_fault(self) -> FaultRecord | None:
        """The fault that latched the safe mode, or None."""
        return self._c.faults[0] if self._c.faults else None

    def reset(self) -> None:
        """Clear the latch and the counters (the fault history is kept)."""
        faults = self._c.faults
        self._c = _Counters(faults=faults)
        self._state_trusted = False
        self.faulted = False

    def fault(self, reason: FaultReason, cycle: int, t: float,
              detail: str | Callable[[], str]) -> None:
        """Record a fault and latch the safe mode (only the first of each reason while latched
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
        # Trusted for the safe mode's damping: finite, plausible and fresh.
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
            state: The cycle's sample (for the safe mode).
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
                    return self._tau_ro
        self.safe_torque(state)
        return self._tau_ro

    def safe_torque(self, state: RobotState) -> np.ndarray:
        """Compute the declared safe torque into the output buffer and return a read-only view."""
        out = self._tau
        if self.config.safe_mode is SafeMode.ZERO_TORQUE or not self._c.have_good_q:
            out[:] = 0.0
            return self._tau_ro
        assert self.gravity is not None
        try:
            self.gravity(self._q_good, out)
        except Exception:  # noqa: BLE001 - the safe path must not raise
            out[:] = 0.0
            return self._tau_ro
        if self._state_trusted:
            np.multiply(self.damping, state.v, out=self._damp)
            out -= self._damp
        np.clip(out, self._neg_limit, self.torque_limit, out=out)
        if not np.isfinite(out, out=self._finite_tau).all():
            out[:] = 0.0
        return self._tau_ro
