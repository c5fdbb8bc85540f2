"""Test doubles for code that uses rt/: a scripted driver and a jittery fake clock."""

from __future__ import annotations

import numpy as np

from rt.clock import FakeClock
from rt.driver import Driver, RobotState


class FakeDriver(Driver):
    """A driver whose samples are scripted: seq advances on every read unless frozen.

    Args:
        nq, nv: Sizes.
        keep: Keep every torque written.
        brakes: The arm has brakes; they report engaged ``brake_delay`` reads after a request.
        brake_delay: Reads from a brake request to the brakes reporting engaged.

    Attributes:
        written: Every torque written, in order (copies), when ``keep`` is True.
        last: The last torque written.
        brake_requests: Every brake request, in order.
    """

    def __init__(self, nq: int = 2, nv: int = 2, keep: bool = True, brakes: bool = False,
                 brake_delay: int = 3) -> None:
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
        self.has_brakes = brakes
        self.brake_delay = brake_delay
        self.brake_requests: list[bool] = []
        self._brake_reads = -1  # reads since the brake request (-1: released)

    def set_brake(self, engage: bool) -> None:
        if not self.has_brakes:
            super().set_brake(engage)
        self.brake_requests.append(bool(engage))
        self._brake_reads = 0 if engage else -1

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
        if self._brake_reads >= 0:
            self._brake_reads += 1
        state.brake_engaged = self._brake_reads > self.brake_delay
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
        self.t_ns = max(self.t_ns, deadline_ns + lat)


class TestReading:
    """What :class:`JointArm.read` returns (the shape of ``rt.sim.SensorReading``)."""

    __test__ = False  # not a pytest class

    def __init__(self, q: np.ndarray, v: np.ndarray, wrench: np.ndarray, t: float,
                 seq: int) -> None:
        self.q, self.v, self.wrench, self.t, self.seq = q, v, wrench, t, seq


class JointArm:
    """A cheap stand-in arm for tests of the drivers: independent pendulum joints.

    Each joint: ``I q'' = tau - b v - m_eff g l sin(q)`` [SI], semi-implicit Euler at ``dt``.
    ``attach_payload(mass)`` adds ``mass * g * l`` to each joint's gravity torque.

    Args:
        nv: Number of joints.
        inertia: Joint inertia I [kg·m²].
        gravity_torque: Peak gravity torque m g l [N·m].
        damping: Viscous friction b [N·m·s/rad].
        dt: Integration step [s].
        nan_from_seq: From this sample number on, :meth:`read` reports a NaN joint angle (a
            broken encoder, for fault injection); None never.
    """

    def __init__(self, nv: int = 2, inertia: float = 0.5, gravity_torque: float = 5.0,
                 damping: float = 0.1, dt: float = 1e-4, nan_from_seq: int | None = None) -> None:
        self.nq = self.nv = nv
        self.inertia = inertia
        self.gravity_torque = gravity_torque
        self.damping = damping
        self.dt = dt
        self.q = np.zeros(nv)
        self.v = np.zeros(nv)
        self.t = 0.0
        self.seq = 0
        self.payload = 0.0
        self.nan_from_seq = nan_from_seq

    def reset(self, q0: np.ndarray, v0: np.ndarray | None = None) -> None:
        self.q[:] = q0
        self.v[:] = 0.0 if v0 is None else v0
        self.t = 0.0
        self.seq = 0

    def read(self) -> TestReading:
        q = self.q.copy()
        if self.nan_from_seq is not None and self.seq >= self.nan_from_seq:
            q[0] = np.nan
        return TestReading(q, self.v.copy(), np.zeros(6), self.t, self.seq)

    def gravity(self, q: np.ndarray, out: np.ndarray) -> None:
        """g(q) [N·m] of the nominal arm (no payload), for a watchdog."""
        np.sin(q, out=out)
        out *= self.gravity_torque

    def step(self, tau_cmd: np.ndarray, duration: float) -> None:
        if not np.all(np.isfinite(tau_cmd)):
            raise ValueError(f"non-finite torque {tau_cmd}")
        n = max(1, round(duration / self.dt))
        h = duration / n
        g = self.gravity_torque + self.payload * 9.81 * 1.0
        for _ in range(n):
            a = (tau_cmd - self.damping * self.v - g * np.sin(self.q)) / self.inertia
            self.v += h * a
            self.q += h * self.v
        self.t += duration
        self.seq += 1

    def attach_payload(self, mass_kg: float, offset: tuple[float, float, float] = (0, 0, 0)
                       ) -> None:
        self.payload = float(mass_kg)

    def endpoint_position(self) -> np.ndarray:
        return np.array([np.cos(self.q[0]), 0.0, np.sin(self.q[0])])


def make_joint_arm(nv: int = 2, q0: float = 0.3, nan_from_seq: int | None = None) -> JointArm:
    """A :class:`JointArm` reset at ``q = q0`` (picklable factory for the arm server)."""
    arm = JointArm(nv, nan_from_seq=nan_from_seq)
    arm.reset(np.full(nv, q0))
    return arm
