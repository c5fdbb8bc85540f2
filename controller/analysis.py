"""Design-time analysis of the law on an arm: nothing here runs in the control cycle.

The acceleration feedback of eq. 2 (``M̂ â`` with â estimated from past samples) is a loop of
its own (SPEC §2): with â_k = a_(k−1) and an exact model its iteration matrix is
``I − M⁻¹ Jᵀ M_o J``, stable while the target inertia stays under twice the endpoint's
effective mass Λ = (J M⁻¹ Jᵀ)⁻¹, and marginal (eigenvalue 1) in every direction the task does
not see. The controller's estimator filter and the actuator lag change this.

That loop alone is not the verdict. The impedance and the compensator feed the arm's velocity
and position back through the same physical endpoint mass Λ: above the filter's and the lag's
bandwidth the arm no longer feels M_o but Λ, and ``(B_o + K_v) dt / Λ`` near one drives it
unstable however stable the acceleration loop is (finger_edu: M_o = 2 kg on Λ = 0.03–0.1 kg,
acceleration loop ρ 0.83, closed loop ρ > 1, diverging within 150 ms). :func:`closed_loop_matrix`
is the whole cycle linearised about a configuration at rest — the plant (its own inertia,
armature and gravity stiffness, viscous friction) integrated exactly over the control period
with the torque held, the actuator lag, the acceleration estimator, every term of the law in
effect for the mode (M̂â, ĝ, the impedance, the compensator with its integral, joint damping and
posture) — and :func:`closed_loop_radius` its spectral radius, the one to trust:
:func:`stability` for a controller as built, :func:`stable_design` for the design rule.
Coulomb friction, saturation and the sensor noise are left out (they do not destabilise a
loop that is stable without them; friction can hide an unstable one). Λ is inverted here — for
analysis, never in the law.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pinocchio as pin
import scipy.linalg

from controller.allocation import compute_minverse
from controller.gains import ACCELERATION_FILTER_HZ
from controller.robots import Robot
from controller.task import TaskSpace

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _jacobian(model: pin.Model, data: pin.Data, q: np.ndarray, frame_id: int) -> np.ndarray:
    # (6, nv) even for one joint: Pinocchio's bindings return a 6-vector when nv == 1.
    return pin.computeFrameJacobian(model, data, q, frame_id, _LWA).reshape(6, model.nv)


def mass_matrix(model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """M(q), symmetric (CRBA fills the upper triangle)."""
    M = pin.crba(model, data, q)
    return np.triu(M) + np.triu(M, 1).T


def inverse_mass_matrix(model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """M(q)⁻¹ from ``pin.computeMinverse`` (armature included), symmetric (some Pinocchio
    versions fill the upper triangle only)."""
    return compute_minverse(model, data, q, np.empty((model.nv, model.nv)))


def task_inertia(model: pin.Model, q: np.ndarray, frame_id: int, rows: np.ndarray) -> np.ndarray:
    """Λ = (J M⁻¹ Jᵀ)⁻¹ of the task rows — analysis only, never in the control law."""
    data = model.createData()
    J = _jacobian(model, data, q, frame_id)[rows]
    M = mass_matrix(model, data, q)
    return np.linalg.inv(J @ np.linalg.solve(M, J.T))


def acceleration_loop_matrix(
    M_hat: np.ndarray,
    M_plant: np.ndarray,
    J: np.ndarray,
    m_o: np.ndarray,
    dt: float,
    filter_hz: float | None = ACCELERATION_FILTER_HZ,
    lag_hz: float | None = 20.0,
) -> np.ndarray:
    """Iteration matrix of the acceleration feedback of the law, per control cycle (SPEC §2).

    The part of τ that depends on the estimated acceleration is ``G â`` with
    ``G = M̂ − Jᵀ M_o J``. With the controller's first-order filter ``â ← â + α (a − â)``
    (``α = 1 − exp(−2π f_a dt)``), the actuator lag ``τ_a ← τ_a + β (τ − τ_a)``
    (``β = 1 − exp(−2π f_lag dt)``) and the plant ``a = M⁻¹ τ_a``, the state ``(â, τ_a)`` obeys::

        τ_a' = (1 − β) τ_a + β G â
        â'   = (1 − α) â + α M⁻¹ τ_a'

    Without filter or lag (α = β = 1) and with ``M = M̂`` this is SPEC §2's ``I − M⁻¹ Jᵀ M_o J``.

    Args:
        M_hat: Controller's joint inertia (nv, nv) [kg·m²].
        M_plant: Plant's joint inertia (armature, mass error) (nv, nv).
        J: Task Jacobian (n, nv).
        m_o: Target inertia per task row (n,).
        dt: Control period [s].
        filter_hz: Acceleration-filter cut-off [Hz]; ``None``: â_k = a_(k−1) exactly.
        lag_hz: Actuator torque bandwidth [Hz]; ``None``: ideal actuator.

    Returns:
        The (2 nv, 2 nv) matrix acting on ``(â, τ_a)`` (or (nv, nv) on ``â`` without a lag).
    """
    nv = M_hat.shape[0]
    eye = np.eye(nv)
    G = M_hat - J.T @ np.diag(m_o) @ J
    Minv = np.linalg.inv(M_plant)
    a = 1.0 if filter_hz is None else 1.0 - math.exp(-2.0 * math.pi * filter_hz * dt)
    if lag_hz is None:
        return (1.0 - a) * eye + a * Minv @ G
    b = 1.0 - math.exp(-2.0 * math.pi * lag_hz * dt)
    return np.block([[(1.0 - a) * eye + a * b * Minv @ G, a * (1.0 - b) * Minv],
                     [b * G, (1.0 - b) * eye]])


def acceleration_loop_radius(M_hat: np.ndarray, M_plant: np.ndarray, J: np.ndarray,
                             m_o: np.ndarray, dt: float, **kw: float | None) -> float:
    """Spectral radius of :func:`acceleration_loop_matrix`."""
    return float(np.max(np.abs(np.linalg.eigvals(
        acceleration_loop_matrix(M_hat, M_plant, J, m_o, dt, **kw)))))


def acceleration_loop_radius_at(
    robot: Robot,
    task: TaskSpace,
    inertia: np.ndarray,
    q: np.ndarray | None = None,
    *,
    dt: float = 1e-3,
    filter_hz: float | None = ACCELERATION_FILTER_HZ,
    lag_hz: float | None = 20.0,
    plant_armature: float | np.ndarray = 0.0,
) -> float:
    """Spectral radius of the acceleration loop of ``robot`` at ``q`` (default: its home).

    Args:
        robot: The controller's model.
        task: The task space.
        inertia: Target inertia M_o per task axis (n,) [kg, kg·m²].
        q: Configuration (nq,).
        dt: Control period [s].
        filter_hz: The controller's acceleration filter [Hz] (``acceleration_filter_hz``).
        lag_hz: The actuator's torque bandwidth [Hz]; None for an ideal actuator.
        plant_armature: Reflected rotor inertia the plant has and the model lacks [kg·m²].

    Returns:
        ρ: < 1 stable, = 1 marginal (directions the task does not see), > 1 unstable.
    """
    model = robot.model
    data = model.createData()
    q = robot.q_home if q is None else q
    M_hat = mass_matrix(model, data, q)
    M_plant = M_hat + np.diag(np.broadcast_to(np.asarray(plant_armature, dtype=float), (model.nv,)))
    J = _jacobian(model, data, q, robot.frame_id)[task.rows]
    m_o = np.broadcast_to(np.asarray(inertia, dtype=float), (task.dim,))
    return acceleration_loop_radius(M_hat, M_plant, J, m_o, dt, filter_hz=filter_hz, lag_hz=lag_hz)


def stable_target_inertia(
    robot: Robot,
    task: TaskSpace,
    inertia: np.ndarray,
    q: np.ndarray | None = None,
    *,
    halvings: int = 12,
    **kw: Any,
) -> np.ndarray:
    """The requested target inertia, halved until the acceleration loop is not unstable.

    The design rule of ``impedance validate`` (docs/VALIDATION.md); ``kw`` as in
    :func:`acceleration_loop_radius_at`. Raises ``ValueError`` if ``halvings`` do not suffice.
    """
    m_o = np.broadcast_to(np.asarray(inertia, dtype=float), (task.dim,)).copy()
    for _ in range(halvings + 1):
        if acceleration_loop_radius_at(robot, task, m_o, q, **kw) <= 1.0 + 1e-9:
            return m_o
        m_o *= 0.5
    raise ValueError(f"{robot.name}: no stable target inertia within {halvings} halvings")


def _discrete_plant(M_plant: np.ndarray, K_plant: np.ndarray, D_plant: np.ndarray, dt: float,
                    lag_hz: float | None, external: bool = False,
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(A_d, B_d, B_ext) of the linearised plant over one period with its inputs held (exact
    ZOH): B_d for the commanded torque; with ``external``, B_ext for a torque on the links
    (Jᵀ F_e of an endpoint force, which no actuator lag delays), else None.

    State ``(δq, v, τ_a)`` (``(δq, v)`` without a lag): ``M a = τ_a − K δq − D v + τ_ext``,
    ``τ̇_a = ω (τ_cmd − τ_a)`` with ``ω = 2π f_lag``.
    """
    nv = M_plant.shape[0]
    Minv = np.linalg.inv(M_plant)
    z, eye = np.zeros((nv, nv)), np.eye(nv)
    if lag_hz is None:
        A = np.block([[z, eye], [-Minv @ K_plant, -Minv @ D_plant]])
        B = np.vstack([z, Minv])
    else:
        w = 2.0 * math.pi * lag_hz
        A = np.block([[z, eye, z], [-Minv @ K_plant, -Minv @ D_plant, Minv], [z, z, -w * eye]])
        B = np.vstack([z, z, w * eye])
    ns = A.shape[0]
    m = 2 * nv if external else nv
    aug = np.zeros((ns + m, ns + m))
    aug[:ns, :ns], aug[:ns, ns:ns + nv] = A, B
    if external:
        aug[nv:2 * nv, ns + nv:] = Minv
    E = scipy.linalg.expm(aug * dt)
    return E[:ns, :ns], E[:ns, ns:ns + nv], (E[:ns, ns + nv:] if external else None)


def closed_loop_matrix(
    M_hat: np.ndarray,
    J: np.ndarray,
    impedance: tuple[np.ndarray, np.ndarray, np.ndarray],
    compensator: tuple[np.ndarray, np.ndarray, np.ndarray],
    dt: float,
    *,
    M_plant: np.ndarray | None = None,
    gravity_stiffness_hat: np.ndarray | None = None,
    gravity_stiffness_plant: np.ndarray | None = None,
    plant_damping: np.ndarray | None = None,
    joint_damping: np.ndarray | None = None,
    posture_stiffness: np.ndarray | None = None,
    filter_hz: float | None = ACCELERATION_FILTER_HZ,
    lag_hz: float | None = 20.0,
) -> np.ndarray:
    """Iteration matrix of the whole control cycle, linearised about a configuration at rest.

    The controller of :class:`controller.ImpedanceController` (``update`` then the plant for
    ``dt`` with the torque held), to first order in ``(δq, v)`` with no sensed force (the
    virtual reference X_m is driven by F_e alone, so it is not part of the loop)::

        â_k = (1 − α) â_(k−1) + (α/dt)(v_k − v_(k−1))                 the estimator
        I_k = I_(k−1) − dt J δq_k                                      ∫(X_m − X), updated first
        τ_k = (M̂ − Jᵀ M_o J) â_k + (Ĝ − Jᵀ (K_o + K_p) J − K_q) δq_k
              − (Jᵀ (B_o + K_v) J + D) v_k + Jᵀ K_i I_k
        plant: M a = τ_a − G δq − D_p v,  τ̇_a = ω (τ_k − τ_a) over [k dt, (k+1) dt]

    (Ĝ, G: the gravity stiffness ∂g/∂q of the model and of the plant). With ``K = B = 0``,
    no compensator and no lag this reduces to SPEC §2's ``I − M⁻¹ Jᵀ M_o J`` on â.

    Args:
        M_hat: The controller's joint inertia (nv, nv) [kg·m²].
        J: Task Jacobian (n, nv), world-aligned rows of the task.
        impedance: (M_o, B_o, K_o) per task row, each (n,).
        compensator: (K_p, K_v, K_i) in effect per task row, each (n,); zeros: conventional.
        dt: Control period [s].
        M_plant: The plant's joint inertia (armature, mass error); default ``M_hat``.
        gravity_stiffness_hat: Ĝ = ∂ĝ/∂q of the model (nv, nv); default zero.
        gravity_stiffness_plant: G = ∂g/∂q of the plant; default ``gravity_stiffness_hat``.
        plant_damping: The plant's viscous joint friction (nv,) [N·m·s/rad]; default zero.
        joint_damping: The law's joint damping D (nv,).
        posture_stiffness: The law's posture stiffness K_q, (nv,) springs or an (nv, nv) matrix.
        filter_hz: The acceleration filter's cut-off [Hz]; ``None``: â_k = (v_k − v_(k−1))/dt.
        lag_hz: The actuator's torque bandwidth [Hz]; ``None``: ideal actuator.

    Returns:
        The square matrix acting on ``(δq, v, τ_a, â, v_prev, I)`` (τ_a without a lag, I
        without an integral term).
    """
    return _closed_loop(
        M_hat, J, impedance, compensator, dt, M_plant=M_plant,
        gravity_stiffness_hat=gravity_stiffness_hat,
        gravity_stiffness_plant=gravity_stiffness_plant, plant_damping=plant_damping,
        joint_damping=joint_damping, posture_stiffness=posture_stiffness, filter_hz=filter_hz,
        lag_hz=lag_hz).A


@dataclasses.dataclass(frozen=True)
class _Loop:
    """:func:`closed_loop_matrix` and the maps a driven response needs: the commanded torque
    ``τ_k = T x_k`` (before any input), the plant's ZOH input matrices for the command (Bd)
    and for a torque on the links themselves (B_ext: an endpoint force, no actuator lag), and
    the rows of the integral in the state (``ii``, empty without one)."""

    A: np.ndarray
    T: np.ndarray
    Bd: np.ndarray
    B_ext: np.ndarray | None
    ns: int
    ii: slice


def _closed_loop(M_hat: np.ndarray, J: np.ndarray, impedance: Any, compensator: Any, dt: float,
                 *, M_plant: np.ndarray | None = None,
                 gravity_stiffness_hat: np.ndarray | None = None,
                 gravity_stiffness_plant: np.ndarray | None = None,
                 plant_damping: np.ndarray | None = None, joint_damping: np.ndarray | None = None,
                 posture_stiffness: Any = None, filter_hz: float | None = ACCELERATION_FILTER_HZ,
                 lag_hz: float | None = 20.0, external: bool = False) -> _Loop:
    nv = M_hat.shape[0]
    m_o, b_o, k_o = (np.asarray(g, dtype=float) for g in impedance)
    kp, kv, ki = (np.asarray(g, dtype=float) for g in compensator)
    zero = np.zeros((nv, nv))
    M_p = M_hat if M_plant is None else M_plant
    G_hat = zero if gravity_stiffness_hat is None else gravity_stiffness_hat
    G_p = G_hat if gravity_stiffness_plant is None else gravity_stiffness_plant
    D_p = np.diag(np.zeros(nv) if plant_damping is None else np.asarray(plant_damping, float))
    D = np.zeros(nv) if joint_damping is None else np.asarray(joint_damping, dtype=float)
    K_q = posture_matrix(0.0 if posture_stiffness is None else posture_stiffness, nv)

    Ad, Bd, B_ext = _discrete_plant(M_p, G_p, D_p, dt, lag_hz, external)
    ns = Ad.shape[0]
    n = J.shape[0]
    with_int = bool(np.any(ki > 0.0))
    ni = n if with_int else 0
    size = ns + 2 * nv + ni
    # Rows of the sampled quantities as maps of the closed-loop state x_k.
    iq, iv = slice(0, nv), slice(nv, 2 * nv)
    ia, ivp, ii = slice(ns, ns + nv), slice(ns + nv, ns + 2 * nv), slice(ns + 2 * nv, size)
    alpha = 1.0 if filter_hz is None else 1.0 - math.exp(-2.0 * math.pi * filter_hz * dt)
    S_a = np.zeros((nv, size))  # â_k
    S_a[:, iv] = (alpha / dt) * np.eye(nv)
    S_a[:, ia] = (1.0 - alpha) * np.eye(nv)
    S_a[:, ivp] = -(alpha / dt) * np.eye(nv)
    S_i = np.zeros((ni, size))  # I_k
    if with_int:
        S_i[:, iq] = -dt * J
        S_i[:, ii] = np.eye(n)
    # τ_k = K_a â_k + K_x δq_k + K_v v_k + K_i I_k
    K_a, K_v = feedback_matrices(M_hat, J, m_o, b_o, kv, D)
    K_x = G_hat - J.T @ ((k_o + kp)[:, None] * J) - K_q
    T = K_a @ S_a
    T[:, iq] += K_x
    T[:, iv] += K_v
    if with_int:
        T += (J.T * ki) @ S_i
    A = np.zeros((size, size))
    A[:ns, :ns] = Ad
    A[:ns] += Bd @ T
    A[ia] = S_a
    A[ivp, iv] = np.eye(nv)
    if with_int:
        A[ii] = S_i
    return _Loop(A=A, T=T, Bd=Bd, B_ext=B_ext, ns=ns, ii=ii)


def feedback_matrices(M_hat: np.ndarray, J: np.ndarray, m_o: np.ndarray, b_o: np.ndarray,
                      kv: np.ndarray, joint_damping: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The law's linearised feedback of the estimated acceleration and of the velocity:
    ``K_a = M̂ − Jᵀ M_o J`` and ``K_v = −Jᵀ (B_o + K_v) J − D`` (per task row: M_o, B_o, the
    compensator's K_v; D per joint), as :func:`closed_loop_matrix` has them."""
    K_a = M_hat - J.T @ (m_o[:, None] * J)
    K_v = -J.T @ ((b_o + kv)[:, None] * J) - np.diag(np.asarray(joint_damping, dtype=float))
    return K_a, K_v


def closed_loop_radius(*args: Any, **kw: Any) -> float:
    """Spectral radius of :func:`closed_loop_matrix` (same arguments)."""
    return float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(*args, **kw)))))


@dataclasses.dataclass(frozen=True)
class Stability:
    """The linearised closed loop of a controller on a plant at a configuration (:func:`stability`).

    Attributes:
        radius: Spectral radius ρ of the cycle's iteration matrix: < 1 stable; = 1 marginal
            (a direction nothing acts on, e.g. the null space of a redundant task without
            joint damping); > 1 unstable.
        frequency_hz: Frequency of the slowest-decaying (or fastest-growing) mode [Hz].
        time_constant_s: Its time to grow or decay by e: ``dt / |ln ρ|`` [s] (inf at ρ = 1).
        acceleration_radius: The acceleration loop alone (:func:`acceleration_loop_radius`),
            for comparison: a necessary condition, not a sufficient one.
    """

    radius: float
    frequency_hz: float
    time_constant_s: float
    acceleration_radius: float

    @property
    def stable(self) -> bool:
        return self.radius < 1.0 - 1e-9


def _model_terms(model: pin.Model, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M(q) with the model's armature, ∂g/∂q) at q."""
    data = model.createData()
    M = mass_matrix(model, data, q)
    G = pin.computeGeneralizedGravityDerivatives(model, data, q)
    return M, np.array(G)


def stability(
    ctrl: Any,
    q: np.ndarray | None = None,
    *,
    plant_model: pin.Model | None = None,
    plant_damping: np.ndarray | None = None,
    dt: float = 1e-3,
    lag_hz: float | None = 20.0,
    mode: str | None = None,
) -> Stability:
    """The linearised closed loop of ``ctrl`` (an :class:`~controller.ImpedanceController`).

    Args:
        ctrl: The controller as built: its model, task, impedance, compensator, acceleration
            filter, joint damping and posture stiffness.
        q: Configuration at rest (default: the robot's home).
        plant_model: The plant's model (its masses, armature); default: the controller's
            (an exact model). :attr:`rt.sim.SimulatedArm.model` is the simulator's.
        plant_damping: The plant's viscous joint friction (nv,); default none (conservative).
        dt: Control period [s].
        lag_hz: The actuator's torque bandwidth [Hz] (the simulator's: 20 Hz); ``None``: ideal.
        mode: Compensator mode to analyse (default: ``ctrl.mode``).

    Returns:
        :class:`Stability`.
    """
    return stability_of(
        ctrl.robot, ctrl.task, ctrl.impedance, ctrl.compensator, ctrl.mode if mode is None else mode,
        q, joint_damping=ctrl.joint_damping, posture_stiffness=ctrl.posture_stiffness,
        filter_hz=ctrl.acceleration_filter_hz, plant_model=plant_model,
        plant_damping=plant_damping, dt=dt, lag_hz=lag_hz)


def stability_of(
    robot: Robot,
    task: TaskSpace,
    impedance: Any,
    compensator: Any,
    mode: str,
    q: np.ndarray | None = None,
    *,
    joint_damping: np.ndarray | None = None,
    posture_stiffness: np.ndarray | None = None,
    filter_hz: float | None = ACCELERATION_FILTER_HZ,
    plant_model: pin.Model | None = None,
    plant_damping: np.ndarray | None = None,
    dt: float = 1e-3,
    lag_hz: float | None = 20.0,
) -> Stability:
    """:func:`stability` from the controller's parts, before building it (a design search).

    Args:
        robot: The controller's model.
        task: The task space.
        impedance: :class:`~controller.TargetImpedance` (broadcast to the task).
        compensator: :class:`~controller.CompensatorGains`.
        mode: ``conventional``, ``pd`` or ``pid``.
        q, plant_model, plant_damping, dt, lag_hz: As :func:`stability`.
        joint_damping, posture_stiffness, filter_hz: The law's options of the same names.
    """
    t = _terms(robot, task, impedance, compensator, mode, q, plant_model)
    A = closed_loop_matrix(
        t.M_hat, t.J, t.impedance, t.compensator, dt, M_plant=t.M_plant,
        gravity_stiffness_hat=t.G_hat, gravity_stiffness_plant=t.G_plant,
        plant_damping=plant_damping, joint_damping=joint_damping,
        posture_stiffness=posture_stiffness, filter_hz=filter_hz, lag_hz=lag_hz)
    lam = np.linalg.eigvals(A)
    k = int(np.argmax(np.abs(lam)))
    rho = float(abs(lam[k]))
    freq = abs(float(np.angle(lam[k]))) / (2.0 * math.pi * dt)
    tc = math.inf if abs(math.log(rho)) < 1e-15 else dt / abs(math.log(rho))
    acc = acceleration_loop_radius(t.M_hat, t.M_plant, t.J, t.impedance[0], dt,
                                   filter_hz=filter_hz, lag_hz=lag_hz)
    return Stability(radius=rho, frequency_hz=freq, time_constant_s=tc, acceleration_radius=acc)


@dataclasses.dataclass(frozen=True)
class _Terms:
    """The linearisation's inputs at q: both inertias and gravity stiffnesses, the task rows
    of the Jacobian (and the frame's linear rows, for an endpoint force), the gains per row."""

    M_hat: np.ndarray
    G_hat: np.ndarray
    M_plant: np.ndarray
    G_plant: np.ndarray
    J: np.ndarray
    J_linear: np.ndarray
    impedance: tuple[np.ndarray, np.ndarray, np.ndarray]
    compensator: tuple[np.ndarray, np.ndarray, np.ndarray]


def _terms(robot: Robot, task: TaskSpace, impedance: Any, compensator: Any, mode: str,
           q: np.ndarray | None, plant_model: pin.Model | None) -> _Terms:
    q = robot.q_home if q is None else np.asarray(q, dtype=float)
    model = robot.model
    M_hat, G_hat = _model_terms(model, q)
    M_p, G_p = (M_hat, G_hat) if plant_model is None else _model_terms(plant_model, q)
    J6 = _jacobian(model, model.createData(), q, robot.frame_id)
    n = task.dim
    imp = tuple(np.broadcast_to(np.asarray(g, dtype=float), (n,))
                for g in (impedance.inertia, impedance.damping, impedance.stiffness))
    comp = tuple(np.broadcast_to(np.asarray(g, dtype=float), (n,))
                 for g in compensator.for_mode(mode))
    return _Terms(M_hat, G_hat, M_p, G_p, J6[task.rows], J6[:3], imp, comp)  # type: ignore[arg-type]


def force_step_torque(
    robot: Robot,
    task: TaskSpace,
    impedance: Any,
    compensator: Any,
    mode: str,
    unit: np.ndarray,
    q: np.ndarray | None = None,
    *,
    joint_damping: np.ndarray | None = None,
    posture_stiffness: Any = None,
    filter_hz: float | None = ACCELERATION_FILTER_HZ,
    plant_model: pin.Model | None = None,
    dt: float = 1e-3,
    lag_hz: float | None = 20.0,
    seconds: float = 3.0,
) -> np.ndarray:
    """The commanded joint torque's change per newton of a force step at the endpoint,
    cycle by cycle, in the linearised closed loop of :func:`closed_loop_matrix` (N·m/N).

    The step is a force along ``unit`` (world axes, 3-vector) that both pushes the arm
    (``Jᵀ F_e`` on the links from cycle 0 on) and is sensed: the virtual reference of eq. 6
    integrates it as the law does (semi-implicit Euler), and in the ``pd`` and ``pid`` modes the
    compensator tracks X_m. Row k is ``τ_k − τ_(-1)`` for a 1 N step, so a step of s newtons
    from a static load τ₀ commands ``τ₀ + s · row`` while the loop stays linear (no friction,
    no saturation). Its peak is the transient's demand, which the static ``−Jᵀ u`` at home
    understates wherever the gains overshoot or the joint damping and the posture terms resist
    the task's motion (simple_humanoid's waist: 17 N·m static for a 72 N step, saturated at
    30 N·m within 0.3 s); the last rows also hold the settled load where the arm has moved
    ``F / K_o`` (gravity's and the posture's change with it).

    Args: as :func:`stability_of` (no plant damping: none is assumed); ``seconds``: the
    horizon.

    Returns:
        (round(seconds / dt), nv) array.
    """
    t = _terms(robot, task, impedance, compensator, mode, q, plant_model)
    loop = _closed_loop(
        t.M_hat, t.J, t.impedance, t.compensator, dt, M_plant=t.M_plant,
        gravity_stiffness_hat=t.G_hat, gravity_stiffness_plant=t.G_plant,
        joint_damping=joint_damping, posture_stiffness=posture_stiffness, filter_hz=filter_hz,
        lag_hz=lag_hz, external=True)
    assert loop.B_ext is not None
    m_o, b_o, k_o = t.impedance
    kp, kv, ki = t.compensator
    unit = np.asarray(unit, dtype=float)
    # The sensed force in the task's rows: its position rows (an endpoint force has no moment).
    f_task = np.zeros(task.dim)
    for row, axis in enumerate(task.position_axes):
        f_task[row] = unit[axis]
    tau_ext = t.J_linear.T @ unit
    ext = loop.B_ext @ tau_ext  # the push on the plant per cycle, constant
    steps = int(round(seconds / dt))
    out = np.empty((steps, t.M_hat.shape[0]))
    x = np.zeros(loop.A.shape[0])
    delta, delta_v = np.zeros(task.dim), np.zeros(task.dim)
    with_int = loop.ii.stop > loop.ii.start
    for k in range(steps):
        delta_v += dt * (f_task - b_o * delta_v - k_o * delta) / m_o  # eq. 6, as the law
        delta += dt * delta_v
        # the compensator's reference terms, the integral's share of X_m first
        u_int = dt * delta
        tau_ref = t.J.T @ (kp * delta + kv * delta_v + ki * u_int)
        tau = loop.T @ x + tau_ref
        out[k] = tau
        x_next = loop.A @ x
        x_next[:loop.ns] += loop.Bd @ tau_ref + ext
        if with_int:
            x_next[loop.ii] += u_int
        x = x_next
    return out


def static_stiffness(robot: Robot, task: TaskSpace, stiffness: Any,
                     posture_stiffness: Any = 0.0, q: np.ndarray | None = None) -> np.ndarray:
    """The task stiffness the law without compensator realises at rest (dim × dim) [N/m, N·m/rad].

    At rest the conventional law is the target spring ``Jᵀ(−K_o Δx)`` and the posture springs
    ``−K_q Δq`` (one per joint, or the (nv, nv) matrix given: they act on the task too unless
    K_q Jᵀ = 0); an endpoint force f is held where
    ``(Jᵀ K_o J + K_q) Δq = Jᵀ f``, so the task compliance is ``C = J (Jᵀ K_o J + K_q)⁺ Jᵀ``
    and the stiffness its inverse (``K_o`` itself without a posture term). The compensator's
    integral removes the posture's share (SPEC §2); this is what the conventional and, as an
    upper bound, the PD mode show. Gravity-model error and friction are left out.
    """
    q = robot.q_home if q is None else np.asarray(q, dtype=float)
    model = robot.model
    J = _jacobian(model, model.createData(), q, robot.frame_id)[task.rows]
    C = J @ np.linalg.pinv(conventional_joint_stiffness(J, stiffness, posture_stiffness)) @ J.T
    return np.linalg.pinv(C)


def conventional_joint_stiffness(J: np.ndarray, stiffness: Any,
                                 posture_stiffness: Any = 0.0) -> np.ndarray:
    """``Jᵀ K_o J + K_q`` [N·m/rad]: the springs the conventional law is at rest, in joint space
    (J: the task rows of the Jacobian; :func:`static_stiffness`, and the friction rest of
    :func:`controller.validation.plant.sliding_band`)."""
    k = np.broadcast_to(np.asarray(stiffness, dtype=float), (J.shape[0],))
    return J.T @ (k[:, None] * J) + posture_matrix(posture_stiffness, J.shape[1])


def geometric_stiffness(robot: Robot, rows: Any, force: np.ndarray) -> np.ndarray:
    """``∂(J(q)ᵀ F)/∂q`` at home, symmetrised [N·m/rad]: the stiffness of a constant force
    ``F`` on the frame's Jacobian ``rows`` (world-aligned), by central differences along the
    tangent space (``pin.integrate``, step 1e-6). Analysis only."""
    model = robot.model
    data = model.createData()
    q = robot.q_home
    rows = list(rows)

    def torque(dq: np.ndarray) -> np.ndarray:
        return _jacobian(model, data, pin.integrate(model, q, dq), robot.frame_id)[rows].T @ force

    h = 1e-6
    H = np.column_stack([(torque(h * e) - torque(-h * e)) / (2.0 * h) for e in np.eye(model.nv)])
    return 0.5 * (H + H.T)


def posture_matrix(posture_stiffness: Any, nv: int) -> np.ndarray:
    """The law's posture stiffness as an (nv, nv) matrix: a scalar or (nv,) springs on the
    diagonal, an (nv, nv) matrix as it is [N·m/rad]."""
    k_q = np.asarray(posture_stiffness, dtype=float)
    if k_q.shape == (nv, nv):
        return k_q
    return np.diag(np.broadcast_to(k_q, (nv,)))
