"""Test doubles for code that uses rt/: a scripted driver and a jittery fake clock."""

from __future__ import annotations

import numpy as np

from rt.clock import FakeClock
from rt.driver import Driver, RobotState


class FakeDriver(Driver):
    """A driver whose samples are scripted: seq advances on every read unless frozen.

    Attributes:
        written: Every torque written, in order (copies), when ``keep`` is True.
        last: The last torque written.
    """

    def __init__(self, nq: int = 2, nv: int = 2, keep: bool = True) -> None:
        self.nq = nq
        self.nv = nv
        self.seq = 0
        self.t = 0.0
        self.freeze_seq = False
        self.q = np.zeros(nq)
        self.v = np.zeros(nv)
        self.wrench = np.zeros(6)
        self.status = 0
        self.keep = keep
        self.written: list[np.ndarray] = []
        self.last = np.zeros(nv)
        self.writes = 0

    def read(self, state: RobotState) -> bool:
        if not self.freeze_seq:
            self.seq += 1
            self.t += 1e-3
        state.q[:] = self.q
        state.v[:] = self.v
        state.wrench[:] = self.wrench
        state.t = self.t
        state.seq = self.seq
        state.status = self.status
        return True

    def write(self, tau: np.ndarray) -> None:
        self.last[:] = tau
        self.writes += 1
        if self.keep:
            self.written.append(np.array(tau))


class JitterClock(FakeClock):
    """A fake clock whose sleeps wake up late by a scripted latency [ns]."""

    def __init__(self, latencies_ns: np.ndarray, start_ns: int = 0) -> None:
        super().__init__(start_ns)
        self.latencies_ns = latencies_ns
        self.k = 0

    def sleep_until_ns(self, deadline_ns: int) -> None:
        lat = int(self.latencies_ns[self.k % len(self.latencies_ns)])
        self.k += 1
        if deadline_ns + lat > self.t_ns:
            self.t_ns = deadline_ns + lat
