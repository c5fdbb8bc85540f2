"""Contact stability of one task axis: closed-loop poles, root locus, critical gain scale (SPEC §5).

The paper (§IV(4), Fig. 7) warns that the compensator U_c closes a loop through the wrist force
sensor, which is not collocated with the actuators, so raising its gains makes contact with a stiff
environment unstable. This module (library code; ``impedance contact`` is
its sub-command, ``bench/contact.py``) builds a linearised model of one task axis in contact and finds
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
:math:`A(s) = A_0 + s\\, b c` (``A, B, C`` of :func:`state_space`) — a classic single-input root locus of the loop
:math:`L(\\lambda) = c (\\lambda I - A_0)^{-1} b`. Its finite zeros (:func:`loop_zeros`) are where
closed-loop poles go as s → ∞; a zero in the right half-plane means that high compensator gains
are unstable whatever else is done — the paper's "zero moves into the instability region".

Only the U_c loop passes through the force sensor; with s = 0 the loop is the conventional
torque-based impedance control, whose contact stability depends on joint motion only.

By default the model is sampled (1 kHz, exactly the law's discrete update, see :func:`state_space`);
``sample_period_s=None`` gives the continuous model above.

The numerics are scipy's (docs/DESIGN.md, "Contact analysis numerics"): the loop is a
``scipy.signal.StateSpace`` (input U_c, output U_c at scale 1, so A(s) = A + s B C), the plant
is discretised by ``scipy.signal.cont2discrete`` (zero-order hold), the loop zeros are the finite
generalised eigenvalues of the Rosenbrock pencil (``scipy.linalg.eigvals``), the root-locus
branches are matched by ``scipy.optimize.linear_sum_assignment`` and s* is located by
``scipy.optimize.brentq``.

What it finds for the paper's vertical axis on artra2 (m = 1.30 kg with armature, m̂ = 1.185 kg,
PD 2.0 Hz / ζ 0.7, 20 Hz lag, 40 Hz acceleration filter, ideal sensor, ζ_e = 0.05): the design
gains are far inside the stable region; s* ≈ 104 for k_e ≤ 10⁴ N/m, falling to 84 at 10⁵ N/m.
The branch that crosses is a pair at 80–130 Hz set by the sampled K_v loop; with a rigid arm and
an ideal sensor no loop zero enters the right half-plane. A force-sensor lag does put one there
(100 Hz sensor, continuous model: zeros at 23 ± 214j rad/s for k_e = 10⁵ N/m), which is the
paper's mechanism: then s* falls sharply with k_e.

**The matched simulation axis and the dip near 6.5·10³ N/m.** For the axis the nonlinear check
uses (:func:`bench.contact_sim.matched_axis`: artra2, m = 0.779 kg, m̂ = 0.670 kg, PID, 50 Hz sensor low-pass),
s* is 53.0, 53.7, 54.2 at k_e = 10³, 3·10³, 6·10³ N/m, then 14.2 at 7·10³, 10.9 at 10⁴,
11.4 at 2·10⁴, 14.5 at 5·10⁴ and 17.3 at 10⁵. The sharp drop is a change of which pole pair
crosses, and it is physical (in the model; the simulation agrees within 1–9 %, see
:func:`bench.contact_sim.simulated_boundary`):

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

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy import linalg, optimize, signal

from controller.analysis import _jacobian, inverse_mass_matrix
from controller.errors import ConfigError, InvalidGainError
from controller.gains import ACCELERATION_FILTER_HZ

__all__ = [
    "ACCEL_FILTER_HZ",
    "ACTUATOR_BANDWIDTH_HZ",
    "ENV_DAMPING_RATIO",
    "SAMPLE_PERIOD_S",
    "SENSOR_BANDWIDTH_HZ",
    "ContactAxis",
    "Environment",
    "closed_loop_matrix",
    "closed_loop_poles",
    "critical_gain_curve",
    "critical_gain_scale",
    "effective_mass",
    "growth_rate",
    "identify_modes",
    "inverse_task_inertia",
    "locus_of",
    "loop_zeros",
    "root_locus",
    "significant_modes",
    "stability_margin",
    "state_matrix",
    "state_names",
    "state_space",
    "zeros_of",
]

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

ACTUATOR_BANDWIDTH_HZ = 20.0
#: Default force-sensor / wrench-filter bandwidth [Hz]: None, an ideal sensor, as the law has no
#: wrench filter; a stiff sensor spring with a light tool resonates far above the loop bandwidth.
SENSOR_BANDWIDTH_HZ: float | None = None
#: Default cut-off of the acceleration estimator [Hz] (controller/law.py's default).
ACCEL_FILTER_HZ = ACCELERATION_FILTER_HZ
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
    lam_inv = inverse_task_inertia(model, data, q, frame_id, idx)
    if kind == "mobility":
        mob = float(u @ lam_inv @ u)
        return math.inf if mob <= 0.0 else 1.0 / mob
    if kind == "task":
        cond = np.linalg.cond(lam_inv)
        if not math.isfinite(cond) or cond > 1e10:
            raise ConfigError("q", f"task-space inertia is singular here (cond(Λ⁻¹) = {cond:.3g})")
        return float(u @ np.linalg.solve(lam_inv, u))
    raise ConfigError("kind", f"= {kind!r} is not one of ('mobility', 'task')")


def inverse_task_inertia(model: pin.Model, data: pin.Data, q: FloatArray, frame_id: int,
                         rows: Sequence[int]) -> FloatArray:
    """Λ⁻¹ = J M⁻¹ Jᵀ: J the ``rows`` of the world-aligned frame Jacobian, M⁻¹ with armature."""
    minv = inverse_mass_matrix(model, data, q)
    J = _jacobian(model, data, q, frame_id)[list(rows)]
    return J @ minv @ J.T


def state_names(axis: ContactAxis) -> tuple[str, ...]:
    """Names of the states of :func:`state_space`'s model of ``axis``, in order."""
    if axis.sample_period_s is None:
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
        return tuple(names)
    names = ["x", "xdot", "f_a"] + (["f_s"] if axis.sensor_bandwidth_hz is not None else [])
    names += ["v_prev", "a_hat", "x_m", "xdot_m"] + (["xi"] if axis.pid else [])
    names += [f"f_delay{j}" for j in range(1, axis.sensor_delay_steps + 1)]
    return tuple(names)


def _selector(index: dict[str, int], name: str) -> FloatArray:
    """The row vector that picks state ``name`` out of a state laid out by ``index``."""
    r = np.zeros(len(index))
    r[index[name]] = 1.0
    return r


def _system(a0: FloatArray, b: FloatArray, c: FloatArray, dt: float | None) -> signal.StateSpace:
    """The compensator loop as scipy's state space: input the U_c force, output U_c at scale 1."""
    args = (a0, b.reshape(-1, 1), c.reshape(1, -1), np.zeros((1, 1)))
    return signal.StateSpace(*args) if dt is None else signal.StateSpace(*args, dt=dt)


def _continuous(axis: ContactAxis, env: Environment) -> signal.StateSpace:
    names = state_names(axis)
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
    return _system(a0, b, c, None)


def _sampled(axis: ContactAxis, env: Environment, dt: float) -> signal.StateSpace:
    # Plant p = [x, ẋ, f_a, (f_s)], input f_cmd held over each period (zero-order hold).
    pn = ["x", "xdot", "f_a"] + (["f_s"] if axis.sensor_bandwidth_hz is not None else [])
    npl = len(pn)
    m = axis.mass
    w_tau = 2.0 * math.pi * axis.actuator_bandwidth_hz
    ap = np.zeros((npl, npl))
    bp = np.zeros((npl, 1))
    ap[0, 1] = 1.0
    ap[1] = [-env.stiffness / m, -env.damping / m, 1.0 / m] + [0.0] * (npl - 3)
    ap[2, 2] = -w_tau
    bp[2] = w_tau
    if axis.sensor_bandwidth_hz is not None:
        ws = 2.0 * math.pi * axis.sensor_bandwidth_hz
        ap[3] = [-ws * env.stiffness, -ws * env.damping, 0.0, -ws]
    # Exact zero-order-hold discretisation (scipy: the exponential of the augmented matrix).
    phi, gam, *_ = signal.cont2discrete(
        (ap, bp, np.eye(npl), np.zeros((npl, 1))), dt, method="zoh")
    gam = gam[:, 0]

    # Controller memory at the start of cycle k: v_prev = ẋ_(k-1), â_(k-1), δ_(k-1), δ̇_(k-1), ξ,
    # then f_s of samples k−1 ... k−d.
    names = state_names(axis)
    n = len(names)
    nd = axis.sensor_delay_steps
    dn = list(names[n - nd:]) if nd else []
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
    return _system(a0, b, c, dt)


def state_space(axis: ContactAxis, env: Environment) -> signal.StateSpace:
    """The compensator loop of one axis in contact, as a ``scipy.signal.StateSpace``.

    Input u: the compensator force U_c [N] (where it enters the loop); output y: U_c at gain
    scale 1, :math:`y = C z`; ``D = 0``. Closing the loop with :math:`u = s\\, y` gives the
    closed loop at gain scale s, :math:`A(s) = A + s B C` (:func:`closed_loop_matrix`); s = 0 is
    the conventional torque-based impedance control. States: :func:`state_names`.

    Continuous model (``axis.sample_period_s is None``, a ``StateSpaceContinuous``), the
    equations of the module docstring. States: x [m], ẋ [m/s], f_a [N] (actuator force at the
    endpoint), then as configured â [m/s²] (estimator), f_s [N] (sensor), w [N] (Padé delay),
    x_m [m], ẋ_m [m/s], ξ [m·s] (PID).

    Sampled model (default, period T, a ``StateSpaceDiscrete`` with ``dt = T``): the plant (arm,
    environment, actuator lag, sensor) is discretised exactly under a zero-order hold of the
    command (``scipy.signal.cont2discrete``), and the controller is the law's own update, cycle k
    reading :math:`x_k, \\dot x_k, f_{s,k}`::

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


def closed_loop_matrix(system: signal.StateSpace, gain_scale: float) -> FloatArray:
    """A(s) = A + s B C: the state (or transition) matrix with the loop closed at scale s."""
    return system.A + gain_scale * (system.B @ system.C)


def _to_continuous(system: signal.StateSpace, eig: ComplexArray) -> ComplexArray:
    """Eigenvalues as continuous-time poles [1/s]: λ itself, or log(z)/T when sampled.

    Eigenvalues z = 0 of a sampled model (pure delays) map to -inf and are dropped.
    """
    if system.dt is None:
        return eig.astype(np.complex128)
    eig = eig[np.abs(eig) > 1e-12]
    return (np.log(eig.astype(np.complex128)) / system.dt).astype(np.complex128)


def _margin(system: signal.StateSpace, gain_scale: float) -> float:
    """max Re λ [1/s] (continuous) or log(max |z|)/T (sampled) of A(s): < 0 is stable."""
    eig = np.linalg.eigvals(closed_loop_matrix(system, gain_scale))
    if system.dt is None:
        return float(eig.real.max())
    rho = float(np.abs(eig).max())
    return -math.inf if rho == 0.0 else math.log(rho) / system.dt


def _tolerance(system: signal.StateSpace) -> float:
    """Margin below which a pole counts as not unstable (eigenvalue round-off) [1/s]."""
    if system.dt is None:
        return 1e-9 * max(1.0, float(np.abs(system.A).max()))
    return 1e-9 / system.dt


def state_matrix(axis: ContactAxis, env: Environment, gain_scale: float) -> FloatArray:
    """Closed-loop state (or transition) matrix A(s), compensator gains scaled by ``gain_scale``."""
    return closed_loop_matrix(state_space(axis, env),
                              _positive("gain_scale", gain_scale, allow_zero=True))


def closed_loop_poles(axis: ContactAxis, env: Environment, gain_scale: float) -> ComplexArray:
    """Closed-loop poles [1/s] (log(z)/T for the sampled model), by decreasing real part."""
    system = state_space(axis, env)
    a = closed_loop_matrix(system, _positive("gain_scale", gain_scale, True))
    poles = _to_continuous(system, np.linalg.eigvals(a).astype(np.complex128))
    return poles[np.argsort(-poles.real, kind="stable")]


def stability_margin(axis: ContactAxis, env: Environment, gain_scale: float) -> float:
    """Largest real part of the closed-loop poles [1/s]; < 0 is asymptotically stable."""
    return _margin(state_space(axis, env), _positive("gain_scale", gain_scale, allow_zero=True))


def root_locus(
    axis: ContactAxis, env: Environment, gain_scales: Sequence[float] | FloatArray
) -> ComplexArray:
    """Closed-loop poles [1/s] for each gain scale, shape (len(gain_scales), n), branches matched.

    Consecutive pole sets are paired by the assignment that minimises the total distance
    (``scipy.optimize.linear_sum_assignment``) so that column j follows one branch of the
    locus. Sampled-model poles are mapped to λ = log(z)/T (z = 0 poles dropped).
    """
    return locus_of(state_space(axis, env), gain_scales)


def locus_of(system: signal.StateSpace, gain_scales: Sequence[float] | FloatArray) -> ComplexArray:
    """:func:`root_locus` of an assembled loop (:func:`state_space`)."""
    scales = np.asarray(gain_scales, dtype=np.float64)
    bc = system.B @ system.C
    # Every scale's eigenvalues in one batched LAPACK call.
    eigs = np.linalg.eigvals(system.A[None] + scales[:, None, None] * bc[None])
    rows: list[ComplexArray] = []
    prev: ComplexArray | None = None
    for eig in eigs:
        poles = _to_continuous(system, eig.astype(np.complex128))
        if prev is None or poles.size != prev.size:
            poles = poles[np.argsort(-poles.real, kind="stable")]
        else:
            _, col = optimize.linear_sum_assignment(np.abs(prev[:, None] - poles[None, :]))
            poles = poles[col]
        rows.append(poles)
        prev = poles
    width = max(r.size for r in rows)
    out = np.full((scales.size, width), np.nan + 0j, dtype=np.complex128)
    for k, r in enumerate(rows):
        out[k, : r.size] = r
    return out


def loop_zeros(axis: ContactAxis, env: Environment) -> ComplexArray:
    """Finite zeros of the compensator loop L = C (λI − A)⁻¹ B [1/s] (log(z)/T if sampled).

    As s → ∞ the closed-loop poles that stay finite tend to these zeros: one in the right
    half-plane (outside the unit circle, sampled) means high compensator gains are unstable.
    Computed as the finite generalised eigenvalues of the Rosenbrock system pencil
    :math:`\\left(\\begin{smallmatrix} A & B \\\\ C & D \\end{smallmatrix}\\right) - \\lambda
    \\left(\\begin{smallmatrix} I & 0 \\\\ 0 & 0 \\end{smallmatrix}\\right)`
    (``scipy.linalg.eigvals``, QZ), which needs no characteristic polynomial (see
    docs/DESIGN.md for why not ``StateSpace.zeros``).
    """
    return zeros_of(state_space(axis, env))


def zeros_of(system: signal.StateSpace) -> ComplexArray:
    """:func:`loop_zeros` of an assembled loop (:func:`state_space`)."""
    a, b, c, d = system.A, system.B, system.C, system.D
    n = a.shape[0]
    pencil = np.block([[a, b], [c, d]])
    e = np.zeros_like(pencil)
    e[:n, :n] = np.eye(n)
    alpha, beta = linalg.eigvals(pencil, e, homogeneous_eigvals=True)
    # Infinite eigenvalues (β = 0 up to round-off) are not zeros; |λ| beyond 1e12 (rad/s, or
    # |z| sampled) is one of them.
    finite = np.abs(alpha) < 1e12 * np.abs(beta)
    lam = alpha[finite] / beta[finite]
    if system.dt is not None:
        lam = lam[np.abs(lam) > 1e-8]  # z = 0: a pure delay, λ = −∞ (round-off puts it ~1e-11)
    zeros = _to_continuous(system, lam.astype(np.complex128))
    # By decreasing real part, the upper member of a conjugate pair first.
    return zeros[np.lexsort((-zeros.imag, -np.round(zeros.real, 9)))]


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
    (max Re λ > 0), then finds the crossing in log s on that grid interval with Brent's method
    (``scipy.optimize.brentq``) to relative accuracy ``rtol``.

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
    system = state_space(axis, env)
    tol = _tolerance(system)
    if _margin(system, 0.0) > tol:
        return 0.0
    grid = np.geomspace(s_min, s_max, 121)
    lo = 0.0
    for s in grid:
        if _margin(system, float(s)) > tol:
            hi = float(s)
            break
        lo = float(s)
    else:
        return math.inf
    if lo == 0.0:
        lo = s_min * 1e-3
        if _margin(system, lo) > tol:
            return 0.0

    def excess(log_s: float) -> float:
        return _margin(system, math.exp(log_s)) - tol

    # rtol on s is an absolute tolerance on log s; Brent keeps the root bracketed.
    log_star = optimize.brentq(excess, math.log(lo), math.log(hi), xtol=rtol, rtol=4 * np.finfo(float).eps)
    return math.exp(log_star)


def critical_gain_curve(
    stiffnesses: Sequence[float] | FloatArray, axis: ContactAxis, **kwargs: Any
) -> FloatArray:
    """:func:`critical_gain_scale` for each k_e [N/m]; kwargs as there."""
    return np.array([critical_gain_scale(float(k), axis, **kwargs) for k in stiffnesses])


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
    modes = significant_modes(y, dt, min_weight)
    return max(m["real"] for m in modes) if modes else -math.inf


def significant_modes(y: Sequence[float] | FloatArray, dt: float,
                       min_weight: float = 1e-3) -> list[dict[str, float]]:
    """The modes of ``y`` (:func:`identify_modes`) whose weight is at least ``min_weight``."""
    return [m for m in identify_modes(y, dt) if m["weight"] >= min_weight]

