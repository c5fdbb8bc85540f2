"""The controlled stop and the joint hold behind the stop categories (IEC 60204-1).

When a fault latches, the arm must come to rest and stay where it stopped; gravity compensation
with joint damping does not do that (under a 10 % model error and an unknown payload it sinks
without bound). This module holds the maths of the stop, free of time and I/O: the sequencing
(which category, when to brake, when to cut the torque) is :class:`rt.watchdog.Watchdog`'s.

Stop categories, as IEC 60204-1 §9.2.2 defines them:

- **0**: power removed at once, the brakes hold (an uncontrolled stop);
- **1**: a controlled stop, then power removed once the arm is at rest, the brakes hold;
- **2**: a controlled stop, power kept, the stopped position held.

The controlled stop (:class:`JointStop`), from the state at the latch (q₀, v₀):

* a deceleration profile per joint, every joint reaching rest at the same time
  T = max_j |v₀_j| / a_j with a_j = ``decel_torque_fraction`` · τ_max,j / M̂_jj (bounded by
  ``max_stop_time_s``)::

      q_ref(t) = q₀ + v₀ (t − t² / 2T),   v_ref(t) = v₀ (1 − t / T)     for t < T
      q_ref(t) = q₀ + v₀ T / 2,           v_ref(t) = 0                   afterwards

* a joint-space PID about it, with the model's gravity::

      τ = ĝ(q) + K (q_ref − q) + D (v_ref − v) + τ_i,     τ_i = sat_b(τ_i + K_i (q_ref − q) dt)

  with K = M̂_jj ω², D = 2 ζ ω M̂_jj, K_i = K ω_i per joint (M̂_jj the model's inertia diagonal at
  q₀, armature included; ω = 2π ``frequency_hz``). The integral τ_i holds what the model does not
  know (link-mass error, payload, friction), bounded by ``integral_bound_fraction`` of the torque
  limit so that it cannot wind up. It starts bumpless from ``tau_static``, the static load the
  actuators were carrying before the latch (the caller's low-pass of the torque it wrote), minus
  ĝ(q₀): the stop does not wait for the integral to find a payload the controller was already
  holding. (The torque of the last cycle alone is not that: it carries the controller's dynamic
  terms, 3 N·m of noise on artra2's shoulder under a 2.5 kg load, and made the sag 4–6× larger.)

The PID's characteristic polynomial per joint is m s³ + D s² + K s + K_i: stable while
ω_i < 2 ζ ω (Routh). The defaults (ω = 2π·5 Hz, ζ 1.5, ω_i = 0.15 ω) stay stable and damped
when the arm's true inertia is several times the model's (an unknown payload, rotor inertia the
model lacks: ζ falls and ω_i/ω rises as √(m/m̂)), and well below a 20 Hz torque-control
bandwidth and a 1 kHz cycle. Measured on artra2 (plant links +10 %, 0.5 kg unknown payload, no
friction): peak excursion 0.5 mm after the latch; with the integral starting at zero, 12 mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import pinocchio as pin

from controller.errors import InvalidStateError, InvalidValueError
from controller.robots import Robot


class StopCategory(IntEnum):
    """IEC 60204-1 stop categories."""

    UNCONTROLLED = 0  # power off at once, brakes
    CONTROLLED_THEN_BRAKE = 1  # controlled stop, then power off and brakes
    CONTROLLED_HOLD = 2  # controlled stop, power kept, position held


def stop_category(value: object) -> StopCategory:
    """``value`` (0, 1, 2 or a :class:`StopCategory`) as a stop category.

    Raises:
        InvalidValueError: Anything else, listing the categories.
    """
    try:
        if isinstance(value, bool) or not float(value).is_integer():  # type: ignore[arg-type]
            raise ValueError
        return StopCategory(int(value))  # type: ignore[call-overload]
    except (TypeError, ValueError):
        raise InvalidValueError("stop_category", value,
                                "0 (power off, brakes), 1 (controlled stop, then brakes) or "
                                "2 (controlled stop, position held)") from None


@dataclass(frozen=True)
class StopGains:
    """How the controlled stop decelerates and how hard it holds.

    Attributes:
        frequency_hz: Natural frequency ω/2π of the joint hold about the stop reference [Hz].
        damping_ratio: Its damping ratio ζ.
        integral_ratio: ω_i / ω of the integral's pole (stable below 2 ζ).
        integral_bound_fraction: Bound of the integral torque, fraction of the torque limit.
        decel_torque_fraction: Torque spent decelerating, fraction of the torque limit.
        max_stop_time_s: Longest deceleration [s] (a faster arm is stopped at the torque limit).
    """

    frequency_hz: float = 5.0  # [Hz]
    damping_ratio: float = 1.5
    integral_ratio: float = 0.15
    integral_bound_fraction: float = 0.3
    decel_torque_fraction: float = 0.5
    max_stop_time_s: float = 0.5  # [s]

    def __post_init__(self) -> None:
        for name, lo, hi in (("frequency_hz", 0.0, 100.0), ("damping_ratio", 0.0, 10.0),
                             ("integral_bound_fraction", 0.0, 1.0),
                             ("decel_torque_fraction", 0.0, 1.0),
                             ("max_stop_time_s", 0.0, 60.0)):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and lo < val <= hi):
                raise InvalidValueError(name, val, f"a finite value in ({lo:g}, {hi:g}]")
        r = self.integral_ratio
        if not (isinstance(r, (int, float)) and math.isfinite(r) and 0.0 <= r < 2.0 * self.damping_ratio):
            raise InvalidValueError("integral_ratio", r,
                                    f"in [0, 2 ζ) = [0, {2 * self.damping_ratio:g}) (Routh: "
                                    "m s³ + D s² + K s + K_i is stable while ω_i < 2 ζ ω)")


class JointStop:
    """A controlled stop to rest, then a hold of the stopped configuration (joint-space PID).

    Args:
        robot: The arm (the controller's model: gravity and the inertia diagonal).
        gains: The stop's gains.
        torque_limit: Per-joint torque limit [N·m] (default: ``robot.torque_limit``).

    Call :meth:`start` at the latch, then :meth:`torque` every cycle (or :meth:`hold_torque` when
    the cycle's sample cannot be trusted). Allocation-free after :meth:`start` on arms with
    nq == nv.
    """

    def __init__(self, robot: Robot, gains: StopGains | None = None,
                 torque_limit: np.ndarray | None = None) -> None:
        self.robot = robot
        self.gains = gains if gains is not None else StopGains()
        self.model = robot.model
        self.data = self.model.createData()
        nv = self.model.nv
        limit = robot.torque_limit if torque_limit is None else torque_limit
        self.torque_limit = np.broadcast_to(np.asarray(limit, dtype=float), (nv,)).copy()
        if not (np.all(np.isfinite(self.torque_limit)) and np.all(self.torque_limit > 0)):
            raise InvalidValueError("torque_limit", limit, "finite and > 0 on every joint [N·m]")
        self.torque_limit.flags.writeable = False
        self._neg_limit = -self.torque_limit
        self._bound = self.gains.integral_bound_fraction * self.torque_limit
        self._neg_bound = -self._bound
        self._euclidean = self.model.nq == nv
        self.kp = np.zeros(nv)
        self.kd = np.zeros(nv)
        self.ki = np.zeros(nv)
        self.q0 = np.zeros(self.model.nq)
        self.v0 = np.zeros(nv)
        self.q_ref = np.zeros(self.model.nq)
        self.v_ref = np.zeros(nv)
        self.integral = np.zeros(nv)  # τ_i [N·m]
        self.stop_time = 0.0  # T [s]
        self.elapsed = 0.0  # [s] since start
        self._e = np.zeros(nv)
        self._tmp = np.zeros(nv)
        self._finite = np.zeros(nv, dtype=np.bool_)
        self.started = False

    def __repr__(self) -> str:
        g = self.gains
        return (f"JointStop({g.frequency_hz:g} Hz, ζ {g.damping_ratio:g}, integral bound "
                f"{g.integral_bound_fraction:.0%} of the limit, stop within "
                f"{g.max_stop_time_s:g} s)")

    def start(self, q: np.ndarray, v: np.ndarray, tau_static: np.ndarray | None = None) -> None:
        """Begin the stop at the state (q, v) of the latch.

        Args:
            q: Joint positions at the latch [rad].
            v: Joint velocities at the latch [rad/s].
            tau_static: The static torque the actuators carried before the latch [N·m] (a
                low-pass of the written torque), or None to start the integral at zero.

        Raises:
            InvalidStateError: Non-finite or mis-sized q or v.
        """
        model = self.model
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        if q.shape != (model.nq,) or not np.all(np.isfinite(q)):
            raise InvalidStateError("q", f"expected {model.nq} finite values for the stop")
        if v.shape != (model.nv,) or not np.all(np.isfinite(v)):
            raise InvalidStateError("v", f"expected {model.nv} finite values for the stop")
        g = self.gains
        M = pin.crba(model, self.data, q)
        m = np.diag(M).copy()  # pin.crba includes the armature on the diagonal
        m = np.maximum(m, 1e-6)
        w = 2.0 * math.pi * g.frequency_hz
        self.kp[:] = m * w * w
        self.kd[:] = 2.0 * g.damping_ratio * w * m
        self.ki[:] = self.kp * (g.integral_ratio * w)
        a_max = g.decel_torque_fraction * self.torque_limit / m  # [rad/s²]
        self.stop_time = min(float(np.max(np.abs(v) / a_max)), g.max_stop_time_s)
        self.q0[:] = q
        self.v0[:] = v
        self.integral[:] = 0.0
        if tau_static is not None and np.shape(tau_static) == (model.nv,) \
                and np.all(np.isfinite(tau_static)):
            gravity = pin.computeGeneralizedGravity(model, self.data, q)
            np.clip(np.asarray(tau_static, dtype=float) - gravity, self._neg_bound, self._bound,
                    out=self.integral)
        self.elapsed = 0.0
        self._reference()
        self.started = True

    @property
    def stopped(self) -> bool:
        """True once the reference is at rest (t ≥ T)."""
        return self.started and self.elapsed >= self.stop_time

    def _reference(self) -> None:
        """q_ref, v_ref at :attr:`elapsed` (the deceleration profile)."""
        t, T = self.elapsed, self.stop_time
        if T <= 0.0:
            s, rate = 0.0, 0.0
        elif t < T:
            s, rate = t - t * t / (2.0 * T), 1.0 - t / T
        else:
            s, rate = 0.5 * T, 0.0
        np.multiply(self.v0, rate, out=self.v_ref)
        if self._euclidean:
            np.multiply(self.v0, s, out=self._tmp)
            np.add(self.q0, self._tmp, out=self.q_ref)
        else:
            self.q_ref[:] = pin.integrate(self.model, self.q0, self.v0 * s)

    def _position_error(self, q: np.ndarray) -> np.ndarray:
        if self._euclidean:
            return np.subtract(self.q_ref, q, out=self._e)
        self._e[:] = pin.difference(self.model, q, self.q_ref)
        return self._e

    def torque(self, q: np.ndarray, v: np.ndarray, dt: float, out: np.ndarray) -> np.ndarray:
        """The stop torque at a trusted sample (q, v), advancing the stop by ``dt`` [s].

        τ = ĝ(q) + K (q_ref − q) + D (v_ref − v) + τ_i, clipped to the torque limit; a
        non-finite result (a broken model) gives zero torque. Returns ``out``.
        """
        if dt > 0.0:
            self.elapsed += dt
            self._reference()
        e = self._position_error(q)
        if dt > 0.0:
            np.multiply(self.ki, e, out=self._tmp)
            self._tmp *= dt
            self.integral += self._tmp
            np.clip(self.integral, self._neg_bound, self._bound, out=self.integral)
        out[:] = pin.computeGeneralizedGravity(self.model, self.data, q)
        np.multiply(self.kp, e, out=self._tmp)
        out += self._tmp
        np.subtract(self.v_ref, v, out=self._tmp)
        self._tmp *= self.kd
        out += self._tmp
        out += self.integral
        return self._finish(out)

    def hold_torque(self, dt: float, out: np.ndarray) -> np.ndarray:
        """The torque when the sample cannot be trusted: ĝ(q_ref) + τ_i, the integral frozen
        (no feedback on a value that is not there); the stop's time still advances."""
        if dt > 0.0:
            self.elapsed += dt
            self._reference()
        out[:] = pin.computeGeneralizedGravity(self.model, self.data, self.q_ref)
        out += self.integral
        return self._finish(out)

    def _finish(self, out: np.ndarray) -> np.ndarray:
        np.clip(out, self._neg_limit, self.torque_limit, out=out)
        if not np.isfinite(out, out=self._finite).all():
            out[:] = 0.0
        return out
