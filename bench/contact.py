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

The analysis functions take plain numbers (:class:`ContactAxis`, :class:`Environment`) so that a
simulation can call :func:`critical_gain_scale` with the parameters of its arm and wall and compare
the nonlinear boundary with the prediction.
"""

from __future__ import annotations

import argparse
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
    minv = pin.computeMinverse(model, data, q)
    minv = np.triu(minv) + np.triu(minv, 1).T  # some Pinocchio versions fill the upper part only
    J = pin.computeFrameJacobian(model, data, q, frame_id, pin.LOCAL_WORLD_ALIGNED)[idx]
    lam_inv = J @ minv @ J.T
    if kind == "mobility":
        mob = float(u @ lam_inv @ u)
        return math.inf if mob <= 0.0 else 1.0 / mob
    if kind == "task":
        cond = np.linalg.cond(lam_inv)
        if not math.isfinite(cond) or cond > 1e10:
            raise ConfigError("q", f"task-space inertia is singular here (cond(Λ⁻¹) = {cond:.3g})")
        return float(u @ np.linalg.solve(lam_inv, u))
    raise ConfigError("kind", f"= {kind!r} is not one of ('mobility', 'task')")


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

    def e(name: str) -> FloatArray:
        r = np.zeros(n)
        r[i[name]] = 1.0
        return r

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
    names = pn + cn
    n = len(names)
    i = {name: k for k, name in enumerate(names)}

    def e(name: str) -> FloatArray:
        r = np.zeros(n)
        r[i[name]] = 1.0
        return r

    x, xd = e("x"), e("xdot")
    f_s = e("f_s") if axis.sensor_bandwidth_hz is not None else (
        -env.stiffness * x - env.damping * xd
    )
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
    poles = ss.to_continuous(np.linalg.eigvals(ss.matrix(_positive("gain_scale", gain_scale, True))))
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
    ss = state_space(axis, env)
    scales = np.asarray(gain_scales, dtype=np.float64)
    rows: list[ComplexArray] = []
    prev: ComplexArray | None = None
    for s in scales:
        poles = ss.to_continuous(np.linalg.eigvals(ss.matrix(float(s))))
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
    ss = state_space(axis, env)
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
        poles = root_locus(axis, env, gain_scales)
        zeros = loop_zeros(axis, env)
        loci.append({
            "stiffness": float(k),
            "damping": env.damping,
            "gain_scale_star": critical_gain_scale(k, axis, damping_ratio=damping_ratio),
            "gain_scales": gain_scales.tolist(),
            "poles_real": poles.real.tolist(),
            "poles_imag": poles.imag.tolist(),
            "zeros_real": zeros.real.tolist(),
            "zeros_imag": zeros.imag.tolist(),
            "states": list(state_space(axis, env).states),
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


def _json_float(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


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
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1, default=_json_float))
        print(f"wrote {args.json}")
    if args.plot is not None:
        for p in plot(result, args.plot):
            print(f"wrote {p}")
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``contact`` on an ``argparse`` sub-parsers object; sets ``func=run``."""
    p = subparsers.add_parser(
        "contact",
        help="contact-stability analysis: root locus and critical compensator gain vs k_e",
        description=(__doc__ or "").split("\n\n")[0],
    )
    src = p.add_argument_group("arm")
    src.add_argument("--robot", default="artra2", help="arm short name (default: artra2)")
    src.add_argument("--axis", choices=("x", "y", "z"), default="z", help="world axis in contact")
    src.add_argument("--armature", type=float, default=0.04,
                     help="plant reflected rotor inertia per joint [kg·m²] (default 0.04)")
    src.add_argument("--effective-mass", type=float, default=None,
                     help="plant effective mass [kg]; overrides --robot")
    src.add_argument("--model-mass", type=float, default=None,
                     help="controller's effective mass m̂ [kg] (default: from the nominal model)")
    law = p.add_argument_group("law (SPEC §3; defaults: the paper's vertical axis)")
    law.add_argument("--inertia", type=float, default=2.0, help="M_o [kg]")
    law.add_argument("--frequency", type=float, default=1.0, help="target frequency [Hz]")
    law.add_argument("--damping-ratio", type=float, default=0.4, help="target damping ratio")
    law.add_argument("--comp-frequency", type=float, default=2.0, help="error dynamics [Hz]")
    law.add_argument("--comp-damping-ratio", type=float, default=0.7)
    law.add_argument("--mode", choices=("pd", "pid"), default="pd", help="Fig. 7 is PD")
    dyn = p.add_argument_group("loop dynamics")
    dyn.add_argument("--actuator-hz", type=float, default=ACTUATOR_BANDWIDTH_HZ)
    dyn.add_argument("--sensor-hz", type=float, default=SENSOR_BANDWIDTH_HZ,
                     help="force-sensor bandwidth [Hz] (default: ideal)")
    dyn.add_argument("--accel-filter-hz", type=float, default=ACCEL_FILTER_HZ, help="<= 0: ideal")
    dyn.add_argument("--delay", type=float, default=0.0,
                     help="extra delay [s] (continuous model only, Padé)")
    dyn.add_argument("--sample-period", type=float, default=SAMPLE_PERIOD_S,
                     help="control period [s] (default 1e-3); <= 0: continuous-time model")
    env = p.add_argument_group("environment and sweep")
    env.add_argument("--env-damping-ratio", type=float, default=ENV_DAMPING_RATIO)
    env.add_argument("--k-min", type=float, default=1e3, help="[N/m]")
    env.add_argument("--k-max", type=float, default=1e5, help="[N/m]")
    env.add_argument("--points", type=int, default=21)
    env.add_argument("--locus-stiffness", type=float, nargs="+", default=[1e3, 1e4, 1e5])
    env.add_argument("--s-min", type=float, default=1e-2)
    env.add_argument("--s-max", type=float, default=300.0)
    env.add_argument("--locus-points", type=int, default=300)
    out = p.add_argument_group("output")
    out.add_argument("--json", type=Path, default=None, metavar="PATH")
    out.add_argument("--plot", type=Path, default=None, metavar="DIR")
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
