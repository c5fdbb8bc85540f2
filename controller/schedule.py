"""Gain scheduling of the compensator on contact (paper §IV(4), SPEC §5).

The compensator U_c closes a loop through the wrist force sensor, so its gains that are fine in
free space can make contact with a stiff object unstable (``bench/contact.py`` finds where). The
paper's strategy: keep the compensator gains low during the contact transient and raise them
gradually once steady contact is confirmed. :class:`GainSchedule` turns the measured force into a
gain scale ``s`` that multiplies (K_p, K_v, K_i) — pure maths, fed the force and the period::

    f̄_k   = f̄_(k−1) + α (|F_k| − f̄_(k−1)),    α = 1 − exp(−2π f_c dt)     filtered magnitude [N]
    ḟ_k   = (f̄_k − f̄_(k−1)) / dt                                            force rate [N/s]

Phases (``phase``):

``"free"``       no contact (f̄ < ``contact_force``); target s = ``free_scale``.
``"transient"``  entered when contact starts (f̄ crosses ``contact_force``), when |ḟ| exceeds
                 ``rate_threshold``, or when in steady contact f̄ departs from its slow average by
                 more than ``force_change``; target s = ``transient_scale``. Left after |ḟ| stayed
                 below ``steady_rate`` for ``steady_time``: to ``"steady"`` if in contact, to
                 ``"free"`` otherwise.
``"steady"``     confirmed steady contact; target s = min(``contact_scale``, cap).

The scale moves towards its target at a bounded rate, never in a step: down at
``(max level − transient_scale)/drop_time``, up at ``|target − transient_scale|/rise_time``. So
the torque of the compensator changes continuously (the controller also rescales the integral
state so that K_i ∫e is continuous, see ``ImpedanceController``).

**Oscillation back-off [choice].** If a transient is detected in ``"steady"`` while the scale has
risen above ``transient_scale`` (the onset of a contact oscillation as the gains rise past the
stability limit), the contact level is capped at ``oscillation_backoff`` × that scale until the
contact ends. This realises "low gains against rigid objects, high against soft" without knowing
the stiffness; None disables it.

Contact ends when f̄ falls below ``release_ratio × contact_force`` (hysteresis).
"""

from __future__ import annotations

import math

import numpy as np

from controller.errors import InvalidGainError

__all__ = ["GainSchedule", "PHASES"]

PHASES: tuple[str, ...] = ("free", "transient", "steady")
_FREE, _TRANSIENT, _STEADY = 0, 1, 2


def _check(name: str, value: float, low: float = 0.0, strict: bool = True) -> float:
    v = float(value)
    ok = math.isfinite(v) and (v > low if strict else v >= low)
    if not ok:
        raise InvalidGainError(name, value, f"must be finite and {'>' if strict else '>='} {low:g}")
    return v


class GainSchedule:
    """Compensator gain scale from the measured contact force (no clock: fed ``dt``).

    Args:
        free_scale: Scale in free motion (dimensionless, > 0).
        transient_scale: The safe scale during a contact transient (> 0).
        contact_scale: Scale reached in confirmed steady contact (> 0).
        contact_force: |F| above which the endpoint is in contact [N].
        release_ratio: Contact ends below ``release_ratio × contact_force`` (0 < r < 1).
        rate_threshold: |ḟ| above which a transient is detected [N/s].
        steady_rate: |ḟ| below which the force counts as steady [N/s] (≤ ``rate_threshold``).
        steady_time: How long the force must stay steady to confirm steady contact [s].
        force_change: In steady contact, a departure of f̄ from its slow average (time constant
            ``steady_time``) larger than this is a transient [N]; None: only the rate counts.
        rise_time: Duration of the ramp from ``transient_scale`` to the target [s].
        drop_time: Duration of the ramp from the largest level down to ``transient_scale`` [s]
            (short, but not zero: no torque jump).
        force_filter_hz: Cut-off of the low-pass filter on |F| [Hz].
        oscillation_backoff: Cap factor after an oscillation onset in steady contact (0 < b < 1),
            or None.

    Raises:
        InvalidGainError: A value out of range (the message names it).
    """

    def __init__(
        self,
        free_scale: float = 1.0,
        transient_scale: float = 0.2,
        contact_scale: float = 1.0,
        *,
        contact_force: float = 2.0,
        release_ratio: float = 0.5,
        rate_threshold: float = 60.0,
        steady_rate: float = 20.0,
        steady_time: float = 0.3,
        force_change: float | None = 5.0,
        rise_time: float = 1.0,
        drop_time: float = 0.02,
        force_filter_hz: float = 20.0,
        oscillation_backoff: float | None = 0.5,
    ) -> None:
        self.free_scale = _check("free_scale", free_scale)
        self.transient_scale = _check("transient_scale", transient_scale)
        self.contact_scale = _check("contact_scale", contact_scale)
        self.contact_force = _check("contact_force [N]", contact_force)
        self.release_ratio = _check("release_ratio", release_ratio)
        if self.release_ratio >= 1.0:
            raise InvalidGainError("release_ratio", release_ratio, "must be < 1 (hysteresis)")
        self.rate_threshold = _check("rate_threshold [N/s]", rate_threshold)
        self.steady_rate = _check("steady_rate [N/s]", steady_rate)
        if self.steady_rate > self.rate_threshold:
            raise InvalidGainError("steady_rate [N/s]", steady_rate, "must be <= rate_threshold")
        self.steady_time = _check("steady_time [s]", steady_time)
        self.force_change = None if force_change is None else _check("force_change [N]", force_change)
        self.rise_time = _check("rise_time [s]", rise_time)
        self.drop_time = _check("drop_time [s]", drop_time)
        self.force_filter_hz = _check("force_filter_hz [Hz]", force_filter_hz)
        if oscillation_backoff is not None:
            b = _check("oscillation_backoff", oscillation_backoff)
            if b >= 1.0:
                raise InvalidGainError("oscillation_backoff", oscillation_backoff, "must be < 1 or None")
        self.oscillation_backoff = None if oscillation_backoff is None else float(oscillation_backoff)
        top = max(self.free_scale, self.contact_scale, self.transient_scale)
        self._drop_rate = (top - self.transient_scale) / self.drop_time
        if self._drop_rate <= 0.0:
            self._drop_rate = math.inf
        self.reset()

    # ------------------------------------------------------------------------------------------
    def reset(self, force: float = 0.0) -> None:
        """Start in free motion (or in contact, if |force| ≥ contact_force, as a transient)."""
        f = abs(float(force))
        self._f = f
        self._f_slow = f
        self.force_rate = 0.0
        self._quiet = 0.0
        self._cap = math.inf
        self.contact = f >= self.contact_force
        self._phase = _TRANSIENT if self.contact else _FREE
        self.scale = self.transient_scale if self.contact else self.free_scale
        self.transients = 0  # transients detected since reset

    @property
    def phase(self) -> str:
        """``"free"``, ``"transient"`` or ``"steady"``."""
        return PHASES[self._phase]

    @property
    def force(self) -> float:
        """Filtered force magnitude f̄ [N]."""
        return self._f

    @property
    def target(self) -> float:
        """The scale the schedule is moving towards now."""
        if self._phase == _TRANSIENT:
            return self.transient_scale
        if self._phase == _STEADY:
            return min(self.contact_scale, self._cap)
        return self.free_scale

    def update(self, force: float, dt: float) -> float:
        """Advance one control cycle; returns the gain scale s for this cycle.

        Args:
            force: Magnitude of the measured contact force |F| [N] (a scalar; the controller
                passes the norm of the task force).
            dt: Period since the previous cycle [s]; 0 leaves the state unchanged.
        """
        if not dt > 0.0:
            return self.scale
        f = abs(force)
        alpha = 1.0 - math.exp(-2.0 * math.pi * self.force_filter_hz * dt)
        f_new = self._f + alpha * (f - self._f)
        rate = (f_new - self._f) / dt
        self._f = f_new
        self.force_rate = rate
        if self.contact:
            if f_new < self.release_ratio * self.contact_force:
                self.contact = False
        elif f_new >= self.contact_force:
            self.contact = True
            self._enter_transient()
        fast = abs(rate) > self.rate_threshold
        phase = self._phase
        if phase == _STEADY:
            beta = 1.0 - math.exp(-dt / self.steady_time)
            self._f_slow += beta * (f_new - self._f_slow)
            jump = self.force_change is not None and abs(f_new - self._f_slow) > self.force_change
            if fast or jump or not self.contact:
                if (fast or jump) and self.contact and self.oscillation_backoff is not None \
                        and self.scale > self.transient_scale:
                    self._cap = max(self.transient_scale, self.oscillation_backoff * self.scale)
                self._enter_transient()
        elif phase == _FREE:
            if fast:
                self._enter_transient()
        if self._phase == _TRANSIENT:
            if abs(rate) < self.steady_rate:
                self._quiet += dt
            else:
                self._quiet = 0.0
            if self._quiet >= self.steady_time:
                if self.contact:
                    self._phase = _STEADY
                    self._f_slow = f_new
                else:
                    self._phase = _FREE
                    self._cap = math.inf

        # Rate-limited move towards the target (no step in the scale).
        target = self.target
        s = self.scale
        if target < s:
            s = max(target, s - self._drop_rate * dt)
        elif target > s:
            span = abs(target - self.transient_scale)
            up = math.inf if span == 0.0 else span / self.rise_time
            s = min(target, s + up * dt)
        self.scale = s
        return s

    #: Size of the state vector of :meth:`save_state` / :meth:`restore_state`.
    STATE_SIZE = 9
    _STATE = ("_f", "_f_slow", "force_rate", "_quiet", "_cap", "contact", "_phase", "scale",
              "transients")

    def save_state(self, out: np.ndarray) -> None:
        """Write the schedule's state into ``out`` (STATE_SIZE,), allocation-free (the controller
        puts it back with :meth:`restore_state` when it refuses a cycle)."""
        for i, name in enumerate(self._STATE):
            out[i] = getattr(self, name)

    def restore_state(self, saved: np.ndarray) -> None:
        """The state written by :meth:`save_state`."""
        self._f, self._f_slow, self.force_rate, self._quiet, self._cap = (
            float(x) for x in saved[:5])
        self.contact = bool(saved[5])
        self._phase = int(saved[6])
        self.scale = float(saved[7])
        self.transients = int(saved[8])

    def _enter_transient(self) -> None:
        if self._phase != _TRANSIENT:
            self.transients += 1
        self._phase = _TRANSIENT
        self._quiet = 0.0

    def __repr__(self) -> str:
        return (
            f"GainSchedule(free={self.free_scale:g}, transient={self.transient_scale:g}, "
            f"contact={self.contact_scale:g}; contact ≥ {self.contact_force:g} N, "
            f"|ḟ| > {self.rate_threshold:g} N/s transient, < {self.steady_rate:g} N/s for "
            f"{self.steady_time:g} s steady; rise {self.rise_time:g} s, drop {self.drop_time:g} s; "
            f"phase={self.phase!r}, s={self.scale:.4g})"
        )
