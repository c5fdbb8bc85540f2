"""Contact stability of one task axis: closed-loop poles, root locus, critical gain scale (SPEC §5).

The paper (§IV(4), Fig. 7) warns that the compensator U_c closes a loop through the wrist force
sensor, which is not collocated with the actuators, so raising its gains makes contact with a stiff
environment unstable. This module builds a linearised model of one task axis in contact and finds
where that happens: the closed-loop poles as the compensator gains are scaled by ``s``
(``K_p, K_v, K_i → s K_p, s K_v, s K_i``), and the critical scale :math:`s^*(k_e)` at which the
first pole crosses into the right half-plane.

Model (one axis u, x measured into the environment, deviations from the contact equilibrium; the
target trajectory is constant, :math:`X_d = \\dot X_d = \\ddot X_d = 0`)::

    arm          m ẍ = f_a + f_e                          m = m_eff along u (from Λ, Pinocchio)
    environment  f_e = −k_e x − b_e ẋ                     force ON the arm, always in contact
    sensor       T_s ḟ_s = f_e − f_s                      first-order (None: f_s = f_e)
    acc. estim.  T_a â'  = ẍ − â                          first-order (None: â = ẍ)
    actuator     T_τ ḟ_a = f_d − f_a                      20 Hz torque lag
    delay        f_d = Padé₁(f_cmd, T_d)                   optional computation/ZOH delay
    law (2)-(5)  f_cmd = m̂ â + M_o(0 − â) + B_o(0 − ẋ) + K_o(0 − x)            (U_o, acc. feedback)
                       + s [K_p (x_m − x) + K_v (ẋ_m − ẋ) + K_i ξ]              (U_c)
    reference (6) M_o ẍ_m + B_o ẋ_m + K_o x_m = f_s,       ξ̇ = x_m − x  (PID only)

with m̂ the controller model's effective mass (m̂ = m for an exact model). The term
:math:`\\hat m \\hat a` is the model-based compensation :math:`\\hat M \\hat a` of eq. 2 seen at
the endpoint (:math:`J M^{-1} \\hat M \\hat a = J \\hat a` for :math:`\\hat M = M`). With an
ideal actuator and estimator the mass cancels and the loop is exactly the target impedance plus
the compensator; the 20 Hz lag, the estimator and the sensor are what make contact go unstable.

The gain scale enters through one row, so the state matrix is affine and rank-one in s:
:math:`A(s) = A_0 + s\\, b c` — a classic single-input root locus of the loop
:math:`L(\\lambda) = c (\\lambda I - A_0)^{-1} b`. Its finite zeros (:func:`loop_zeros`) are where
closed-loop poles go as s → ∞; a zero in the right half-plane means that high compensator gains
are unstable whatever else is done — the paper's "zero moves into the instability region".

Only the U_c loop passes through the force sensor; with s = 0 the loop is the conventional
torque-based impedance control, whose contact stability depends on joint motion only.

By default the model is sampled (1 kHz, exactly the law's discrete update, see :func:`state_space`);
``sample_period_s=None`` gives the continuous model above.

What it finds for the paper's vertical axis on artra2 (m = 1.30 kg with armature, m̂ = 1.185 kg,
PD 2.0 Hz / ζ 0.7, 20 Hz lag, 40 Hz acceleration filter, ideal sensor, ζ_e = 0.05): the design
gains are far inside the stable region; s* ≈ 104 for k_e ≤ 10⁴ N/m, falling to 84 at 10⁵ N/m.
The branch that crosses is a pair at 80–130 Hz set by the sampled K_v loop; with a rigid arm and
an ideal sensor no loop zero enters the right half-plane. A force-sensor lag does put one there
(100 Hz sensor, continuous model: zeros at 23 ± 214j rad/s for k_e = 10⁵ N/m), which is the
paper's mechanism: then s* falls sharply with k_e.

**The matched simulation axis and the dip near 6.5·10³ N/m.** For the axis the nonlinear check
uses (:func:`matched_axis`: artra2, m = 0.779 kg, m̂ = 0.670 kg, PID, 50 Hz sensor low-pass),
s* is 53.0, 53.7, 54.2 at k_e = 10³, 3·10³, 6·10³ N/m, then 14.2 at 7·10³, 10.9 at 10⁴,
11.4 at 2·10⁴, 14.5 at 5·10⁴ and 17.3 at 10⁵. The sharp drop is a change of which pole pair
crosses, and it is physical (in the model; the simulation agrees within 1–9 %, see
:func:`simulated_boundary`):

- below it, the pair that crosses is at ≈ 88 Hz (552 rad/s at s*), the sampled velocity loop
  (s K_v on 0.78 kg through the 20 Hz lag, the 40 Hz estimator and the 1 ms sample), nearly
  independent of k_e: not a contact instability;
- the contact branch (10–21 Hz) ends, as s → ∞, at a complex pair of loop zeros. These are the
  zero dynamics "X follows X_m": the virtual reference (M_o, B_o, K_o) driven through the lagging
  sensor by the wall, :math:`(M_o\\lambda^2 + B_o\\lambda + K_o)(1 + \\lambda/\\omega_s) +
  k_e + b_e\\lambda = 0`, unstable when :math:`k_e` exceeds roughly
  :math:`\\omega_s (B_o + b_e)` (Routh; continuous estimate 5.2·10³ N/m, the sampled model's
  zeros cross at 6.6·10³ N/m: −0.03 + 57.1j at 6.5·10³, +0.22 + 59.1j at 7·10³ rad/s). Below
  that stiffness the contact branch never crosses; above it, it crosses at a finite s, and that
  s* falls abruptly to ≈ 11 — the paper's "zero moves into the instability region" (Fig. 7);
- above ≈ 1.3·10⁴ N/m s* rises slowly again (17.3 at 10⁵) because with ζ_e fixed the wall's
  damping b_e = 2 ζ_e √(k_e m) grows and the branch starts further left.

Near 10⁴ N/m the contact branch is flat in s (σ changes by ≈ 0.3 s⁻¹ per unit of s), so the
boundary is only as good as the growth-rate estimate; :func:`identify_modes` recovers the model's
σ to within 0.03 s⁻¹ there (σ = −0.86 vs −0.83 s⁻¹ at 0.8 s*, +0.48 vs +0.51 s⁻¹ at 1.2 s*).
An earlier estimate (slope of the peak-to-peak force in 50 ms windows over 0.6 s) reported
growth at 0.8 s*: the window was half the 10 Hz period and the p-p was dominated by the
decaying non-oscillating modes (−4.9 and −6.6 s⁻¹).

The analysis functions take plain numbers (:class:`ContactAxis`, :class:`Environment`) so that a
simulation can call :func:`critical_gain_scale` with the parameters of its arm and wall and compare
the nonlinear boundary with the prediction.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from bench.args import int_range, nonnegative_float, output_dir, output_file, positive_float
from controller.analysis import inverse_mass_matrix
from controller.errors import ConfigError, InvalidGainError

__all__ = [
    "ContactAxis",
    "Environment",
    "StateSpace",
    "effective_mass",
    "state_space",
    "state_matrix",
    "closed_loop_poles",
    "stability_margin",
    "root_locus",
    "loop_zeros",
    "critical_gain_scale",
    "critical_gain_curve",
    "identify_modes",
    "growth_rate",
    "analyse",
    "add_parser",
]

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

#: Default actuator torque-control bandwidth [Hz] (the paper's actuator, SPEC §4).
ACTUATOR_BANDWIDTH_HZ = 20.0
#: Default force-sensor / wrench-filter bandwidth [Hz]: None, an ideal sensor, as the law has no
#: wrench filter; a stiff sensor spring with a light tool resonates far above the loop bandwidth.
SENSOR_BANDWIDTH_HZ: float | None = None
#: Default cut-off of the acceleration estimator [Hz] (controller/law.py's default).
ACCEL_FILTER_HZ = 40.0
#: Default control period [s] (1 kHz).
SAMPLE_PERIOD_S = 1e-3
#: Default environment damping ratio, relative to sqrt(k_e m) **[choice]**.
ENV_DAMPING_RATIO = 0.05


def _positive(name: str, value: float, allow_zero: bool = False) -> float:
    v = float(value)
    ok = math.isfinite(v) and (v >= 0.0 if allow_zero else v > 0.0)
    if not ok:
        raise InvalidGainError(name, value, "must be finite and " + (">= 0" if allow_zero else "> 0"))
    return v


def _optional_positive(name: str, value: float | None) -> float | None:
    return None if value is None else _positive(name, value)


@dataclass(frozen=True)
class ContactAxis:
    """One task axis of the arm under the control law, as the linear model sees it.

    Attributes:
        mass: Effective mass of the plant along the axis, m [kg] (see :func:`effective_mass`).
        inertia: Target inertia M_o [kg].
        damping: Target damping B_o [N·s/m].
        stiffness: Target stiffness K_o [N/m].
        kp: Compensator K_p [N/m] (at gain scale 1).
        kv: Compensator K_v [N·s/m].
        ki: Compensator K_i [N/(m·s)]; 0 gives the PD compensator (Fig. 7 is PD).
        model_mass: The controller model's effective mass m̂ [kg]; None means m̂ = m.
        actuator_bandwidth_hz: First-order torque-lag bandwidth [Hz] (20 Hz: the paper's arm).
        sensor_bandwidth_hz: First-order force-sensor/filter bandwidth [Hz]; None: ideal.
        accel_filter_hz: First-order acceleration-estimator bandwidth [Hz]; None: ideal (â = ẍ).
        delay_s: Extra delay [s] in the continuous model (first-order Padé); 0: none. Ignored
            by the sampled model, whose delays are exact.
        sample_period_s: Control period [s] (1 ms: the project's default). The sampled model
            is the exact discretisation of the law as ``controller/law.py`` runs it (see
            :func:`state_space`). None: the continuous-time model (with ``accel_filter_hz``
            then a continuous first-order filter of the true acceleration).

    Raises:
        InvalidGainError: A value is negative, zero where it must not be, or not finite.
    """

    mass: float
    inertia: float
    damping: float
    stiffness: float
    kp: float
    kv: float
    ki: float = 0.0
    model_mass: float | None = None
    actuator_bandwidth_hz: float = ACTUATOR_BANDWIDTH_HZ
    sensor_bandwidth_hz: float | None = SENSOR_BANDWIDTH_HZ
    accel_filter_hz: float | None = ACCEL_FILTER_HZ
    delay_s: float = 0.0
    sample_period_s: float | None = SAMPLE_PERIOD_S
    sensor_delay_steps: int = 0

    def __post_init__(self) -> None:
        for name, allow_zero in (
            ("mass", False), ("inertia", False), ("damping", True), ("stiffness", True),
            ("kp", True), ("kv", True), ("ki", True), ("actuator_bandwidth_hz", False),
            ("delay_s", True),
        ):
            object.__setattr__(self, name, _positive(name, getattr(self, name), allow_zero))
        for name in ("model_mass", "sensor_bandwidth_hz", "accel_filter_hz", "sample_period_s"):
            object.__setattr__(self, name, _optional_positive(name, getattr(self, name)))

    @classmethod
    def from_design(
        cls,
        mass: float,
        inertia: float = 2.0,
        frequency_hz: float = 1.0,
        damping_ratio: float = 0.4,
        comp_frequency_hz: float = 2.0,
        comp_damping_ratio: float = 0.7,
        mode: Literal["pd", "pid"] = "pd",
        integral_ratio: float = 0.25,
        **model: Any,
    ) -> ContactAxis:
        """Build the axis from what a user specifies (SPEC §3), with the project's gain design.

        Defaults are the paper's vertical axis (2.0 kg, 1.0 Hz, ζ = 0.4) and compensator (2.0 Hz,
        ζ_c = 0.7): K_o = 78.96 N/m, B_o = 10.05 N·s/m, K_p = 236.9 N/m, K_v = 25.13 N·s/m (PD).

        Args:
            mass: Plant effective mass m [kg].
            inertia: M_o [kg].
            frequency_hz: Target natural frequency [Hz].
            damping_ratio: Target damping ratio.
            comp_frequency_hz: Error-dynamics natural frequency ω_c/2π [Hz].
            comp_damping_ratio: Error-dynamics damping ratio ζ_c.
            mode: ``"pd"`` or ``"pid"`` (the PID third pole at integral_ratio · ω_c).
            integral_ratio: ω_i / ω_c for PID.
            **model: Further :class:`ContactAxis` fields (model_mass, bandwidths, delay_s).

        Raises:
            InvalidGainError: From the gain design (e.g. error dynamics slower than the target).
        """
        from controller.gains import CompensatorGains, TargetImpedance

        if mode not in ("pd", "pid"):
            raise InvalidGainError("mode", mode, "choose one of: pd, pid")
        imp = TargetImpedance.from_frequency(
            inertia=inertia, frequency_hz=frequency_hz, damping_ratio=damping_ratio
        )
        comp = CompensatorGains.design(
            imp, frequency_hz=comp_frequency_hz, damping_ratio=comp_damping_ratio,
            integral_ratio=integral_ratio,
        )
        kp, kv, ki = comp.for_mode(mode)
        return cls(
            mass=mass, inertia=float(imp.inertia[0]), damping=float(imp.damping[0]),
            stiffness=float(imp.stiffness[0]), kp=float(kp[0]), kv=float(kv[0]), ki=float(ki[0]),
            **model,
        )

    @property
    def pid(self) -> bool:
        """True when the integral term is present (adds the state ξ)."""
        return self.ki > 0.0

    def __repr__(self) -> str:
        mm = "m" if self.model_mass is None else f"{self.model_mass:.4g} kg"
        return (
            f"ContactAxis(m={self.mass:.4g} kg, m̂={mm}, M_o={self.inertia:.4g} kg, "
            f"B_o={self.damping:.4g} N·s/m, K_o={self.stiffness:.4g} N/m, K_p={self.kp:.4g} N/m, "
            f"K_v={self.kv:.4g} N·s/m, K_i={self.ki:.4g} N/(m·s), "
            f"actuator {self.actuator_bandwidth_hz:g} Hz, sensor {self.sensor_bandwidth_hz} Hz, "
            f"acc. filter {self.accel_filter_hz} Hz, delay {self.delay_s:g} s)"
        )


@dataclass(frozen=True)
class Environment:
    """A linear spring-damper environment in contact with the endpoint.

    Attributes:
        stiffness: k_e [N/m], > 0 (about 10³ soft to 10⁵ rigid).
        damping: b_e [N·s/m], >= 0.
    """

    stiffness: float
    damping: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "stiffness", _positive("environment stiffness", self.stiffness))
        object.__setattr__(self, "damping", _positive("environment damping", self.damping, True))

    @classmethod
    def with_damping_ratio(cls, stiffness: float, damping_ratio: float, mass: float) -> Environment:
        """b_e = 2 ζ_e sqrt(k_e m): damping ratio ζ_e of the contact resonance with mass m [kg]."""
        k = _positive("environment stiffness", stiffness)
        z = _positive("environment damping_ratio", damping_ratio, True)
        return cls(k, 2.0 * z * math.sqrt(k * _positive("mass", mass)))

    def __repr__(self) -> str:
        return f"Environment(k_e={self.stiffness:.4g} N/m, b_e={self.damping:.4g} N·s/m)"


def effective_mass(
    model: pin.Model,
    data: pin.Data,
    q: FloatArray,
    frame_id: int,
    axis: Sequence[float] | FloatArray,
    kind: Literal["mobility", "task"] = "mobility",
    rows: Sequence[int] = (0, 1, 2),
) -> float:
    """Effective mass of the arm at the control point along a world direction [kg].

    With :math:`\\Lambda^{-1} = J M^{-1} J^T` (J: world-aligned, ``rows`` of the frame Jacobian,
    :math:`M^{-1}` from ``pin.computeMinverse``, armature included) and a unit direction u:

    - ``"mobility"``: :math:`m = 1 / (u^T \\Lambda^{-1} u)` — the mass a force along u
      accelerates along u when the other directions are free. No matrix is inverted; it is
      finite everywhere and grows without bound towards a singular direction.
    - ``"task"``: :math:`m = u^T \\Lambda u`, :math:`\\Lambda = (J M^{-1} J^T)^{-1}` — the
      task-space inertia (other task directions held); requires a non-singular pose.

    Args:
        model: Pinocchio model (the plant's, for the plant mass; the controller's for m̂).
        data: Its data.
        q: Configuration (nq,).
        frame_id: Control-point frame id.
        axis: Direction (len(rows),) in the task rows' coordinates; normalised here.
        kind: ``"mobility"`` or ``"task"``.
        rows: Rows of the 6-D frame Jacobian forming the task (default: linear x, y, z).

    Raises:
        ConfigError: Zero/ill-shaped axis, unknown kind, or a singular Λ⁻¹ for ``"task"``.
    """
    u = np.asarray(axis, dtype=np.float64)
    idx = list(rows)
    if u.shape != (len(idx),) or not np.all(np.isfinite(u)) or float(np.linalg.norm(u)) == 0.0:
        raise ConfigError("axis", f"= {axis!r} must be a non-zero vector of {len(idx)} components")
    u = u / np.linalg.norm(u)
    lam_inv = _lambda_inv(model, data, q, frame_id, idx)
    if kind == "mobility":
        mob = float(u @ lam_inv @ u)
        return math.inf if mob <= 0.0 else 1.0 / mob
    if kind == "task":
        cond = np.linalg.cond(lam_inv)
        if not math.isfinite(cond) or cond > 1e10:
            raise ConfigError("q", f"task-space inertia is singular here (cond(Λ⁻¹) = {cond:.3g})")
        return float(u @ np.linalg.solve(lam_inv, u))
    raise ConfigError("kind", f"= {kind!r} is not one of ('mobility', 'task')")


def _lambda_inv(model: pin.Model, data: pin.Data, q: FloatArray, frame_id: int,
                rows: Sequence[int]) -> FloatArray:
    """Λ⁻¹ = J M⁻¹ Jᵀ: J the ``rows`` of the world-aligned frame Jacobian, M⁻¹ with armature."""
    minv = inverse_mass_matrix(model, data, q)
    J = pin.computeFrameJacobian(model, data, q, frame_id, pin.LOCAL_WORLD_ALIGNED)[list(rows)]
    return J @ minv @ J.T


@dataclass(frozen=True)
class StateSpace:
    """The closed loop of one contact axis, affine and rank-one in the gain scale s.

    Continuous (``dt is None``): :math:`\\dot z = (A_0 + s\\, b c)\\, z`.
    Sampled: :math:`z_{k+1} = (A_0 + s\\, b c)\\, z_k` with period ``dt``.

    Attributes:
        a0: (n, n) state (or transition) matrix at gain scale 0 (conventional impedance control).
        b: (n,) where the compensator output enters.
        c: (n,) the compensator output at scale 1, U_c = c z [N].
        states: Names of the n states.
        dt: Sample period [s], or None for continuous time.
    """

    a0: FloatArray
    b: FloatArray
    c: FloatArray
    states: tuple[str, ...]
    dt: float | None = None

    def matrix(self, gain_scale: float) -> FloatArray:
        """A(s) = A_0 + s b cᵀ."""
        return self.a0 + gain_scale * np.outer(self.b, self.c)

    def to_continuous(self, eig: ComplexArray) -> ComplexArray:
        """Eigenvalues as continuous-time poles [1/s]: λ itself, or log(z)/dt when sampled.

        Eigenvalues z = 0 of a sampled model (pure delays) map to -inf and are dropped.
        """
        if self.dt is None:
            return eig.astype(np.complex128)
        eig = eig[np.abs(eig) > 1e-12]
        return (np.log(eig.astype(np.complex128)) / self.dt).astype(np.complex128)

    def margin(self, gain_scale: float) -> float:
        """max Re λ [1/s] (continuous) or log(max |z|)/dt (sampled): < 0 is stable."""
        eig = np.linalg.eigvals(self.matrix(gain_scale))
        if self.dt is None:
            return float(eig.real.max())
        rho = float(np.abs(eig).max())
        return -math.inf if rho == 0.0 else math.log(rho) / self.dt

    def tolerance(self) -> float:
        """Margin below which a pole counts as not unstable (eigenvalue round-off) [1/s]."""
        if self.dt is None:
            return 1e-9 * max(1.0, float(np.abs(self.a0).max()))
        return 1e-9 / self.dt


def _expm(a: FloatArray) -> FloatArray:
    """Matrix exponential by scaling and squaring with a degree-16 Taylor series (numpy only)."""
    norm = float(np.abs(a).sum(axis=1).max())
    k = max(0, int(math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0)
    x = a / (2.0**k)
    term = np.eye(a.shape[0])
    out = term.copy()
    for i in range(1, 17):
        term = term @ x / i
        out = out + term
    for _ in range(k):
        out = out @ out
    return out


def _selector(index: dict[str, int], name: str) -> FloatArray:
    """The row vector that picks state ``name`` out of a state laid out by ``index``."""
    r = np.zeros(len(index))
    r[index[name]] = 1.0
    return r


def _continuous(axis: ContactAxis, env: Environment) -> StateSpace:
    names = ["x", "xdot", "f_a"]
    if axis.accel_filter_hz is not None:
        names.append("a_hat")
    if axis.sensor_bandwidth_hz is not None:
        names.append("f_s")
    if axis.delay_s > 0.0:
        names.append("w_delay")
    names += ["x_m", "xdot_m"]
    if axis.pid:
        names.append("xi")
    n = len(names)
    i = {name: k for k, name in enumerate(names)}
    e = functools.partial(_selector, i)

    m = axis.mass
    m_hat = axis.mass if axis.model_mass is None else axis.model_mass
    w_tau = 2.0 * math.pi * axis.actuator_bandwidth_hz
    # Algebraic signals as row vectors over the state.
    f_e = -env.stiffness * e("x") - env.damping * e("xdot")
    f_a = e("f_a")
    xdd = (f_a + f_e) / m
    a_hat = e("a_hat") if axis.accel_filter_hz is not None else xdd
    f_s = e("f_s") if axis.sensor_bandwidth_hz is not None else f_e
    # U_o with acceleration feedback, plus the model compensation m̂ â (eq. 2, 4).
    f_cmd0 = m_hat * a_hat - axis.inertia * a_hat - axis.damping * e("xdot") - axis.stiffness * e("x")
    # U_c at scale 1 (eq. 5).
    c = axis.kp * (e("x_m") - e("x")) + axis.kv * (e("xdot_m") - e("xdot"))
    if axis.pid:
        c = c + axis.ki * e("xi")

    a0 = np.zeros((n, n))
    b = np.zeros(n)
    a0[i["x"]] = e("xdot")
    a0[i["xdot"]] = xdd
    if axis.delay_s > 0.0:
        # First-order Padé (1 − sT/2)/(1 + sT/2): f_d = −f_cmd + 2 w,  (T/2) ẇ = f_cmd − w.
        k = 2.0 / axis.delay_s
        a0[i["w_delay"]] = k * (f_cmd0 - e("w_delay"))
        b[i["w_delay"]] = k
        a0[i["f_a"]] = w_tau * (-f_cmd0 + 2.0 * e("w_delay") - f_a)
        b[i["f_a"]] = -w_tau
    else:
        a0[i["f_a"]] = w_tau * (f_cmd0 - f_a)
        b[i["f_a"]] = w_tau
    if axis.accel_filter_hz is not None:
        a0[i["a_hat"]] = 2.0 * math.pi * axis.accel_filter_hz * (xdd - e("a_hat"))
    if axis.sensor_bandwidth_hz is not None:
        a0[i["f_s"]] = 2.0 * math.pi * axis.sensor_bandwidth_hz * (f_e - e("f_s"))
    a0[i["x_m"]] = e("xdot_m")
    a0[i["xdot_m"]] = (f_s - axis.damping * e("xdot_m") - axis.stiffness * e("x_m")) / axis.inertia
    if axis.pid:
        a0[i["xi"]] = e("x_m") - e("x")
    return StateSpace(a0=a0, b=b, c=c, states=tuple(names))


def _sampled(axis: ContactAxis, env: Environment, dt: float) -> StateSpace:
    # Plant p = [x, ẋ, f_a, (f_s)], input f_cmd held over each period (zero-order hold).
    pn = ["x", "xdot", "f_a"] + (["f_s"] if axis.sensor_bandwidth_hz is not None else [])
    npl = len(pn)
    m = axis.mass
    w_tau = 2.0 * math.pi * axis.actuator_bandwidth_hz
    ap = np.zeros((npl, npl))
    bp = np.zeros(npl)
    ap[0, 1] = 1.0
    ap[1] = [-env.stiffness / m, -env.damping / m, 1.0 / m] + [0.0] * (npl - 3)
    ap[2, 2] = -w_tau
    bp[2] = w_tau
    if axis.sensor_bandwidth_hz is not None:
        ws = 2.0 * math.pi * axis.sensor_bandwidth_hz
        ap[3] = [-ws * env.stiffness, -ws * env.damping, 0.0, -ws]
    aug = np.zeros((npl + 1, npl + 1))
    aug[:npl, :npl] = ap * dt
    aug[:npl, npl] = bp * dt
    ex = _expm(aug)
    phi, gam = ex[:npl, :npl], ex[:npl, npl]

    # Controller memory at the start of cycle k: v_prev = ẋ_(k-1), â_(k-1), δ_(k-1), δ̇_(k-1), ξ.
    cn = ["v_prev", "a_hat", "x_m", "xdot_m"] + (["xi"] if axis.pid else [])
    nd = axis.sensor_delay_steps
    dn = [f"f_delay{j}" for j in range(1, nd + 1)]  # f_s of samples k−1 ... k−d
    names = pn + cn + dn
    n = len(names)
    i = {name: k for k, name in enumerate(names)}
    e = functools.partial(_selector, i)

    x, xd = e("x"), e("xdot")
    f_now = e("f_s") if axis.sensor_bandwidth_hz is not None else (
        -env.stiffness * x - env.damping * xd
    )
    f_s = e(dn[-1]) if nd else f_now  # what the law reads at cycle k: f_s of sample k − d
    # The law's cycle k (controller/law.py), each line a row over z_k:
    alpha = (
        1.0 if axis.accel_filter_hz is None
        else 1.0 - math.exp(-2.0 * math.pi * axis.accel_filter_hz * dt)
    )
    a_new = e("a_hat") + alpha * ((xd - e("v_prev")) / dt - e("a_hat"))  # â_k
    dv_new = e("xdot_m") + dt * (
        f_s - axis.damping * e("xdot_m") - axis.stiffness * e("x_m")
    ) / axis.inertia  # δ̇_k (semi-implicit Euler of eq. 6)
    d_new = e("x_m") + dt * dv_new  # δ_k
    m_hat = axis.mass if axis.model_mass is None else axis.model_mass
    u0 = (m_hat - axis.inertia) * a_new - axis.damping * xd - axis.stiffness * x
    c = axis.kp * (d_new - x) + axis.kv * (dv_new - xd)
    xi_new = None
    if axis.pid:
        xi_new = e("xi") + dt * (d_new - x)  # ∫e updated before the torque (as in the law)
        c = c + axis.ki * xi_new

    a0 = np.zeros((n, n))
    b = np.zeros(n)
    a0[:npl] = phi @ np.eye(npl, n) + np.outer(gam, u0)
    b[:npl] = gam
    a0[i["v_prev"]] = xd
    a0[i["a_hat"]] = a_new
    a0[i["x_m"]] = d_new
    a0[i["xdot_m"]] = dv_new
    if xi_new is not None:
        a0[i["xi"]] = xi_new
    if nd:
        a0[i[dn[0]]] = f_now
        for j in range(1, nd):
            a0[i[dn[j]]] = e(dn[j - 1])
    return StateSpace(a0=a0, b=b, c=c, states=tuple(names), dt=dt)


def state_space(axis: ContactAxis, env: Environment) -> StateSpace:
    """Assemble the linear closed loop of one axis in contact.

    Continuous model (``axis.sample_period_s is None``), the equations of the module docstring.
    States: x [m], ẋ [m/s], f_a [N] (actuator force at the endpoint), then as configured
    â [m/s²] (estimator), f_s [N] (sensor), w [N] (Padé delay), x_m [m], ẋ_m [m/s], ξ [m·s] (PID).

    Sampled model (default, period T): the plant (arm, environment, actuator lag, sensor) is
    discretised exactly under a zero-order hold of the command, and the controller is the law's
    own update, cycle k reading :math:`x_k, \\dot x_k, f_{s,k}`::

        â_k   = â_(k−1) + α ((ẋ_k − ẋ_(k−1))/T − â_(k−1)),   α = 1 − exp(−2π f_a T)
        ẋ_m,k = ẋ_m,(k−1) + T (f_s,k − B_o ẋ_m,(k−1) − K_o x_m,(k−1)) / M_o        (eq. 6)
        x_m,k = x_m,(k−1) + T ẋ_m,k
        ξ_k   = ξ_(k−1) + T (x_m,k − x_k)                                            (PID)
        f_k   = (m̂ − M_o) â_k − B_o ẋ_k − K_o x_k + s [K_p (x_m,k − x_k) + K_v (ẋ_m,k − ẋ_k) + K_i ξ_k]

    (x_m, ẋ_m are deviations from X_d). States: the plant's, then ẋ_(k−1), â_(k−1), x_m, ẋ_m, ξ.
    """
    if axis.sample_period_s is None:
        return _continuous(axis, env)
    return _sampled(axis, env, axis.sample_period_s)


def state_matrix(axis: ContactAxis, env: Environment, gain_scale: float) -> FloatArray:
    """Closed-loop state (or transition) matrix A(s), compensator gains scaled by ``gain_scale``."""
    return state_space(axis, env).matrix(_positive("gain_scale", gain_scale, allow_zero=True))


def closed_loop_poles(axis: ContactAxis, env: Environment, gain_scale: float) -> ComplexArray:
    """Closed-loop poles [1/s] (log(z)/T for the sampled model), by decreasing real part."""
    ss = state_space(axis, env)
    poles = ss.to_continuous(
        np.linalg.eigvals(ss.matrix(_positive("gain_scale", gain_scale, True))).astype(np.complex128))
    return poles[np.argsort(-poles.real, kind="stable")]


def stability_margin(axis: ContactAxis, env: Environment, gain_scale: float) -> float:
    """Largest real part of the closed-loop poles [1/s]; < 0 is asymptotically stable."""
    return state_space(axis, env).margin(_positive("gain_scale", gain_scale, allow_zero=True))


def root_locus(
    axis: ContactAxis, env: Environment, gain_scales: Sequence[float] | FloatArray
) -> ComplexArray:
    """Closed-loop poles [1/s] for each gain scale, shape (len(gain_scales), n), branches matched.

    Consecutive pole sets are paired by nearest neighbour so that column j follows one branch of
    the locus. Sampled-model poles are mapped to λ = log(z)/T (z = 0 poles dropped).
    """
    return _root_locus(state_space(axis, env), gain_scales)


def _root_locus(ss: StateSpace, gain_scales: Sequence[float] | FloatArray) -> ComplexArray:
    """:func:`root_locus` of an assembled closed loop."""
    scales = np.asarray(gain_scales, dtype=np.float64)
    rows: list[ComplexArray] = []
    prev: ComplexArray | None = None
    for s in scales:
        poles = ss.to_continuous(np.linalg.eigvals(ss.matrix(float(s))).astype(np.complex128))
        if prev is None or poles.size != prev.size:
            poles = poles[np.argsort(-poles.real, kind="stable")]
        else:
            order = np.empty(poles.size, dtype=int)
            free = list(range(poles.size))
            for j, p in enumerate(prev):
                best = min(free, key=lambda t: abs(poles[t] - p))
                order[j] = best
                free.remove(best)
            poles = poles[order]
        rows.append(poles)
        prev = poles
    width = max(r.size for r in rows)
    out = np.full((scales.size, width), np.nan + 0j, dtype=np.complex128)
    for k, r in enumerate(rows):
        out[k, : r.size] = r
    return out


def loop_zeros(axis: ContactAxis, env: Environment) -> ComplexArray:
    """Finite zeros of the compensator loop L = c (λI − A_0)⁻¹ b [1/s] (log(z)/T if sampled).

    As s → ∞ the closed-loop poles that stay finite tend to these zeros: one in the right
    half-plane (outside the unit circle, sampled) means high compensator gains are unstable.
    Computed from :math:`N(\\lambda) = \\det(\\lambda I - A_0) - \\det(\\lambda I - A_0 - b c)`
    (rank-one determinant identity); the continuous λ is normalised by the actuator bandwidth to
    keep the polynomial coefficients well scaled.
    """
    return _loop_zeros(state_space(axis, env), axis)


def _loop_zeros(ss: StateSpace, axis: ContactAxis) -> ComplexArray:
    """:func:`loop_zeros` of the assembled closed loop ``ss`` of ``axis``."""
    w0 = 2.0 * math.pi * axis.actuator_bandwidth_hz if ss.dt is None else 1.0
    a0 = ss.a0 / w0
    bc = np.outer(ss.b, ss.c) / w0
    num = np.poly(a0) - np.poly(a0 + bc)
    scale = float(np.abs(num).max())
    if scale == 0.0:
        return np.zeros(0, dtype=np.complex128)
    nz = np.flatnonzero(np.abs(num) > 1e-12 * scale)
    num = num[nz[0]:]
    zeros = ss.to_continuous(np.roots(num).astype(np.complex128) * w0)
    return zeros[np.argsort(-zeros.real, kind="stable")]


def critical_gain_scale(
    stiffness: float,
    axis: ContactAxis,
    *,
    damping: float | None = None,
    damping_ratio: float = ENV_DAMPING_RATIO,
    s_max: float = 1e3,
    s_min: float = 1e-4,
    rtol: float = 1e-6,
) -> float:
    """Smallest compensator gain scale s* at which contact with stiffness k_e goes unstable.

    Scans s on a logarithmic grid from ``s_min`` to ``s_max`` for the first unstable point
    (max Re λ > 0), then bisects (in log s) to relative accuracy ``rtol``.

    Args:
        stiffness: Environment stiffness k_e [N/m].
        axis: The axis model (gains at scale 1).
        damping: Environment damping b_e [N·s/m]; None: from ``damping_ratio``.
        damping_ratio: ζ_e with b_e = 2 ζ_e sqrt(k_e m), used when ``damping`` is None.
        s_max: Largest scale searched.
        s_min: Smallest positive scale searched.
        rtol: Relative accuracy of s*.

    Returns:
        s* (dimensionless): 0.0 if the loop is already unstable without the compensator
        (s = 0), ``math.inf`` if it stays stable up to ``s_max``.
    """
    env = (
        Environment.with_damping_ratio(stiffness, damping_ratio, axis.mass)
        if damping is None
        else Environment(stiffness, damping)
    )
    if not (0.0 < s_min < s_max):
        raise InvalidGainError("s_min, s_max", (s_min, s_max), "need 0 < s_min < s_max")
    ss = state_space(axis, env)
    tol = ss.tolerance()
    if ss.margin(0.0) > tol:
        return 0.0
    grid = np.geomspace(s_min, s_max, 121)
    lo = 0.0
    for s in grid:
        if ss.margin(float(s)) > tol:
            hi = float(s)
            break
        lo = float(s)
    else:
        return math.inf
    if lo == 0.0:
        lo = s_min * 1e-3
        if ss.margin(lo) > tol:
            return 0.0
    while hi - lo > rtol * hi:
        mid = math.sqrt(lo * hi)
        if ss.margin(mid) > tol:
            hi = mid
        else:
            lo = mid
    return hi


def critical_gain_curve(
    stiffnesses: Sequence[float] | FloatArray, axis: ContactAxis, **kwargs: Any
) -> FloatArray:
    """:func:`critical_gain_scale` for each k_e [N/m]; kwargs as there."""
    return np.array([critical_gain_scale(float(k), axis, **kwargs) for k in stiffnesses])


# --- the nonlinear check: the simulated arm against a wall (rt/sim.py, rt/environment.py) ------
#
# What is matched between the linear model and the simulation (so that both describe one system):
#   * the arm: artra2 in the configuration where the plant's Λ⁻¹ = J M⁻¹ Jᵀ is diagonal in (x, z)
#     (:func:`contact_configuration`), so that the contact axis z does not couple to x; the plant
#     mass m and the model mass m̂ are the mobility masses there (armature 0.04 kg·m² in the plant,
#     none in the controller's model);
#   * the plant: PlantConfig.ideal() + the 20 Hz torque lag + the armature + a 50 Hz force-sensor
#     low-pass (``force_filter_hz``, the linear model's ``sensor_bandwidth_hz``); no friction, no
#     noise, no torque non-linearity, exact link masses (those are not in the linear model);
#   * the law: 1 kHz, 40 Hz acceleration filter, PID, only the contact axis's gains scaled by s;
#   * the wall: k_e, b_e = 2 ζ_e √(k_e m) with ζ_e = 0.05, pre-loaded to the contact equilibrium.
# Not matched, and measured: the plant integrates at physics_dt = 1e-4 s, which adds ≈ 7 s⁻¹ of
# numerical damping to the 88 Hz velocity-loop branch (σ at k_e = 10³, s = 50: −11.6 s⁻¹ at
# 1e-4 s, −8.0 at 5e-5, −5.8 at 2e-5, −5.1 at 1e-5; linear −4.4), so where that branch is the
# one that crosses (k_e below ≈ 6.5·10³ N/m) the simulated boundary lies 5–9 % above s*.


@dataclass(frozen=True)
class ContactSim:
    """Parameters of the simulated contact experiment (defaults: see the comment above).

    Attributes:
        robot: Arm short name (a 2-DOF vertical-plane arm, task "xz").
        armature: Plant reflected rotor inertia per joint [kg·m²].
        torque_lag_hz: Actuator torque bandwidth [Hz].
        sensor_hz: Force-sensor low-pass bandwidth [Hz] (plant and linear model).
        env_damping_ratio: ζ_e of the wall.
        force: Pre-load force against the wall [N] (the commanded contact force).
        elbow: Elbow angle of the contact configuration [rad].
        settle_s: Time in conventional mode at the pre-loaded equilibrium before the compensator
            is switched on (0.2 s ramp) [s].
        observe_s: Observation time after the perturbation [s].
        kick: Unsensed force pulse on the endpoint that perturbs the equilibrium [N] (5 ms).
        dt: Control period [s].
    """

    robot: str = "artra2"
    armature: float = 0.04
    torque_lag_hz: float = ACTUATOR_BANDWIDTH_HZ
    sensor_hz: float = 50.0
    env_damping_ratio: float = ENV_DAMPING_RATIO
    force: float = 10.0
    elbow: float = 1.2
    settle_s: float = 1.5
    observe_s: float = 0.6
    kick: float = 2.0
    dt: float = SAMPLE_PERIOD_S

    def plant(self) -> Any:
        """The matched simulated plant (rt.sim.PlantConfig)."""
        import dataclasses

        from rt.sim import PlantConfig

        return dataclasses.replace(
            PlantConfig.ideal(), torque_lag_hz=self.torque_lag_hz, armature=self.armature,
            force_filter_hz=self.sensor_hz,
        )


def _impedance() -> Any:
    from bench.paper import Experiment

    return Experiment().impedance(0.4)  # paper §3.2, ζ 0.4


def contact_configuration(setup: ContactSim = ContactSim()) -> FloatArray:
    """q where the plant's J M⁻¹ Jᵀ is diagonal in (x, z), z its light principal direction.

    Bisection on the shoulder angle at the given elbow angle (the off-diagonal term changes sign
    on the bracket [−1.5, −0.8] rad for artra2, elbow 1.2 rad).
    """
    from controller.robots import load_robot

    robot = load_robot(setup.robot)
    plant = robot.copy_model()
    plant.armature[:] = setup.armature

    def off(q1: float) -> float:
        q = np.array([q1, setup.elbow])
        return float(_lambda_inv(plant, plant.createData(), q, robot.frame_id, (0, 2))[0, 1])

    lo, hi = -1.5, -0.8
    if off(lo) * off(hi) > 0.0:
        raise ConfigError("contact configuration", f"no principal-axis pose on [{lo}, {hi}] rad")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if off(lo) * off(mid) <= 0.0:
            hi = mid
        else:
            lo = mid
    return np.array([0.5 * (lo + hi), setup.elbow])


def matched_axis(setup: ContactSim = ContactSim(), q: FloatArray | None = None) -> ContactAxis:
    """The linear model of the simulated contact axis (z at :func:`contact_configuration`)."""
    from controller.robots import load_robot

    robot = load_robot(setup.robot)
    q = contact_configuration(setup) if q is None else q
    plant = robot.copy_model()
    plant.armature[:] = setup.armature
    m = effective_mass(plant, plant.createData(), q, robot.frame_id, [0.0, 1.0], rows=(0, 2))
    m_hat = effective_mass(robot.model, robot.model.createData(), q, robot.frame_id, [0.0, 1.0],
                           rows=(0, 2))
    imp = _impedance()
    return ContactAxis.from_design(
        m, inertia=float(imp.inertia[1]), frequency_hz=1.0, damping_ratio=0.4, mode="pid",
        model_mass=m_hat, actuator_bandwidth_hz=setup.torque_lag_hz,
        sensor_bandwidth_hz=setup.sensor_hz, sample_period_s=setup.dt,
    )


def _scaled_gains(scale_z: float) -> Any:
    from bench.paper import Experiment
    from controller.gains import CompensatorGains

    base = Experiment().compensator(0.4)  # paper §3.2, ζ 0.4
    f = np.array([1.0, scale_z])
    assert base.kp_pid is not None and base.kv_pid is not None
    return CompensatorGains(kp=base.kp * f, kv=base.kv * f, ki=base.ki * f,
                            kp_pid=base.kp_pid * f, kv_pid=base.kv_pid * f)


def identify_modes(
    y: Sequence[float] | FloatArray,
    dt: float,
    max_order: int = 16,
    rel_tol: float = 1e-9,
) -> list[dict[str, float]]:
    """Modes of a sampled free response by the matrix-pencil method: λ [1/s] and amplitude.

    The signal is modelled as :math:`y_k = c + \\sum_j a_j z_j^k` (an LTI system's free
    response from any initial state). The constant c (the equilibrium) is removed exactly by
    working on the first difference :math:`\\Delta y_k = \\sum_j a_j (z_j - 1) z_j^k`, whose
    Hankel matrix has rank equal to the number of modes; its leading singular vectors give the
    poles as the eigenvalues of the shift pencil (Hua & Sarkar's matrix pencil). The amplitudes
    a_j of the *original* signal then come from a least-squares fit of c and the a_j. Each mode's
    weight is its RMS contribution over the record, so a mode that starts small and grows counts
    by where it ends up.

    Unlike an envelope of peak-to-peak values in fixed windows, this needs no window longer than
    the oscillation's period, separates the decaying non-oscillating modes from the oscillation,
    and resolves a real part of a fraction of 1/s from a few tenths of a second of record.

    Args:
        y: Samples of the response (at least 40).
        dt: Sample period [s].
        max_order: Largest number of modes kept.
        rel_tol: Singular values below ``rel_tol`` × the largest are noise (model order).

    Returns:
        One dict per mode, ``{"real" [1/s], "imag" [rad/s] (>= 0: one entry per complex pair),
        "amplitude", "weight"}`` (weight: RMS contribution / the largest one), by decreasing
        weight.

    Raises:
        ConfigError: Too short a record, or a non-finite sample.
    """
    x = np.asarray(y, dtype=np.float64)
    if x.ndim != 1 or x.size < 40 or not np.all(np.isfinite(x)):
        raise ConfigError("y", f"needs >= 40 finite samples, got shape {x.shape}")
    d = np.diff(x)
    n = d.size
    rows = n // 2
    hankel = np.lib.stride_tricks.sliding_window_view(d, n - rows + 1)[:rows]
    _, sv, vt = np.linalg.svd(hankel, full_matrices=False)
    if sv[0] == 0.0:
        return []
    order = min(int(max_order), int(np.count_nonzero(sv > rel_tol * sv[0])))
    v = vt[:order].T
    z = np.linalg.eigvals(np.linalg.pinv(v[:-1]) @ v[1:]).astype(np.complex128)
    z = z[np.abs(z) > 1e-12]
    k = np.arange(x.size)
    basis = np.column_stack([np.ones(x.size, dtype=np.complex128)] + [zj**k for zj in z])
    coef = np.linalg.lstsq(basis, x.astype(np.complex128), rcond=None)[0][1:]
    lam = np.log(z) / dt
    rms = np.abs(coef) * np.sqrt(np.mean(np.abs(basis[:, 1:]) ** 2, axis=0))
    top = float(rms.max()) if rms.size else 0.0
    modes = [
        {"real": float(lj.real), "imag": float(lj.imag), "amplitude": float(abs(cj)),
         "weight": float(wj / top) if top > 0.0 else 0.0}
        for lj, cj, wj in zip(lam, coef, rms, strict=True) if lj.imag >= -1e-9
    ]
    return sorted(modes, key=lambda m: -m["weight"])


def growth_rate(y: Sequence[float] | FloatArray, dt: float, min_weight: float = 1e-3) -> float:
    """Largest real part [1/s] among the modes of ``y`` that carry weight (:func:`identify_modes`).

    > 0: the response grows (unstable); < 0: every significant mode decays.
    Modes whose RMS contribution is below ``min_weight`` × the largest are fitting residue.
    """
    modes = _significant_modes(y, dt, min_weight)
    return max(m["real"] for m in modes) if modes else -math.inf


def _significant_modes(y: Sequence[float] | FloatArray, dt: float,
                       min_weight: float = 1e-3) -> list[dict[str, float]]:
    """The modes of ``y`` (:func:`identify_modes`) whose weight is at least ``min_weight``."""
    return [m for m in identify_modes(y, dt) if m["weight"] >= min_weight]


def _peak_to_peak(x: FloatArray, win: int) -> FloatArray:
    """Peak-to-peak of ``x`` over consecutive whole windows of ``win`` samples (a last partial
    window is left out)."""
    return np.array([np.ptp(x[j:j + win]) for j in range(0, x.size - win + 1, win)])


def simulate_contact(stiffness: float, gain_scale: float, setup: ContactSim = ContactSim(),
                     q0: FloatArray | None = None, mass: float | None = None) -> dict[str, Any]:
    """Simulate the arm on a wall of stiffness k_e with the contact-axis gains scaled by s.

    The wall is placed so that the endpoint at q0 penetrates by F/k_e and X_d lies F/K_o beyond
    it: the conventional law is then at its contact equilibrium, where X_m = X, so switching the
    compensator on (0.2 s ramp) adds nothing; a 5 ms unsensed force pulse then perturbs it.
    The contact force after the pulse is a free response of the (now time-invariant) loop; its
    modes are identified (:func:`identify_modes`) and the growth rate σ is the largest real part
    among them [1/s] (σ > 0: a growing oscillation, unstable). The record is cut where the force
    first leaves ``(0, 2F)`` (contact about to be lost: the wall is no longer linear).

    Returns:
        ``{"stiffness", "gain_scale", "growth_rate", "frequency_hz" (of the mode with the largest
        real part), "modes" (the significant ones), "envelope" (N, peak-to-peak per 50 ms),
        "stable", "lost_contact"}``.
    """
    from controller.law import ImpedanceController
    from controller.robots import load_robot
    from controller.task import TaskSpace
    from rt.environment import Wall
    from rt.sim import SimulatedArm

    robot = load_robot(setup.robot)
    q0 = contact_configuration(setup) if q0 is None else q0
    if mass is None:
        mass = matched_axis(setup, q0).mass
    imp = _impedance()
    arm = SimulatedArm(robot, setup.plant())
    arm.reset(q0)
    p0 = arm.endpoint_position()
    F = setup.force
    wall = Wall.with_damping_ratio(p0 + [0.0, 0.0, F / stiffness], [0.0, 0.0, 1.0],
                                   stiffness, setup.env_damping_ratio, mass)
    arm.environment = wall
    ctrl = ImpedanceController(robot, TaskSpace.position("xz"), imp, _scaled_gains(gain_scale),
                               mode="conventional")
    r = arm.read()
    ctrl.reset(r.q, r.v)
    ctrl.set_target(np.array([p0[0], p0[2] - F / float(imp.stiffness[1])]))
    dt = setup.dt
    n_on = int(round(setup.settle_s / dt))
    n_kick = n_on + int(round(ctrl.switch_time / dt))
    n_end = n_kick + int(round(setup.observe_s / dt))
    fz = np.empty(n_end)
    for i in range(n_end):
        if i == n_on:
            ctrl.set_mode("pid")
        arm.disturbance_force[2] = -setup.kick if n_kick <= i < n_kick + 5 else 0.0
        r = arm.read()
        tau = ctrl.update(r.q, r.v, r.wrench, dt if i else 0.0)
        arm.step(tau, dt)
        fz[i] = wall.last_force
    w = fz[n_kick + 5:]
    out_of_range = np.flatnonzero(np.abs(w - F) >= 0.5 * F)
    rec = w if out_of_range.size == 0 else w[: max(40, int(out_of_range[0]))]
    modes = _significant_modes(rec, dt)
    lead = max(modes, key=lambda m: m["real"]) if modes else None
    sigma = lead["real"] if lead is not None else -math.inf
    env = _peak_to_peak(w, int(round(0.05 / dt)))  # per 50 ms
    return {
        "stiffness": float(stiffness), "gain_scale": float(gain_scale), "growth_rate": sigma,
        "frequency_hz": None if lead is None else lead["imag"] / (2.0 * math.pi),
        "modes": modes, "envelope": env.tolist(), "stable": bool(sigma < 0.0),
        "lost_contact": bool(np.any(w <= 0.0)),
    }


def simulated_boundary(stiffness: float, setup: ContactSim = ContactSim(), bracket: float = 0.2,
                       refinements: int = 1, q0: FloatArray | None = None,
                       axis: ContactAxis | None = None) -> dict[str, Any]:
    """Predicted s* against the simulation: runs at (1 ± bracket) s*, then the simulated boundary.

    The real part σ(s) of the branch that crosses is smooth in s, so the boundary σ = 0 is found
    by regula falsi on the bracket: the branch is the mode that is unstable in the run above
    (followed by frequency in the other runs), its σ interpolated linearly between the two
    runs, then ``refinements`` more runs at the interpolated scale, each replacing the bracket
    end of its stability. Each run
    is also compared with the linear model at the same scale: ``sigma_linear`` is the largest
    real part of the sampled model's poles, the figure the simulation's σ estimates.
    ``q0`` and ``axis``: :func:`contact_configuration` and its :func:`matched_axis`, when the
    caller already has them (default: worked out from ``setup``).

    Returns:
        ``{"stiffness", "predicted", "below": run at (1−bracket) s*, "above": run at
        (1+bracket) s*, "agrees": stable below and unstable above, "simulated": the boundary
        (None when the bracket does not hold), "ratio": simulated / predicted, "runs": every run
        as (s, σ_sim, σ_linear)}``.
    """
    q0 = contact_configuration(setup) if q0 is None else q0
    axis = matched_axis(setup, q0) if axis is None else axis
    env = Environment.with_damping_ratio(stiffness, setup.env_damping_ratio, axis.mass)
    s_pred = critical_gain_scale(stiffness, axis, damping_ratio=setup.env_damping_ratio)
    runs: list[dict[str, float]] = []

    def run(s: float) -> dict[str, Any]:
        res = simulate_contact(stiffness, s, setup, q0, axis.mass)
        res["sigma_linear"] = stability_margin(axis, env, s)
        runs.append({"gain_scale": s, "sigma_sim": res["growth_rate"],
                     "sigma_linear": res["sigma_linear"]})
        return res

    lo_run = run((1 - bracket) * s_pred)
    hi_run = run((1 + bracket) * s_pred)
    agrees = lo_run["stable"] and not hi_run["stable"]
    s_sim: float | None = None
    if agrees:
        # Follow the branch that is unstable in the run above: in every run, the mode nearest
        # in frequency to it (below s*, the largest real part may belong to another branch).
        f_u = hi_run["frequency_hz"]

        def branch_sigma(res: dict[str, Any]) -> float:
            near = min(res["modes"], key=lambda m: abs(m["imag"] / (2.0 * math.pi) - f_u))
            return float(near["real"])

        s_lo, g_lo = lo_run["gain_scale"], branch_sigma(lo_run)
        s_hi, g_hi = hi_run["gain_scale"], hi_run["growth_rate"]
        for i in range(refinements + 1):
            s_sim = s_lo - g_lo * (s_hi - s_lo) / (g_hi - g_lo)
            if i == refinements:
                break
            res = run(s_sim)
            if res["stable"]:
                s_lo, g_lo = s_sim, branch_sigma(res)
            else:
                s_hi, g_hi = s_sim, branch_sigma(res)
    return {
        "stiffness": float(stiffness), "predicted": s_pred, "below": lo_run, "above": hi_run,
        "agrees": bool(agrees), "simulated": s_sim,
        "ratio": None if s_sim is None else s_sim / s_pred, "runs": runs,
    }


def schedule_comparison(
    stiffness: float = 1e5,
    high_scale: float = 30.0,
    contact_scale: float | None = None,
    setup: ContactSim = ContactSim(),
    duration_s: float = 4.0,
    force_noise: float = 0.05,
    q0: FloatArray | None = None,
    axis: ContactAxis | None = None,
) -> dict[str, Any]:
    """Approach a wall and press with the commanded force: fixed high gains vs the schedule.

    The endpoint starts 5 mm above the wall; X_d moves down over 1 s (smooth step) to
    ``X_wall − F/k_e − F/K_o``, where the target impedance presses with F (``setup.force``).
    "fixed": the compensator gains scaled by ``high_scale`` all the time; "scheduled": a
    :class:`~controller.schedule.GainSchedule` with ``free_scale = high_scale``,
    ``transient_scale = 1`` and ``contact_scale`` (default: half the predicted s*(k_e)).
    The plant is the matched one plus a noisy (σ = ``force_noise``), quantised force sensor.
    ``q0`` and ``axis``: :func:`contact_configuration` and its :func:`matched_axis`, when the
    caller already has them (default: worked out from ``setup``).

    Returns:
        Per case: mean and peak-to-peak force over the last second, its error against F, the
        largest per-cycle torque change |Δτ| [N·m] (whole run and after contact), stability
        (growth rate of the force oscillation), the traces t, f, s.
    """
    import dataclasses

    from controller.law import ImpedanceController
    from controller.robots import load_robot
    from controller.schedule import GainSchedule
    from controller.task import TaskSpace
    from rt.environment import Wall
    from rt.sim import SimulatedArm

    robot = load_robot(setup.robot)
    q0 = contact_configuration(setup) if q0 is None else q0
    axis = matched_axis(setup, q0) if axis is None else axis
    s_star = critical_gain_scale(stiffness, axis, damping_ratio=setup.env_damping_ratio)
    c_scale = 0.5 * s_star if contact_scale is None else contact_scale
    imp = _impedance()
    k_o = float(imp.stiffness[1])
    F = setup.force
    plant = dataclasses.replace(setup.plant(), force_noise=force_noise, force_resolution=0.02)
    schedules = {
        "fixed": GainSchedule(high_scale, high_scale, high_scale),
        "scheduled": GainSchedule(high_scale, 1.0, c_scale),
    }
    dt = setup.dt
    n = int(round(duration_s / dt))
    out: dict[str, Any] = {"stiffness": stiffness, "commanded_force": F, "predicted_s_star": s_star,
                           "high_scale": high_scale, "contact_scale": c_scale}
    for name, sched in schedules.items():
        arm = SimulatedArm(robot, plant, seed=3)
        arm.reset(q0)
        p0 = arm.endpoint_position()
        wall_z = p0[2] - 0.005
        wall = Wall.with_damping_ratio([p0[0], p0[1], wall_z], [0.0, 0.0, 1.0],
                                       stiffness, setup.env_damping_ratio, axis.mass)
        arm.environment = wall
        ctrl = ImpedanceController(robot, TaskSpace.position("xz"), imp, _scaled_gains(1.0),
                                   mode="pid", schedule=sched)
        r = arm.read()
        ctrl.reset(r.q, r.v)
        z_end = wall_z - F / stiffness - F / k_o
        f = np.empty(n)
        s = np.empty(n)
        taus = np.empty((n, robot.model.nv))
        xd = np.array([p0[0], p0[2]])
        vd = np.zeros(2)
        for i in range(n):
            t = i * dt
            u = min(1.0, t / 1.0)
            xd[1] = p0[2] + (z_end - p0[2]) * (3 * u * u - 2 * u**3)
            vd[1] = (z_end - p0[2]) * (6 * u - 6 * u * u) / 1.0 if u < 1.0 else 0.0
            ctrl.set_target(xd, vd)
            r = arm.read()
            tau = ctrl.update(r.q, r.v, r.wrench, dt if i else 0.0)
            taus[i] = tau
            s[i] = ctrl.gain_scale
            arm.step(tau, dt)
            f[i] = wall.last_force
        last = f[-int(round(1.0 / dt)):]
        win = int(round(0.05 / dt))
        tail = f[int(round(2.0 / dt)):]
        env = _peak_to_peak(tail, win)
        growth = float(np.polyfit(np.arange(env.size) * win * dt, np.log(env + 1e-9), 1)[0])
        dtau = np.abs(np.diff(taus, axis=0)).max(axis=1)
        rising = np.flatnonzero(np.diff(s) > 0.0)
        touch = int(np.argmax(f > 0.0)) if np.any(f > 0.0) else n - 1
        mean = float(last.mean())
        steady = bool(np.ptp(last) < 0.2 * F and abs(mean - F) < 0.05 * F)
        out[name] = {
            "mean_force": mean, "ptp_force": float(np.ptp(last)),
            "force_error": abs(mean - F) / F, "growth_rate": growth, "steady_contact": steady,
            "lost_contact_last_s": bool(np.any(last <= 0.0)),
            "max_dtau": float(dtau.max()), "max_dtau_after_contact": float(dtau[touch:].max()),
            "max_dtau_while_scale_rises": float(dtau[rising].max()) if rising.size else 0.0,
            "final_scale": float(s[-1]), "transients": sched.transients,
            "trace": {"t": (np.arange(n) * dt).tolist(), "f": f.tolist(), "s": s.tolist()},
        }
    return out


def allocation_comparison(duration_s: float = 0.4, step_m: float = 0.2,
                          frequency_hz: float = 5.0) -> dict[str, Any]:
    """A target beyond the actuators: clipping vs the QP, angle of the endpoint acceleration.

    artra2 (rated 120 N·m), a stiff target impedance (2 kg, ``frequency_hz``, ζ 0.7) and a
    diagonal step of X_d by ``step_m`` in x and z: the law commands several hundred N·m. Each
    saturated cycle, the angle between the commanded endpoint acceleration Ẍ_cmd (what τ_cmd
    would give, ``ImpedanceController.commanded_task_acceleration``) and the one the allocated
    torque gives, Ẍ_cmd + J M̂⁻¹ (τ − τ_cmd), is recorded (model-based: the allocator's own criterion).

    Returns:
        Per policy: median / p90 angle [deg] over saturated cycles, their count, the final
        position error [m].
    """
    from controller.allocation import AllocationConfig
    from controller.gains import CompensatorGains, TargetImpedance
    from controller.law import ImpedanceController
    from controller.robots import load_robot
    from controller.task import TaskSpace
    from rt.sim import PlantConfig, SimulatedArm

    robot = load_robot("artra2")
    imp = TargetImpedance.from_frequency(2.0, frequency_hz, 0.7)
    comp = CompensatorGains.design(imp, frequency_hz=2.0 * frequency_hz, damping_ratio=0.7)
    out: dict[str, Any] = {"step_m": step_m, "frequency_hz": frequency_hz}
    for policy in ("clip", "qp"):
        ctrl = ImpedanceController(
            robot, TaskSpace.position("xz"), imp, comp, mode="pid",
            allocation=AllocationConfig(torque_limit=robot.torque_limit, policy=policy),
        )
        arm = SimulatedArm(robot, PlantConfig(friction_scale=0.25), seed=2)
        arm.reset()
        r = arm.read()
        ctrl.reset(r.q, r.v)
        ctrl.set_target(ctrl.x_d + step_m)
        angles = []
        dt = SAMPLE_PERIOD_S
        for i in range(int(round(duration_s / dt))):
            r = arm.read()
            tau = ctrl.update(r.q, r.v, r.wrench, dt if i else 0.0)
            if ctrl.saturated:
                cmd, minv, tau_cmd = (ctrl.commanded_task_acceleration, ctrl.inverse_inertia,
                                      ctrl.commanded_torque)
                assert cmd is not None and minv is not None and tau_cmd is not None
                ach = cmd + ctrl.task_jacobian @ minv @ (tau - tau_cmd)
                c = float(cmd @ ach / (np.linalg.norm(cmd) * np.linalg.norm(ach) + 1e-300))
                angles.append(math.degrees(math.acos(max(-1.0, min(1.0, c)))))
            arm.step(tau, dt)
        a = np.asarray(angles)
        out[policy] = {
            "saturated_cycles": int(a.size),
            "median_angle_deg": float(np.median(a)) if a.size else 0.0,
            "p90_angle_deg": float(np.percentile(a, 90)) if a.size else 0.0,
            "final_error_m": float(np.linalg.norm(ctrl.x - ctrl.x_d)),
        }
    return out


# --- the `impedance contact` sub-command -----------------------------------------------------


def analyse(
    axis: ContactAxis,
    stiffnesses: FloatArray,
    locus_stiffnesses: Sequence[float],
    gain_scales: FloatArray,
    damping_ratio: float = ENV_DAMPING_RATIO,
) -> dict[str, Any]:
    """Everything the sub-command reports, as JSON-ready data.

    Returns:
        ``{"axis": {...}, "env_damping_ratio", "critical": {"stiffness", "gain_scale"},
        "root_locus": [{"stiffness", "damping", "gain_scale_star", "gain_scales", "poles_real",
        "poles_imag", "zeros_real", "zeros_imag", "states"}...]}``.
    """
    s_star = critical_gain_curve(stiffnesses, axis, damping_ratio=damping_ratio)
    loci = []
    for k in locus_stiffnesses:
        env = Environment.with_damping_ratio(k, damping_ratio, axis.mass)
        ss = state_space(axis, env)  # one assembly for the locus, the zeros and the state names
        poles = _root_locus(ss, gain_scales)
        zeros = _loop_zeros(ss, axis)
        loci.append({
            "stiffness": float(k),
            "damping": env.damping,
            "gain_scale_star": critical_gain_scale(k, axis, damping_ratio=damping_ratio),
            "gain_scales": gain_scales.tolist(),
            "poles_real": poles.real.tolist(),
            "poles_imag": poles.imag.tolist(),
            "zeros_real": zeros.real.tolist(),
            "zeros_imag": zeros.imag.tolist(),
            "states": list(ss.states),
        })
    return {
        "axis": asdict(axis),
        "env_damping_ratio": damping_ratio,
        "critical": {
            "stiffness": stiffnesses.tolist(),
            "gain_scale": [None if not math.isfinite(v) else float(v) for v in s_star],
        },
        "root_locus": loci,
    }


def plot(result: dict[str, Any], out_dir: Path) -> list[Path]:
    """Write ``contact_root_locus.png`` and ``contact_critical_gain.png`` into ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colors

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    loci = result["root_locus"]
    fig, axes = plt.subplots(1, len(loci), figsize=(5.0 * len(loci), 4.5), squeeze=False)
    for ax, loc in zip(axes[0], loci, strict=True):
        scales = np.asarray(loc["gain_scales"])
        pr, pi = np.asarray(loc["poles_real"]), np.asarray(loc["poles_imag"])
        norm = colors.LogNorm(vmin=scales.min(), vmax=scales.max())
        for j in range(pr.shape[1]):
            sc = ax.scatter(pr[:, j], pi[:, j], c=scales, norm=norm, s=4, cmap="viridis")
        ax.plot(pr[0], pi[0], "kx", ms=6, label=f"s = {scales[0]:.3g}")
        ax.plot(loc["zeros_real"], loc["zeros_imag"], "o", mfc="none", mec="r", label="loop zeros")
        ax.axvline(0.0, color="k", lw=0.8)
        s_star = loc["gain_scale_star"]
        title = f"k_e = {loc['stiffness']:.3g} N/m, s* = " + (
            f"{s_star:.3g}" if s_star is not None and math.isfinite(s_star) else "∞"
        )
        ax.set_title(title)
        ax.set_xlabel("Re λ [1/s]")
        ax.set_ylabel("Im λ [rad/s]")
        lim = max(60.0, 1.5 * float(np.abs(pi).max(initial=0.0)))
        ax.set_ylim(-lim, lim)
        ax.set_xlim(max(float(pr.min()), -4.0 * 2 * math.pi * result["axis"]["actuator_bandwidth_hz"]),
                    max(10.0, 1.2 * float(pr.max())))
        ax.legend(loc="lower left", fontsize=8)
        fig.colorbar(sc, ax=ax, label="gain scale s")
    fig.suptitle("Closed-loop poles of one contact axis as the compensator gains are scaled")
    fig.tight_layout()
    p = out_dir / "contact_root_locus.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    paths.append(p)

    crit = result["critical"]
    k = np.asarray(crit["stiffness"])
    s = np.array([np.nan if v is None else v for v in crit["gain_scale"]], dtype=float)
    fig, ax = plt.subplots(figsize=(6.0, 4.5))
    ax.loglog(k, s, "o-", ms=3)
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="design gains (s = 1)")
    ax.set_xlabel("environment stiffness k_e [N/m]")
    ax.set_ylabel("critical gain scale s*")
    ax.set_title("Compensator gain scale at the contact-stability limit")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    p = out_dir / "contact_critical_gain.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    paths.append(p)
    return paths


def _axis_from_args(args: argparse.Namespace) -> tuple[ContactAxis, dict[str, Any]]:
    info: dict[str, Any] = {}
    if args.effective_mass is not None:
        mass = args.effective_mass
        model_mass = args.model_mass
        info["mass_source"] = "--effective-mass"
    else:
        from controller.robots import load_robot

        robot = load_robot(args.robot)
        model = robot.model
        direction = {"x": [1.0, 0.0, 0.0], "y": [0.0, 1.0, 0.0], "z": [0.0, 0.0, 1.0]}[args.axis]
        q = robot.q_home
        model_mass = effective_mass(model, model.createData(), q, robot.frame_id, direction)
        plant = robot.copy_model()
        plant.armature[:] = args.armature
        mass = effective_mass(plant, plant.createData(), q, robot.frame_id, direction)
        if args.model_mass is not None:
            model_mass = args.model_mass
        info.update(mass_source=f"{robot.name} at q_home, axis {args.axis}",
                    q=q.tolist(), armature=args.armature)
    axis = ContactAxis.from_design(
        mass,
        inertia=args.inertia, frequency_hz=args.frequency, damping_ratio=args.damping_ratio,
        comp_frequency_hz=args.comp_frequency, comp_damping_ratio=args.comp_damping_ratio,
        mode=args.mode,
        model_mass=model_mass,
        actuator_bandwidth_hz=args.actuator_hz,
        sensor_bandwidth_hz=None if args.sensor_hz is None or args.sensor_hz <= 0 else args.sensor_hz,
        accel_filter_hz=None if args.accel_filter_hz <= 0 else args.accel_filter_hz,
        delay_s=args.delay,
        sample_period_s=None if args.sample_period <= 0 else args.sample_period,
    )
    return axis, info


def run(args: argparse.Namespace) -> int:
    """Entry point of ``impedance contact``: print the table, write JSON and plots if asked."""
    axis, info = _axis_from_args(args)
    stiff = np.geomspace(args.k_min, args.k_max, args.points)
    scales = np.geomspace(args.s_min, args.s_max, args.locus_points)
    result = analyse(axis, stiff, args.locus_stiffness, scales, damping_ratio=args.env_damping_ratio)
    result["setup"] = info
    print(repr(axis))
    print(f"environment damping ratio ζ_e = {args.env_damping_ratio:g} (b_e = 2 ζ_e √(k_e m))")
    print(f"{'k_e [N/m]':>12}  {'s*':>10}  {'K_p* [N/m]':>11}  {'K_v* [N·s/m]':>12}")
    for k, s in zip(result["critical"]["stiffness"], result["critical"]["gain_scale"], strict=True):
        if s is None:
            print(f"{k:12.4g}  {'> s_max':>10}")
        else:
            print(f"{k:12.4g}  {s:10.4g}  {s * axis.kp:11.4g}  {s * axis.kv:12.4g}")
    for loc in result["root_locus"]:
        z = np.asarray(loc["zeros_real"]) + 1j * np.asarray(loc["zeros_imag"])
        rhp = z[z.real > 0]
        print(f"k_e = {loc['stiffness']:.4g} N/m: loop zeros in the right half-plane: "
              + (", ".join(f"{v:.4g}" for v in rhp) if rhp.size else "none"))
    if args.sim:
        _run_sim(args, result)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
        print(f"wrote {args.json}")
    if args.plot is not None:
        for p in plot(result, args.plot):
            print(f"wrote {p}")
        if args.sim:
            print(f"wrote {plot_sim(result, args.plot)}")
    return 0


def _run_sim(args: argparse.Namespace, result: dict[str, Any]) -> None:
    """The nonlinear check, the scheduling and the allocation comparisons into ``result``."""
    setup = ContactSim()
    q0 = contact_configuration(setup)
    axis = matched_axis(setup, q0)
    print(f"\nsimulated contact (matched plant, q = {np.round(q0, 4).tolist()} rad): {axis!r}")
    print(f"{'k_e [N/m]':>12}  {'s* linear':>10}  {'s* sim':>8}  {'sim/lin':>7}  "
          f"{'σ sim|lin at 0.8 s*':>19}  {'σ sim|lin at 1.2 s*':>19}  {'f [Hz]':>6}")
    rows = []
    for k in args.sim_stiffness:
        b = simulated_boundary(k, setup, refinements=args.sim_refinements, q0=q0, axis=axis)
        rows.append(b)
        sim = "—" if b["simulated"] is None else f"{b['simulated']:.3g}"
        ratio = "—" if b["ratio"] is None else f"{b['ratio']:.3f}"
        lo, hi = b["below"], b["above"]
        f_hz = "—" if hi["frequency_hz"] is None else f"{hi['frequency_hz']:.3g}"
        print(f"{k:12.4g}  {b['predicted']:10.4g}  {sim:>8}  {ratio:>7}  "
              f"{lo['growth_rate']:9.3g}|{lo['sigma_linear']:<9.3g}  "
              f"{hi['growth_rate']:9.3g}|{hi['sigma_linear']:<9.3g}  {f_hz:>6}")
    result["simulation"] = {"setup": asdict(setup), "q": q0.tolist(), "boundary": rows}
    sc = schedule_comparison(args.sim_stiffness[-1], high_scale=args.high_scale, setup=setup,
                             q0=q0, axis=axis)
    result["scheduling"] = sc
    print(f"\nrigid wall k_e = {sc['stiffness']:.3g} N/m, commanded force {sc['commanded_force']} N, "
          f"fixed s = {sc['high_scale']:g} vs scheduled (free {sc['high_scale']:g}, transient 1, "
          f"contact {sc['contact_scale']:.3g} = s*/2)")
    for name in ("fixed", "scheduled"):
        c = sc[name]
        print(f"  {name:<10} mean force {c['mean_force']:7.3f} N, p-p {c['ptp_force']:7.3f} N, "
              f"steady {c['steady_contact']}, max |Δτ|/cycle {c['max_dtau']:.3g} N·m "
              f"(while the scale rises {c['max_dtau_while_scale_rises']:.3g} N·m)")
    al = allocation_comparison()
    result["allocation"] = al
    print(f"\ntarget beyond the actuators ({al['step_m']} m step, {al['frequency_hz']} Hz impedance): "
          "angle between commanded and allocated endpoint acceleration, saturated cycles")
    for policy in ("clip", "qp"):
        a = al[policy]
        print(f"  {policy:<5} median {a['median_angle_deg']:.3g}°, p90 {a['p90_angle_deg']:.3g}° "
              f"({a['saturated_cycles']} cycles)")


def plot_sim(result: dict[str, Any], out_dir: Path) -> Path:
    """Write ``contact_simulation.png``: boundary per stiffness and the scheduling comparison."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16.0, 4.5))
    rows = result["simulation"]["boundary"]
    k = [r["stiffness"] for r in rows]
    ax = axes[0]
    ax.loglog(k, [r["predicted"] for r in rows], "o-", label="linear s*")
    ax.loglog(k, [np.nan if r["simulated"] is None else r["simulated"] for r in rows], "s",
              label="simulated boundary")
    ax.fill_between(k, [0.8 * r["predicted"] for r in rows], [1.2 * r["predicted"] for r in rows],
                    alpha=0.2, label="±20 %")
    ax.set_xlabel("k_e [N/m]")
    ax.set_ylabel("critical gain scale")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    sc = result["scheduling"]
    for name, style in (("fixed", "C3"), ("scheduled", "C0")):
        tr = sc[name]["trace"]
        axes[1].plot(tr["t"], tr["f"], style, lw=0.8, label=name)
        axes[2].plot(tr["t"], tr["s"], style, label=name)
    axes[1].axhline(sc["commanded_force"], color="k", ls="--", lw=0.8, label="commanded")
    axes[1].set_xlabel("t [s]")
    axes[1].set_ylabel("contact force [N]")
    axes[1].set_title(f"rigid wall, k_e = {sc['stiffness']:.3g} N/m")
    axes[1].legend()
    axes[2].set_xlabel("t [s]")
    axes[2].set_ylabel("gain scale s")
    axes[2].set_yscale("log")
    axes[2].legend()
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    p = out_dir / "contact_simulation.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``contact`` on an ``argparse`` sub-parsers object; sets ``func=run``.

    Every number is checked at parse time (:mod:`bench.args`): finite, and within bounds that
    are physical limits or far beyond them (a typo, not a design, e.g. 1e9 Hz), so that a bad
    value is one line of error and exit code 2, not a traceback.
    """
    from controller.robots import robot_names

    hz = positive_float(1e5, unit="Hz")
    ratio = nonnegative_float(100.0)
    stiffness = positive_float(1e10, unit="N/m")
    scale = positive_float(1e6)
    p = subparsers.add_parser(
        "contact",
        help="contact-stability analysis: root locus and critical compensator gain vs k_e",
        description=(__doc__ or "").split("\n\n")[0],
    )
    src = p.add_argument_group("arm")
    src.add_argument("--robot", default="artra2", choices=robot_names(), metavar="NAME",
                     help=f"arm short name (default: artra2): {', '.join(robot_names())}")
    src.add_argument("--axis", choices=("x", "y", "z"), default="z", help="world axis in contact")
    src.add_argument("--armature", type=nonnegative_float(1e3, unit="kg·m²"), default=0.04,
                     help="plant reflected rotor inertia per joint [kg·m²] (default 0.04)")
    src.add_argument("--effective-mass", type=positive_float(1e4, unit="kg"), default=None,
                     help="plant effective mass [kg]; overrides --robot")
    src.add_argument("--model-mass", type=positive_float(1e4, unit="kg"), default=None,
                     help="controller's effective mass m̂ [kg] (default: from the nominal model)")
    law = p.add_argument_group("law (SPEC §3; defaults: the paper's vertical axis)")
    law.add_argument("--inertia", type=positive_float(1e4, unit="kg"), default=2.0, help="M_o [kg]")
    law.add_argument("--frequency", type=positive_float(1e3, unit="Hz"), default=1.0,
                     help="target frequency [Hz]")
    law.add_argument("--damping-ratio", type=ratio, default=0.4, help="target damping ratio")
    law.add_argument("--comp-frequency", type=positive_float(1e3, unit="Hz"), default=2.0,
                     help="error dynamics [Hz]")
    law.add_argument("--comp-damping-ratio", type=positive_float(100.0), default=0.7)
    law.add_argument("--mode", choices=("pd", "pid"), default="pd", help="Fig. 7 is PD")
    dyn = p.add_argument_group("loop dynamics")
    dyn.add_argument("--actuator-hz", type=hz, default=ACTUATOR_BANDWIDTH_HZ)
    dyn.add_argument("--sensor-hz", type=nonnegative_float(1e5, unit="Hz"),
                     default=SENSOR_BANDWIDTH_HZ,
                     help="force-sensor bandwidth [Hz] (default: ideal); 0: ideal")
    dyn.add_argument("--accel-filter-hz", type=nonnegative_float(1e5, unit="Hz"),
                     default=ACCEL_FILTER_HZ, help="0: ideal")
    dyn.add_argument("--delay", type=nonnegative_float(1.0, unit="s"), default=0.0,
                     help="extra delay [s] (continuous model only, Padé)")
    dyn.add_argument("--sample-period", type=nonnegative_float(1.0, unit="s"),
                     default=SAMPLE_PERIOD_S,
                     help="control period [s] (default 1e-3); 0: continuous-time model")
    env = p.add_argument_group("environment and sweep")
    env.add_argument("--env-damping-ratio", type=ratio, default=ENV_DAMPING_RATIO)
    env.add_argument("--k-min", type=stiffness, default=1e3, help="[N/m]")
    env.add_argument("--k-max", type=stiffness, default=1e5, help="[N/m]")
    env.add_argument("--points", type=int_range(1, 10_000), default=21)
    env.add_argument("--locus-stiffness", type=stiffness, nargs="+", default=[1e3, 1e4, 1e5])
    env.add_argument("--s-min", type=scale, default=1e-2)
    env.add_argument("--s-max", type=scale, default=300.0)
    env.add_argument("--locus-points", type=int_range(1, 100_000), default=300)
    sim = p.add_argument_group("nonlinear check (simulated arm against a wall)")
    sim.add_argument("--sim", action="store_true",
                     help="also simulate: boundary vs prediction, scheduling, QP vs clip")
    sim.add_argument("--sim-stiffness", type=stiffness, nargs="+",
                     default=[1e3, 3e3, 1e4, 3e4, 1e5],
                     help="[N/m]; the last one is the rigid wall of the scheduling comparison")
    sim.add_argument("--sim-refinements", type=int_range(0, 20), default=1,
                     help="runs refining the simulated boundary after the ±20 %% bracket")
    sim.add_argument("--high-scale", type=scale, default=30.0,
                     help="fixed high gain scale of the scheduling comparison")
    out = p.add_argument_group("output")
    out.add_argument("--json", type=output_file(), default=None, metavar="PATH")
    out.add_argument("--plot", type=output_dir(), default=None, metavar="DIR")
    p.set_defaults(func=run)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry (``python -m bench.contact``), the same as ``impedance contact``."""
    parser = argparse.ArgumentParser(prog="impedance")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parser(sub)
    args = parser.parse_args(["contact", *(sys.argv[1:] if argv is None else argv)])
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
