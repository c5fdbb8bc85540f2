"""Design-time analysis of the law on an arm: nothing here runs in the control cycle.

The acceleration feedback of eq. 2 (``M̂ â`` with â estimated from past samples) is a loop of
its own (SPEC §2): with â_k = a_(k−1) and an exact model its iteration matrix is
``I − M⁻¹ Jᵀ M_o J``, stable while the target inertia stays under twice the endpoint's
effective mass Λ = (J M⁻¹ Jᵀ)⁻¹, and marginal (eigenvalue 1) in every direction the task does
not see. The controller's estimator filter and the actuator lag change this, so check the arm
you have: :func:`acceleration_loop_radius` at a configuration, :func:`stable_target_inertia`
for the largest safe M_o by halving. Λ is inverted here — for analysis, never in the law.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pinocchio as pin

from controller.allocation import compute_minverse
from controller.robots import Robot
from controller.task import TaskSpace

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _jacobian(model: pin.Model, data: pin.Data, q: np.ndarray, frame_id: int) -> np.ndarray:
    return pin.computeFrameJacobian(model, data, q, frame_id, _LWA)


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
    filter_hz: float | None = 40.0,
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
    filter_hz: float | None = 40.0,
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
