"""The null space of a redundant task: the posture springs and how far it gives way.

The law's posture term ``K_q (q_posture − q)`` is not projected at run time (a projection
inverts J or J M⁻¹ Jᵀ, which the paper's law avoids), so the springs are kept as weak as holds
the null space against the gravity-model error the design allows for, joint by joint
(docs/VALIDATION.md, "Holding the null space"); what the stiffening adds above them is a
constant matrix through the projector on the task's null space at home
(:func:`posture_in_null_space`). Analysis only: nothing here runs in the law.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin

from controller import Robot, TaskSpace
from controller.analysis import _jacobian, geometric_stiffness, posture_matrix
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
    """The joint deflection [rad] at which the posture springs K_q balance a plant
    ``gravity_error`` heavier than the model (the design's plant: links × PLANT_MASS_SCALE;
    negative: lighter), with the task held.

    The PID integral holds the task (J Δq = 0), so Δq = N z with N an orthonormal basis of
    null(J). With a plant ε heavier, the law's ĝ leaves ``−ε ĝ`` unbalanced; the integral
    force F_I = ε F₁, ``Jᵀ F₁ = ĝ`` in the least-squares sense, takes the part the task can
    carry, and the null-space part of the linearised balance is

        ``Nᵀ (K_q + ε Ĝ − ε H₁) N z = −ε Nᵀ ĝ``

    with Ĝ = ∂ĝ/∂q and H₁ = ∂(J(q)ᵀ F₁)/∂q, the geometric stiffness of the integral force:
    it holds the gravity of the whole arm at the control frame, and on light distal joints
    it outweighs their springs. TIAGo's ring finger, 0.13 N·m/rad, feels 12.7 N there and
    rolls 0.11 rad (the nonlinear balance) where the springs alone predict 0.016; the battery's
    hold measured 0.125. Alex's wrist roll, 0.07 N·m/rad, lets the arm's shoulder fall 0.08
    rad and rolls 0.17 rad (0.10 and 0.13 rad measured). Where ``Nᵀ(K_q + ε Ĝ − ε H₁)N`` is
    not positive definite the null space buckles: the deflection is ``inf`` on the joints of
    that mode. Analysis only (the SVD and the differences are not in the law).
    """
    return _deflection(_null_balance(robot, task), k_q, gravity_error)


def null_basis(robot: Robot, task: TaskSpace) -> np.ndarray:
    """N, an orthonormal basis of null(J_task) at home (nv × 0 where there is none): the
    posture's analysis and the battery's null-space check (SVD: analysis only)."""
    model = robot.model
    J = _jacobian(model, model.createData(), robot.q_home, robot.frame_id)[task.rows]
    _, sv, Vt = np.linalg.svd(J)
    rank = int(np.sum(sv > 1e-9 * max(float(sv[0]), 1e-300)))
    return Vt[rank:].T


@dataclasses.dataclass(frozen=True)
class _NullBalance:
    """What :func:`null_space_deflection` needs besides the springs, at home: N
    (:func:`null_basis`), ĝ, Ĝ = ∂ĝ/∂q and H₁ (the integral force's geometric stiffness)."""

    N: np.ndarray
    g: np.ndarray
    G: np.ndarray
    H: np.ndarray


def _null_balance(robot: Robot, task: TaskSpace) -> _NullBalance:
    """:class:`_NullBalance` of the arm at home; H₁ by central differences of Pinocchio's
    frame Jacobian along the tangent space (``pin.integrate``)."""
    model = robot.model
    data = model.createData()
    q = robot.q_home
    g = np.array(pin.computeGeneralizedGravity(model, data, q))
    G = np.array(pin.computeGeneralizedGravityDerivatives(model, data, q))
    rows = list(task.rows)
    f1 = np.linalg.lstsq(_jacobian(model, data, q, robot.frame_id)[rows].T, g, rcond=None)[0]
    H = geometric_stiffness(robot, rows, f1)
    return _NullBalance(null_basis(robot, task), g, 0.5 * (G + G.T), H)


def _deflection(balance: _NullBalance, k_q: np.ndarray,
                gravity_error: float = PLANT_MASS_SCALE - 1.0) -> np.ndarray:
    """Δq = N z of :func:`null_space_deflection` (ε = gravity_error)."""
    N = balance.N
    if N.shape[1] == 0:
        return np.zeros(N.shape[0])
    K = posture_matrix(k_q, N.shape[0])
    eps = gravity_error
    A = N.T @ (K + eps * (balance.G - balance.H)) @ N
    w, V = np.linalg.eigh(0.5 * (A + A.T))
    if w[0] <= 1e-12 * max(float(np.abs(w).max()), 1e-300):  # the null space buckles
        mode = np.abs(N @ V[:, 0])
        return np.where(mode > 0.1 * mode.max(), math.inf, 0.0)
    return N @ np.linalg.solve(A, -eps * (N.T @ balance.g))


def posture_in_null_space(robot: Robot, task: TaskSpace, k_q: np.ndarray,
                          stiffened: np.ndarray) -> np.ndarray:
    """``diag(k_q) + P diag(stiffened − k_q) P`` [N·m/rad]: the springs of
    :func:`posture_springs` on the diagonal, and what :func:`posture_stiffening`'s factors (and
    a higher posture frequency: the position fallback's) add above them through P = N Nᵀ, the
    projector on the task's null space at home (:func:`null_basis`); ``stiffened`` itself
    where nothing is added.

    In the null space it is the stiffened springs (Nᵀ P D P N = Nᵀ D N), so
    :func:`null_space_deflection` and the factors are unchanged; along the task the factors
    add nothing at home (P Jᵀ = 0), so the PID integral has no more of the posture to work off.
    On the diagonal, TIAGo dual's left palm found no stable pose gains with its per-joint
    factors and took one factor, 10×, on every joint: a static endpoint stiffness 13× K_o, and
    the PID read 14 % off it. Through P the same factor leaves it at 1.3× K_o and it passes
    (its three left palm chains alike).
    The springs themselves stay on the diagonal: their share along the task holds the
    conventional law against the gravity stiffness (Panda's gravity floor through P slows its
    conventional loop from 1.9 s to 4.2 s; every spring through P diverges). P is a constant
    of the design (one SVD at home): the law multiplies by a matrix and inverts nothing."""
    k_q = np.asarray(k_q, dtype=float)
    extra = np.asarray(stiffened, dtype=float) - k_q
    if not np.any(extra > 0.0):
        return np.asarray(stiffened, dtype=float)
    N = null_basis(robot, task)
    P = N @ N.T
    K = np.diag(k_q) + P @ (extra[:, None] * P)
    return 0.5 * (K + K.T)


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
#: :func:`posture_stiffening`'s largest factor per round **[choice]**: Δq scales as 1/s only
#: where the springs outweigh the gravity and integral-force terms; near buckling (alex's neck,
#: 0.21 N·m/rad against 0.23 N·m/rad of the integral force's geometric stiffness) one round's
#: |Δq| / bound, 24×, overshoots what the bound needs (13×). A mode that buckles (unbounded
#: Δq) takes this factor too.
POSTURE_STEP_MAX = 2.0


def posture_stiffening(robot: Robot, task: TaskSpace, k_q: np.ndarray,
                       per_joint: bool = True) -> np.ndarray:
    """Factors s_i ≥ 1 on the posture springs that hold the null space within
    NULL_DEFLECTION_RAD of the gravity error (:func:`null_space_deflection`).

    Per joint first: each round raises K_q,i by ``|Δq_i| / NULL_DEFLECTION_RAD`` (at most
    POSTURE_STEP_MAX) on the joints whose deflection exceeds it, until none does (or
    POSTURE_ROUNDS). Only the joints that sag are stiffened: the springs themselves stay on the
    diagonal (:func:`posture_in_null_space`), so a spring on a joint the task moves adds to the
    endpoint stiffness the PID integral has to work off. One factor on every
    joint stiffened TIAGo dual's left arm 13× to hold its light wrist, and the PID's stiffness
    came out 12 % off K_o in the battery; per joint it passes (as do the arms of alex's sake
    hand, G1's right hand, iCub's left arm, TIAGo's without a hand).

    Where that needs more than POSTURE_FACTOR_MAX on a joint (a finger joint of TIAGo's hand,
    2 100–6 800×; xArm7's wrist 2 800×), one factor on every joint, the least that holds the
    bound (raised by the same rule): per joint, those chains diverged or read 17–36 % off K_o.
    ``per_joint=False`` asks for that one factor directly.
    """
    balance = _null_balance(robot, task)  # the same for every round: only the springs change
    k_q = np.asarray(k_q, dtype=float)

    def factors(k: np.ndarray) -> np.ndarray:  # |Δq| / bound, at most POSTURE_STEP_MAX
        return np.minimum(np.abs(_deflection(balance, k)) / NULL_DEFLECTION_RAD,
                          POSTURE_STEP_MAX)

    sag0 = factors(k_q)
    if per_joint:
        s, sag = np.ones(robot.nv), sag0
        for _ in range(POSTURE_ROUNDS):
            if sag.max() <= 1.0 + 1e-3:
                break
            s *= np.maximum(1.0, sag)
            sag = factors(s * k_q)
        if s.max() <= POSTURE_FACTOR_MAX and sag.max() <= 1.0 + 1e-3:
            return s
    # One factor: Δq scales as 1/s only where the gravity terms are small beside the springs;
    # the factor is raised until the bound holds (at most POSTURE_ROUNDS times).
    f = max(1.0, float(sag0.max()))
    for _ in range(POSTURE_ROUNDS):
        over = float(factors(f * k_q).max())
        if over <= 1.0 + 1e-3:
            break
        f *= over
    return np.full(robot.nv, f)
