"""The null space of a redundant task: the posture springs and how far it gives way.

The law's posture term ``K_q (q_posture − q)`` is not projected out of the task (a projection
inverts J or J M⁻¹ Jᵀ, which the paper's law avoids), so the springs are kept as weak as holds
the null space against the gravity-model error the design allows for, joint by joint
(docs/VALIDATION.md, "Holding the null space"). Analysis only: nothing here runs in the law.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from controller import Robot, TaskSpace
from controller.analysis import _jacobian
from controller.validation.plant import PLANT_MASS_SCALE

#: The target stiffness of each task axis is at least this fraction of the gravity stiffness
#: the axis carries (:func:`controller.validation.design.gravity_stiffness_floor`): a plant 20 % heavier than its model
#: (``mass_plus20``) is then still held with a 2× margin; softer, the arm drifts away from
#: home at 0 Hz (a real eigenvalue above 1).
GRAVITY_STIFFNESS_MARGIN = 0.4


def gravity_stiffness_magnitude(robot: Robot) -> np.ndarray:
    """|Ĝ| at home: the gravity stiffness ∂ĝ/∂q (symmetric, the potential's Hessian) with its
    eigenvalues replaced by their magnitudes [N·m/rad]."""
    G = np.array(pin.computeGeneralizedGravityDerivatives(robot.model, robot.model.createData(),
                                                          robot.q_home))
    w, V = np.linalg.eigh(0.5 * (G + G.T))
    return (V * np.abs(w)) @ V.T


#: The posture springs hold a redundant task's null space within this **[choice]** against the
#: gravity-model error the design allows for: ĝ off by PLANT_MASS_SCALE − 1 (10 %). Half the
#: battery's NULL_DRIFT_MAX_RAD; the other half is for friction and the hold's transient.
NULL_DEFLECTION_RAD = 0.05


def null_space_deflection(robot: Robot, task: TaskSpace, k_q: np.ndarray,
                          gravity_error: float = PLANT_MASS_SCALE - 1.0) -> np.ndarray:
    """The joint deflection [rad] at which the posture springs K_q balance a gravity-model
    error of ``gravity_error`` × ĝ(q_home), with the task held.

    The PID integral holds the task (J Δq = 0), so Δq = N z with N an orthonormal basis of
    null(J). The task force Jᵀ F has no part in the null space (Nᵀ Jᵀ = 0), so the null-space
    part of the static balance is ``Nᵀ (K_q N z − gravity_error ĝ) = 0``. Alex's wrist roll,
    0.07 N·m/rad, lets the arm's shoulder fall 0.08 rad that way and rolls 0.17 rad (0.10 and
    0.13 rad measured in the battery's hold). Analysis only (the SVD is not in the law).
    """
    return _deflection(*_null_balance(robot, task), k_q, gravity_error)


def null_basis(robot: Robot, task: TaskSpace) -> np.ndarray:
    """N, an orthonormal basis of null(J_task) at home (nv × 0 where there is none): the
    posture's analysis and the battery's null-space check (SVD: analysis only)."""
    model = robot.model
    J = _jacobian(model, model.createData(), robot.q_home, robot.frame_id)[task.rows]
    _, sv, Vt = np.linalg.svd(J)
    rank = int(np.sum(sv > 1e-9 * max(float(sv[0]), 1e-300)))
    return Vt[rank:].T


def _null_balance(robot: Robot, task: TaskSpace) -> tuple[np.ndarray, np.ndarray]:
    """N (:func:`null_basis`) and ĝ(q_home): what :func:`null_space_deflection` needs besides
    the springs."""
    model = robot.model
    return null_basis(robot, task), pin.computeGeneralizedGravity(model, model.createData(),
                                                                  robot.q_home)


def _deflection(N: np.ndarray, g: np.ndarray, k_q: np.ndarray,
                gravity_error: float = PLANT_MASS_SCALE - 1.0) -> np.ndarray:
    """Δq = N z with ``Nᵀ (K_q N z − gravity_error ĝ) = 0`` (:func:`null_space_deflection`)."""
    if N.shape[1] == 0:
        return np.zeros(N.shape[0])
    z = np.linalg.lstsq(N.T @ (np.asarray(k_q, float)[:, None] * N), N.T @ (gravity_error * g),
                        rcond=None)[0]
    return N @ z


def posture_springs(robot: Robot, M: np.ndarray, posture_hz: float) -> np.ndarray:
    """The posture springs before :func:`posture_stiffening`: ``M̂_ii (2π posture_hz)²``, at
    least GRAVITY_STIFFNESS_MARGIN × the joint's own gravity stiffness (SO-101: 0.03 N·m/rad of
    a plant 10 % heavier against a 2e-3 N·m/rad posture at 0.2 Hz drifts away at 0 Hz)."""
    joint_floor = GRAVITY_STIFFNESS_MARGIN * np.diag(gravity_stiffness_magnitude(robot))
    return np.maximum(np.diag(M) * (2.0 * math.pi * posture_hz) ** 2, joint_floor)


#: Rounds of :func:`posture_stiffening` at most (TIAGo's arms come within 0.01 % of the bound
#: in 40-100: the factors converge from below).
POSTURE_ROUNDS = 100
#: The largest per-joint factor of :func:`posture_stiffening` **[choice, fitted]**: between the
#: per-joint designs that passed (up to 838×) and those that did not (2 130× and more: TIAGo's
#: finger joints, xArm7's wrist) in the example-robot-data runs of 2026-12-21.
POSTURE_FACTOR_MAX = 1000.0


def posture_stiffening(robot: Robot, task: TaskSpace, k_q: np.ndarray,
                       per_joint: bool = True) -> np.ndarray:
    """Factors s_i ≥ 1 on the posture springs that hold the null space within
    NULL_DEFLECTION_RAD of the gravity error (:func:`null_space_deflection`).

    Per joint first: each round raises K_q,i by ``|Δq_i| / NULL_DEFLECTION_RAD`` on the joints
    whose deflection exceeds it, until none does (or POSTURE_ROUNDS). Only the joints that sag
    are stiffened: the posture is not projected out of the task, so a spring on a joint the task
    moves adds to the endpoint stiffness the PID integral has to work off. One factor on every
    joint stiffened TIAGo dual's left arm 13× to hold its light wrist, and the PID's stiffness
    came out 12 % off K_o in the battery; per joint it passes (as do the arms of alex's sake
    hand, G1's right hand, iCub's left arm, TIAGo's without a hand).

    Where that needs more than POSTURE_FACTOR_MAX on a joint (a finger joint of TIAGo's hand,
    2 100–6 800×; xArm7's wrist 2 800×), one factor on every joint, the least that holds the
    bound (Δq scales as 1/s): per joint, those chains diverged or read 17–36 % off K_o.
    ``per_joint=False`` asks for that one factor directly.
    """
    N, g = _null_balance(robot, task)  # the same for every round: only the springs change
    k_q = np.asarray(k_q, dtype=float)
    sag0 = np.abs(_deflection(N, g, k_q))
    if per_joint:
        s, sag = np.ones(robot.nv), sag0
        for _ in range(POSTURE_ROUNDS):
            if sag.max() <= NULL_DEFLECTION_RAD:
                break
            s *= np.maximum(1.0, sag / NULL_DEFLECTION_RAD)
            sag = np.abs(_deflection(N, g, s * k_q))
        if s.max() <= POSTURE_FACTOR_MAX:
            return s
    return np.full(robot.nv, max(1.0, float(sag0.max()) / NULL_DEFLECTION_RAD))
