"""Clocks and absolute-deadline sleeping.

A real-time loop needs two things from the OS: a monotonic clock and a sleep until an *absolute*
time on that clock (``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ...)``, as a C++ loop or
ros2_control's ``sleep_until`` does). Sleeping for a relative duration computed from "now" adds the
computation time of that subtraction and any preemption before the call to every period, which is
how loops drift.

Everything here works in integer nanoseconds so that deadlines ``t0 + k * period`` are exact.

:class:`MonotonicClock` is the real one: ``clock_nanosleep`` through ``ctypes`` when libc has it,
otherwise ``time.sleep`` of the remaining time (re-checked in a loop, so that an early return is
never taken for the deadline). :class:`FakeClock` is a deterministic clock for tests: sleeping
jumps time to the deadline, and work can be simulated with :meth:`FakeClock.advance`.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import functools
import time
from typing import Protocol

from rt.errors import RtConfigError

CLOCK_MONOTONIC = 1  # Linux <time.h>
TIMER_ABSTIME = 1  # Linux <time.h>
NS_PER_S = 1_000_000_000


class Clock(Protocol):
    """What a loop needs from a clock: read it and sleep until an absolute time on it."""

    def now_ns(self) -> int:
        """Return the current time [ns] on a monotonic clock."""
        ...

    def sleep_until_ns(self, deadline_ns: int) -> None:
        """Return no earlier than ``deadline_ns`` [ns] (as close after it as the OS allows)."""
        ...


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


@functools.cache
def _libc() -> ctypes.CDLL | None:
    """libc (with ``use_errno``), loaded once per process, or None where it cannot be loaded.

    ``ctypes.util.find_library`` runs ``ldconfig`` in a subprocess (milliseconds), hence the cache.
    """
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None


def _load_clock_nanosleep() -> ctypes._CFuncPtr | None:  # type: ignore[name-defined]
    """Return libc's ``clock_nanosleep`` with its prototype set, or None where there is none."""
    libc = _libc()
    if libc is None:
        return None
    try:
        fn = libc.clock_nanosleep
    except AttributeError:
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec),
                   ctypes.POINTER(_Timespec)]
    fn.restype = ctypes.c_int
    return fn


class MonotonicClock:
    """The OS monotonic clock with absolute-deadline sleep and an optional busy-wait tail.

    Args:
        busy_wait_s: The last stretch before each deadline [s] that is spent spinning on the clock
            instead of sleeping. The OS wakes a sleeping thread late by its timer slack and
            scheduling latency (tens of µs on a stock kernel); spinning the last 50–200 µs hides
            most of it at the cost of a busy core. 0 disables it.
        use_clock_nanosleep: Use libc's ``clock_nanosleep`` with ``TIMER_ABSTIME`` (True, the
            default where available) or the ``time.sleep`` fallback (False).

    Attributes:
        backend: ``"clock_nanosleep"`` or ``"time.sleep"``: which sleep is in use.

    Raises:
        RtConfigError: If ``busy_wait_s`` is negative or not finite.
    """

    def __init__(self, busy_wait_s: float = 0.0, use_clock_nanosleep: bool = True) -> None:
        if not (busy_wait_s >= 0.0 and busy_wait_s < 1.0):
            raise RtConfigError("busy_wait_s", busy_wait_s, "a duration in [0, 1) s")
        self.busy_wait_ns = round(busy_wait_s * NS_PER_S)
        self._fn = _load_clock_nanosleep() if use_clock_nanosleep else None
        # Preallocated request struct and pointer: the hot path builds no ctypes objects.
        self._ts = _Timespec(0, 0)
        self._ts_ptr = ctypes.pointer(self._ts)
        self._null = ctypes.POINTER(_Timespec)()
        self.backend = "clock_nanosleep" if self._fn is not None else "time.sleep"

    def __repr__(self) -> str:
        return (f"MonotonicClock(backend={self.backend!r}, "
                f"busy_wait={self.busy_wait_ns / 1e3:g} µs)")

    def now_ns(self) -> int:
        """Return ``CLOCK_MONOTONIC`` [ns]."""
        return time.monotonic_ns()

    def sleep_until_ns(self, deadline_ns: int) -> None:
        """Sleep until ``deadline_ns`` [ns] on ``CLOCK_MONOTONIC``, spinning the last stretch.

        Returns at once if the deadline has passed. Interruptions by signals (EINTR) are resumed:
        with an absolute deadline, resuming needs no arithmetic.
        """
        sleep_to = deadline_ns - self.busy_wait_ns
        if self._fn is not None:
            if sleep_to > time.monotonic_ns():
                self._ts.tv_sec = sleep_to // NS_PER_S
                self._ts.tv_nsec = sleep_to % NS_PER_S
                while self._fn(CLOCK_MONOTONIC, TIMER_ABSTIME, self._ts_ptr, self._null) \
                        == errno.EINTR:
                    pass
        else:
            remaining = sleep_to - time.monotonic_ns()
            while remaining > 0:
                time.sleep(remaining / NS_PER_S)
                remaining = sleep_to - time.monotonic_ns()
        if self.busy_wait_ns:
            while time.monotonic_ns() < deadline_ns:
                pass


class FakeClock:
    """A deterministic clock for tests: time moves only when told to.

    ``sleep_until_ns`` jumps the time to the deadline (never backwards); :meth:`advance`
    simulates work. ``read_cost_ns`` adds a fixed amount to the time at every read, which lets a
    busy-wait loop terminate and models the cost of reading the clock.

    Args:
        start_ns: The initial time [ns].
        read_cost_ns: Time added by each :meth:`now_ns` call [ns].

    Attributes:
        sleeps: The deadlines passed to :meth:`sleep_until_ns`, in order (for assertions), or
            None when ``record_sleeps`` is False.
    """

    def __init__(self, start_ns: int = 0, read_cost_ns: int = 0,
                 record_sleeps: bool = False) -> None:
        if read_cost_ns < 0:
            raise RtConfigError("read_cost_ns", read_cost_ns, "a non-negative integer [ns]")
        self.t_ns = int(start_ns)
        self.read_cost_ns = int(read_cost_ns)
        self.sleeps: list[int] | None = [] if record_sleeps else None

    def __repr__(self) -> str:
        return f"FakeClock(t={self.t_ns} ns, read_cost={self.read_cost_ns} ns)"

    def now_ns(self) -> int:
        """Return the current fake time [ns] (then advance it by ``read_cost_ns``)."""
        t = self.t_ns
        self.t_ns += self.read_cost_ns
        return t

    def sleep_until_ns(self, deadline_ns: int) -> None:
        """Jump to ``deadline_ns`` [ns] if it is in the future."""
        if self.sleeps is not None:
            self.sleeps.append(deadline_ns)
        self.t_ns = max(self.t_ns, deadline_ns)

    def advance(self, duration_ns: int) -> None:
        """Move time forward by ``duration_ns`` [ns] (simulated work or preemption)."""
        if duration_ns < 0:
            raise RtConfigError("duration_ns", duration_ns, "a non-negative integer [ns]")
        self.t_ns += int(duration_ns)
