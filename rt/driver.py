"""The driver interface: read a state, write a torque command.

A driver stands for the link between the control PC and the motor drivers of an arm. Every cycle
the loop calls :meth:`Driver.read` to fill a preallocated :class:`RobotState` (joint positions,
velocities, the wrist wrench, the arm's timestamp and a sequence number that advances with every
new sample) and :meth:`Driver.write` to send the joint torques.

Two drivers implement it:

- :class:`LockstepDriver` (here): the simulated arm in this process; ``write`` steps its physics by
  one control period, so a run is deterministic and needs no real time.
- :class:`rt.shm_driver.ShmDriver`: the simulated arm in its own process, free-running on its own
  clock, exchanging states and commands through shared memory.
"""

from __future__ import annotations

import abc
from enum import IntEnum
from typing import Any, Protocol, Self

import numpy as np

from rt.errors import DriverError, RtConfigError


class DriverStatus(IntEnum):
    """The arm side's status, as reported in every state (0 means healthy)."""

    OK = 0
    COMMAND_TIMEOUT = 1  # too many consecutive cycles without a new command: arm in safe state
    PEER_DEAD = 2  # the other process is gone
    ARM_ERROR = 4  # the simulated arm raised (e.g. a non-finite torque reached it)
    COMMAND_MISMATCH = 8  # the arm applied a command this controller did not send


class RobotState:
    """A preallocated sensor sample, filled in place by :meth:`Driver.read`.

    Attributes:
        data: The one buffer behind q, v and wrench (nq + nv + 6,).
        q: Joint positions (nq,) [rad].
        v: Joint velocities (nv,) [rad/s].
        wrench: Wrist wrench (6,) [N, N·m] acting on the arm, in the sensor frame.
        t: The arm's timestamp of the sample [s].
        seq: The sample's sequence number (+1 per new sample).
        status: The arm side's :class:`DriverStatus` code.
        brake_engaged: True while the arm's holding brakes hold (as the arm reports it).
    """

    __slots__ = ("brake_engaged", "data", "q", "seq", "status", "t", "v", "wrench")

    def __init__(self, nq: int, nv: int) -> None:
        # One buffer, so that a single check covers q, v and the wrench; fill the views in place.
        self.data = np.zeros(nq + nv + 6)
        self.q = self.data[:nq]
        self.v = self.data[nq:nq + nv]
        self.wrench = self.data[nq + nv:]
        self.t = 0.0
        self.seq = -1
        self.status = int(DriverStatus.OK)
        self.brake_engaged = False

    def __repr__(self) -> str:
        return (f"RobotState(t={self.t:.6f} s, seq={self.seq}, "
                f"status={DriverStatus(self.status).name}, q={np.array2string(self.q, precision=4)}"
                f" rad)")

    def copy_from(self, other: RobotState) -> None:
        """Copy ``other`` into this state without allocating."""
        self.q[:] = other.q
        self.v[:] = other.v
        self.wrench[:] = other.wrench
        self.t = other.t
        self.seq = other.seq
        self.status = other.status
        self.brake_engaged = other.brake_engaged


class Driver(abc.ABC):
    """Read a state, write a torque command; a context manager that starts and closes the link.

    Attributes:
        nq: Size of q.
        nv: Size of v and of the torque command.
        has_brakes: True if the arm has holding brakes :meth:`set_brake` can engage.
    """

    nq: int
    nv: int
    has_brakes: bool = False

    def start(self) -> None:
        """Open the link (spawn processes, map memory). Idempotent."""

    @abc.abstractmethod
    def read(self, state: RobotState) -> bool:
        """Fill ``state`` with the newest sample; allocate nothing.

        Returns:
            True if ``state`` was updated with a consistent sample. False leaves the previous
            sample in ``state`` (a torn or missing sample is never used), possibly with a new
            :attr:`RobotState.status`; the unchanged sequence number lets the watchdog count it
            as stale.
        """

    @abc.abstractmethod
    def write(self, tau: np.ndarray) -> None:
        """Send joint torques ``tau`` (nv,) [N·m]; allocate nothing."""

    def set_brake(self, engage: bool) -> None:
        """Request the holding brakes (True) or their release (False); the arm reports the
        brakes' state in :attr:`RobotState.brake_engaged`. Not called in every cycle, only when
        the request changes.

        Raises:
            DriverError: If the arm has no brakes (:attr:`has_brakes` is False).
        """
        raise DriverError(f"{type(self).__name__}: this arm has no brakes")

    def close(self) -> None:
        """Close the link. Idempotent."""

    def new_state(self) -> RobotState:
        """A :class:`RobotState` sized for this driver."""
        return RobotState(self.nq, self.nv)

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ArmLike(Protocol):
    """What :class:`LockstepDriver` needs from a simulated arm (``rt.sim.SimulatedArm``)."""

    def read(self) -> Any:
        """Return a reading with ``q, v, wrench, t, seq``."""
        ...

    def step(self, tau_cmd: np.ndarray, duration: float) -> None:
        """Hold ``tau_cmd`` [N·m] for ``duration`` [s]."""
        ...


def arm_has_brakes(arm: object) -> bool:
    """True if a simulated arm has holding brakes (``set_brake`` and ``brake_engaged``)."""
    return callable(getattr(arm, "set_brake", None)) and hasattr(arm, "brake_engaged")


class LockstepDriver(Driver):
    """The simulated arm in this process, stepped by one control period per command.

    ``read`` returns the arm's current sample; ``write`` holds the torque for ``step_s`` of
    simulated time; ``set_brake`` engages the arm's brakes where it has them. Real time plays no part: with a :class:`rt.clock.FakeClock` a whole run is
    deterministic.

    Args:
        arm: The simulated arm (``rt.sim.SimulatedArm`` or anything with ``read`` and ``step``).
        nq: Size of q.
        nv: Size of v.
        step_s: Simulated time per command [s] (the control period).

    Raises:
        RtConfigError: If ``step_s`` is not a positive finite number or the sizes are invalid.
    """

    def __init__(self, arm: ArmLike, nq: int, nv: int, step_s: float) -> None:
        if not (np.isfinite(step_s) and step_s > 0.0):
            raise RtConfigError("step_s", step_s, "a positive finite duration [s]")
        if nq < 1 or nv < 1:
            raise RtConfigError("nq, nv", (nq, nv), "positive sizes")
        self.arm = arm
        self.nq = int(nq)
        self.nv = int(nv)
        self.step_s = float(step_s)
        self._tau = np.zeros(self.nv)
        self.has_brakes = arm_has_brakes(arm)

    def __repr__(self) -> str:
        return f"LockstepDriver(nq={self.nq}, nv={self.nv}, step={self.step_s * 1e3:g} ms)"

    def read(self, state: RobotState) -> bool:
        """Copy the arm's current sample into ``state``."""
        r = self.arm.read()
        state.q[:] = r.q
        state.v[:] = r.v
        state.wrench[:] = r.wrench
        state.t = float(r.t)
        state.seq = int(r.seq)
        state.status = int(DriverStatus.OK)
        state.brake_engaged = bool(self.has_brakes and self.arm.brake_engaged)  # type: ignore[attr-defined]
        return True

    def set_brake(self, engage: bool) -> None:
        """Engage or release the simulated arm's brakes."""
        if not self.has_brakes:
            super().set_brake(engage)
        self.arm.set_brake(engage)  # type: ignore[attr-defined]

    def write(self, tau: np.ndarray) -> None:
        """Step the arm by ``step_s`` holding ``tau``.

        Raises:
            DriverError: If ``tau`` has the wrong shape.
        """
        if tau.shape != (self.nv,):
            raise DriverError(f"torque command of shape {tau.shape}, expected ({self.nv},)")
        self._tau[:] = tau
        self.arm.step(self._tau, self.step_s)
