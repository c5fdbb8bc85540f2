"""Opt-in real-time process settings; each reports whether it took effect, none ever raises.

- ``SCHED_FIFO`` at a priority (``os.sched_setscheduler``): refused without ``CAP_SYS_NICE`` or an
  ``RLIMIT_RTPRIO``, and inside many containers.
- CPU affinity (``os.sched_setaffinity``): pin the loop to a core (ideally an isolated one).
- ``mlockall(MCL_CURRENT | MCL_FUTURE)`` through ``ctypes``: no page faults on the hot path; refused
  beyond ``RLIMIT_MEMLOCK`` without ``CAP_IPC_LOCK``.
- The timer slack (``prctl(PR_SET_TIMERSLACK)``): the kernel may delay a normal thread's timer
  wake-up by up to this much (50 µs by default) to batch wake-ups; 1 ns asks for none.
- The garbage collector frozen (``gc.freeze``: everything alive is moved to a permanent generation)
  and disabled while the loop runs, so that no collection pause lands in a cycle.

:class:`RealtimeSession` applies them on ``__enter__`` and restores the previous state on
``__exit__``.
"""

from __future__ import annotations

import ctypes
import gc
import os
from dataclasses import dataclass, field
from typing import Any

from rt.clock import _libc
from rt.errors import RtConfigError

MCL_CURRENT = 1  # Linux <sys/mman.h>
MCL_FUTURE = 2
PR_SET_TIMERSLACK = 29  # Linux <linux/prctl.h>
PR_GET_TIMERSLACK = 30


@dataclass(frozen=True)
class RealtimeConfig:
    """Which real-time settings to request.

    Attributes:
        fifo_priority: ``SCHED_FIFO`` priority (1–99), or None to leave the scheduler alone.
        cpus: CPUs to pin the process to, or None to leave the affinity alone.
        lock_memory: Call ``mlockall``.
        freeze_gc: Freeze and disable the garbage collector while the loop runs.
        timer_slack_ns: Timer slack to set [ns] (>= 1), or None to leave it alone.
    """

    fifo_priority: int | None = None
    cpus: tuple[int, ...] | None = None
    lock_memory: bool = False
    freeze_gc: bool = True
    timer_slack_ns: int | None = None

    def __post_init__(self) -> None:
        if self.fifo_priority is not None and not (
                isinstance(self.fifo_priority, int) and 1 <= self.fifo_priority <= 99):
            raise RtConfigError("fifo_priority", self.fifo_priority,
                                "None or an integer SCHED_FIFO priority in 1..99")
        if self.cpus is not None:
            cpus = tuple(self.cpus)
            if not cpus or any(not isinstance(c, int) or c < 0 for c in cpus):
                raise RtConfigError("cpus", self.cpus,
                                    "None or a non-empty tuple of CPU indices >= 0")
            object.__setattr__(self, "cpus", cpus)
        if self.timer_slack_ns is not None and not (
                isinstance(self.timer_slack_ns, int) and self.timer_slack_ns >= 1):
            raise RtConfigError("timer_slack_ns", self.timer_slack_ns,
                                "None or an integer >= 1 [ns]")


@dataclass
class RealtimeReport:
    """What took effect.

    Attributes:
        sched_fifo: The process runs under ``SCHED_FIFO``.
        priority: Its ``SCHED_FIFO`` priority (0 when not under ``SCHED_FIFO``).
        affinity: The CPUs the process may run on, after the request.
        mlockall: ``mlockall`` succeeded.
        gc_frozen: The garbage collector was frozen and disabled.
        timer_slack_ns: The thread's timer slack after the request [ns] (-1: unknown).
        messages: Why a requested setting did not take effect.
    """

    sched_fifo: bool = False
    priority: int = 0
    affinity: list[int] = field(default_factory=list)
    mlockall: bool = False
    gc_frozen: bool = False
    timer_slack_ns: int = -1
    messages: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """The report as JSON-ready values."""
        return {"sched_fifo": self.sched_fifo, "priority": self.priority,
                "affinity": list(self.affinity), "mlockall": self.mlockall,
                "gc_frozen": self.gc_frozen, "timer_slack_ns": self.timer_slack_ns,
                "messages": list(self.messages)}


def set_sched_fifo(priority: int) -> tuple[bool, str]:
    """Try to put the calling process under ``SCHED_FIFO`` at ``priority``.

    Returns:
        (took effect, reason if not).
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError, ValueError) as exc:
        return False, f"SCHED_FIFO priority {priority} refused: {exc}"
    try:
        ok = os.sched_getscheduler(0) == os.SCHED_FIFO
    except (OSError, AttributeError) as exc:
        return False, f"SCHED_FIFO state unreadable: {exc}"
    return ok, "" if ok else "SCHED_FIFO requested but not in force"


def set_affinity(cpus: tuple[int, ...]) -> tuple[bool, str]:
    """Try to pin the calling process to ``cpus``.

    Returns:
        (took effect, reason if not).
    """
    try:
        os.sched_setaffinity(0, cpus)
    except (OSError, AttributeError, ValueError) as exc:
        return False, f"CPU affinity {list(cpus)} refused: {exc}"
    return True, ""


def current_affinity() -> list[int]:
    """The CPUs the calling process may run on ([] where the OS cannot tell)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except (OSError, AttributeError):
        return []


def lock_memory() -> tuple[bool, str]:
    """Try ``mlockall(MCL_CURRENT | MCL_FUTURE)``.

    Returns:
        (took effect, reason if not).
    """
    libc = _libc()
    if libc is None or not hasattr(libc, "mlockall"):
        return False, "mlockall unavailable (no libc)"
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        return False, f"mlockall refused: {os.strerror(err)} (errno {err})"
    return True, ""


def get_timer_slack() -> int:
    """The calling thread's timer slack [ns], or -1 where it cannot be read."""
    libc = _libc()
    if libc is None or not hasattr(libc, "prctl"):
        return -1
    return int(libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0))


def set_timer_slack(slack_ns: int) -> tuple[bool, str]:
    """Try ``prctl(PR_SET_TIMERSLACK, slack_ns)``.

    Returns:
        (took effect, reason if not).
    """
    libc = _libc()
    if libc is None or not hasattr(libc, "prctl"):
        return False, "prctl unavailable (no libc)"
    if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) != 0:
        err = ctypes.get_errno()
        return False, f"timer slack {slack_ns} ns refused: {os.strerror(err)} (errno {err})"
    return True, ""


def unlock_memory() -> None:
    """``munlockall()``; errors are ignored."""
    libc = _libc()
    if libc is not None and hasattr(libc, "munlockall"):
        libc.munlockall()


class RealtimeSession:
    """Apply a :class:`RealtimeConfig` for the duration of a ``with`` block.

    Every setting is best-effort: a refusal is written in :attr:`report` and the loop runs on.
    On exit the scheduler, affinity, memory lock and garbage collector are put back as they were.

    Args:
        config: What to request.

    Attributes:
        report: What took effect (filled on ``__enter__``).
    """

    def __init__(self, config: RealtimeConfig | None = None) -> None:
        self.config = config if config is not None else RealtimeConfig()
        self.report = RealtimeReport()
        self._old_policy: int | None = None
        self._old_param: Any = None
        self._old_affinity: list[int] | None = None
        self._gc_was_enabled = True
        self._old_slack = -1

    def __repr__(self) -> str:
        return f"RealtimeSession({self.config!r})"

    def __enter__(self) -> RealtimeReport:
        cfg = self.config
        rep = RealtimeReport()
        if cfg.fifo_priority is not None:
            try:
                self._old_policy = os.sched_getscheduler(0)
                self._old_param = os.sched_getparam(0)
            except (OSError, AttributeError):
                self._old_policy = None
            ok, msg = set_sched_fifo(cfg.fifo_priority)
            rep.sched_fifo = ok
            rep.priority = cfg.fifo_priority if ok else 0
            if msg:
                rep.messages.append(msg)
        else:
            try:
                rep.sched_fifo = os.sched_getscheduler(0) == os.SCHED_FIFO
                rep.priority = os.sched_getparam(0).sched_priority if rep.sched_fifo else 0
            except (OSError, AttributeError):
                pass
        if cfg.cpus is not None:
            self._old_affinity = current_affinity() or None
            ok, msg = set_affinity(cfg.cpus)
            if msg:
                rep.messages.append(msg)
        rep.affinity = current_affinity()
        if cfg.lock_memory:
            ok, msg = lock_memory()
            rep.mlockall = ok
            if msg:
                rep.messages.append(msg)
        if cfg.timer_slack_ns is not None:
            self._old_slack = get_timer_slack()
            ok, msg = set_timer_slack(cfg.timer_slack_ns)
            if msg:
                rep.messages.append(msg)
        rep.timer_slack_ns = get_timer_slack()
        if cfg.freeze_gc:
            self._gc_was_enabled = gc.isenabled()
            gc.collect()
            gc.freeze()
            gc.disable()
            rep.gc_frozen = True
        self.report = rep
        return rep

    def __exit__(self, *exc: object) -> None:
        rep = self.report
        if rep.gc_frozen:
            gc.unfreeze()
            if self._gc_was_enabled:
                gc.enable()
        if rep.mlockall:
            unlock_memory()
        if self._old_slack > 0:  # read only when a timer slack was requested
            set_timer_slack(self._old_slack)
        if self._old_affinity is not None:
            set_affinity(tuple(self._old_affinity))
        if rep.sched_fifo and self._old_policy is not None:  # set only when FIFO was requested
            try:
                os.sched_setscheduler(0, self._old_policy, self._old_param)
            except (OSError, AttributeError, ValueError):
                pass
