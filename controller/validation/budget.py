"""The battery's torque budget: what the runs ask of each joint, held within its rating.

Two shares of every joint's rating, fixed before any run:

* **The load** (:data:`STEP_LOAD_MAX`): the plant's gravity, the unsensed hold disturbance and
  the force step — the static load at home and, for the step, its *transient* in the
  linearised closed loop (:func:`controller.analysis.force_step_torque`), whose peak exceeds
  the static one wherever the gains overshoot or the joint damping and the posture terms resist
  the task's motion (:func:`step_load_cap`).
* **The noise** (:data:`NOISE_LOAD_MAX`): the velocity sensor's noise through the law's
  velocity and acceleration feedback (:func:`velocity_noise_torque`). The acceleration
  feedback ``(M̂ − Jᵀ M_o J) â`` differentiates the measured velocity: in the null space of a
  redundant task that is ``M̂ â`` unreduced, and on simple_humanoid's waist (M̂_ii 22 kg·m²,
  rated 30 N·m) 2 mrad/s of noise through the 40 Hz estimator is 8.8 N·m of torque, one
  standard deviation (measured on the project's plant: 8.8). :func:`acceleration_filter`
  lowers the estimator's cut-off until three standard deviations fit, where the closed loop
  stays stable.

The two add up to the rating: a run that keeps to the budget does not saturate but for
friction and the model error, which the battery measures.

Besides the ratings, the endpoint force itself has a stiffness: ``∂(J(q)ᵀ F)/∂q`` turns a
push along one axis into a torque on the joints that move the others, and where it outweighs
the law's static stiffness the arm buckles under the battery's own push
(:func:`buckling_load`; PR2's laser tilt: 0.13 N along z against the 240 N of its torso's
friction floor).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from controller import Robot, TaskSpace
from controller.analysis import (
    Stability,
    _jacobian,
    _terms,
    conventional_joint_stiffness,
    feedback_matrices,
    force_step_torque,
    geometric_stiffness,
    stability_of,
)
from controller.gains import ACCELERATION_FILTER_HZ, MODES
from controller.home import _dof_names
from controller.validation.plant import static_load

#: The force step's load (static and transient: gravity, the hold disturbance, the step)
#: stays within this fraction of each joint's rating where the stiffness would ask for more:
#: a stiff target (one raised to the gravity floor: 32 kN/m on alex's spine-and-neck chain)
#: times the nominal displacement asked 1.6 kN, 223 % of the spine's rating, and the battery's
#: runs saturated and diverged on the battery's own push. The friction floor of the step
#: (FRICTION_MARGIN bands) is not cut: where it alone is infeasible the design takes another
#: axis (:func:`controller.validation.design.design`), and where none carries it the runs say so.
STEP_LOAD_MAX = 0.8
#: The hold disturbance and the force step together stay within this fraction of the
#: :func:`buckling_load` along their axis **[choice: a 2× margin for the plant's heavier links
#: and the arm moving off home]**.
BUCKLING_USE = 0.5
#: Three standard deviations of the torque noise stay within this fraction of each rating
#: (the rest of it: STEP_LOAD_MAX).
NOISE_LOAD_MAX = 1.0 - STEP_LOAD_MAX
NOISE_SIGMAS = 3.0
#: The velocity sensor's noise the budget is for [rad/s]: the battery's plant
#: (:class:`rt.sim.PlantConfig`'s ``velocity_noise``).
VELOCITY_NOISE = 2e-3
#: The acceleration estimator's cut-offs tried, the law's default first [Hz].
FILTER_HZ = (ACCELERATION_FILTER_HZ, 20.0, 10.0, 5.0)
#: The horizon of the step's transient [s]: the slowest target (1 Hz, ζ 0.4) has peaked.
TRANSIENT_S = 2.0


def velocity_noise_torque(robot: Robot, task: TaskSpace, impedance: Any, compensator: Any,
                          mode: str, joint_damping: np.ndarray, filter_hz: float,
                          velocity_noise: float = VELOCITY_NOISE, dt: float = 1e-3) -> np.ndarray:
    """One standard deviation of the commanded torque from white velocity-sensor noise [N·m].

    The law feeds the measured velocity back twice: ``K_v v`` (``−Jᵀ(B_o + K_v) J − D``) and
    ``K_a â`` (``M̂ − Jᵀ M_o J``) with ``â_k = (1 − α) â_(k−1) + (α/dt)(v_k − v_(k−1))``. For
    noise n of standard deviation σ on every joint, independent from cycle to cycle, torque i
    has the variance ``σ² Σ_j [(K_a,ij α/dt + K_v,ij)² + (K_a,ij α/dt)² (1 − β)/(1 + β)]``,
    β = 1 − α (the estimator's impulse response, squared and summed). Open loop: the noise is
    far above the loop's bandwidth, so the arm barely moves with it — the heavy joints, where
    the budget binds, agree with simulation within 2 %; a light wrist joint that does move
    with it reads up to 17 % more (tests/test_budget.py).
    """
    t = _terms(robot, task, impedance, compensator, mode, None, None)
    m_o, b_o, _ = t.impedance
    K_a, K_v = feedback_matrices(t.M_hat, t.J, m_o, b_o, t.compensator[1], joint_damping)
    alpha = 1.0 - math.exp(-2.0 * math.pi * filter_hz * dt)
    beta = 1.0 - alpha
    g = K_a * (alpha / dt)
    var = (g + K_v) ** 2 + g ** 2 * (1.0 - beta) / (1.0 + beta)
    return velocity_noise * np.sqrt(var.sum(axis=1))


def noise_share(robot: Robot, task: TaskSpace, gains: Any, filter_hz: float) -> np.ndarray:
    """NOISE_SIGMAS standard deviations of the torque noise (the noisiest mode) over each
    joint's rating, (nv,)."""
    sigma = np.max([velocity_noise_torque(robot, task, gains.impedance, gains.compensator, mode,
                                          gains.joint_damping, filter_hz) for mode in MODES],
                   axis=0)
    return NOISE_SIGMAS * sigma / np.asarray(robot.torque_limit, dtype=float)


def acceleration_filter(robot: Robot, task: TaskSpace, gains: Any, plant_model: Any,
                        dt: float, stable_radius: float) -> tuple[float, str, Stability]:
    """The acceleration estimator's cut-off [Hz], a note for the gain rule ("" at the law's
    default) and the least stable mode's closed loop with it: the first of FILTER_HZ whose
    torque noise fits NOISE_LOAD_MAX of every rating (:func:`noise_share`); a lower cut-off
    only where the closed loop stays as stable as the design asks in every mode
    (:func:`stability_of` on the design plant: ρ below ``stable_radius``, or below the
    default's own ρ where that is above it). Where none fits, the quietest of those tried (the
    default, with the gains' stability, is always one), said in the note unless it is the
    default."""
    tried: list[tuple[float, np.ndarray, Stability]] = []
    for hz in FILTER_HZ:
        if hz == FILTER_HZ[0]:
            worst = gains.stability
        else:
            worst = max((stability_of(robot, task, gains.impedance, gains.compensator, mode,
                                      joint_damping=gains.joint_damping,
                                      posture_stiffness=gains.posture, filter_hz=hz,
                                      plant_model=plant_model, dt=dt) for mode in MODES),
                        key=lambda st: st.radius)
            if not worst.radius < max(stable_radius, gains.stability.radius):
                continue
        tried.append((hz, noise_share(robot, task, gains, hz), worst))
        if np.all(tried[-1][1] <= NOISE_LOAD_MAX):
            hz, share, worst = tried[-1]
            break
    else:  # none fits: the quietest
        hz, share, worst = min(tried, key=lambda t: float(np.max(t[1])))
    if hz == FILTER_HZ[0]:
        return hz, "", worst
    j = int(np.argmax(share))
    return hz, (f", acceleration filter {hz:g} Hz (the velocity noise through the law: "
                f"{NOISE_SIGMAS:g}σ {100 * share[j]:.0f} % of "
                f"{_dof_names(robot.model)[j]}'s rating)"), worst


def step_load_cap(robot: Robot, plant: Robot, unit: np.ndarray, hold_disturbance: np.ndarray,
                  response: np.ndarray | None = None) -> float:
    """The largest push ``s`` [N] along ``unit`` whose load stays within STEP_LOAD_MAX of every
    joint's rating: ``a + s r`` with ``a = g − Jᵀ d`` (at home, the plant's masses ×
    PLANT_MASS_SCALE and the hold disturbance d) and ``r`` the load per newton of push — the
    static ``−Jᵀ u``, and every row of ``response`` (:func:`step_response`). 0 where gravity
    and the hold disturbance alone exceed it, ∞ where no joint bounds it."""
    g, jt = static_load(robot, plant)
    a = g - jt @ hold_disturbance  # the load before the push ...
    rates = [-jt @ unit]  # ... and its rate per newton of push
    if response is not None:
        rates.extend(response)
    b = np.asarray(rates)
    cap = STEP_LOAD_MAX * np.asarray(robot.torque_limit, dtype=float)
    if np.any(np.abs(a) > cap):
        return 0.0
    room = np.where(b > 0, (cap - a) / np.where(b > 0, b, 1.0),
                    np.where(b < 0, (cap + a) / np.where(b < 0, -b, 1.0), np.inf))
    return float(np.min(room))


def step_response(robot: Robot, task: TaskSpace, gains: Any, unit: np.ndarray,
                  plant_model: Any, filter_hz: float, dt: float) -> np.ndarray:
    """The commanded torque's change per newton of the force step along ``unit``, every cycle
    of TRANSIENT_S in every mode (:func:`controller.analysis.force_step_torque` on the design
    plant), stacked: (3 · cycles, nv)."""
    return np.vstack([force_step_torque(
        robot, task, gains.impedance, gains.compensator, mode, unit,
        joint_damping=gains.joint_damping, posture_stiffness=gains.posture,
        filter_hz=filter_hz, plant_model=plant_model, dt=dt, seconds=TRANSIENT_S)
        for mode in MODES])


def buckling_load(robot: Robot, task: TaskSpace, stiffness: np.ndarray,
                  posture_stiffness: Any, unit: np.ndarray) -> float:
    """The endpoint force along ``unit`` [N] at which the arm buckles at home: where the
    static stiffness ``Jᵀ diag(stiffness) J + K_q`` stops being positive definite against the
    force's geometric stiffness ``H_u = ∂(J(q)ᵀ u)/∂q``, i.e. ``1 / λ_max(K⁻¹ H_u)``; ∞ where
    no force along ``unit`` buckles it (λ_max ≤ 0, or a static stiffness that is singular: the
    stability analysis judges that one; H_u: :func:`controller.analysis.geometric_stiffness`).
    ``stiffness`` per task row: the design passes
    K_o + K_p, the compensated modes' (the battery judges the stiffness in those; the
    conventional law's K_o alone buckles sooner, and the Panda's passes the battery with its
    hold and step above that load: friction and the arm moving off home hold it). Analysis
    only (the law inverts nothing)."""
    model = robot.model
    J = _jacobian(model, model.createData(), robot.q_home, robot.frame_id)[list(task.rows)]
    K = conventional_joint_stiffness(J, stiffness, posture_stiffness)
    H = geometric_stiffness(robot, range(3), unit)
    try:
        lam = float(np.max(np.linalg.eigvals(np.linalg.solve(K, H)).real))
    except np.linalg.LinAlgError:
        return math.inf
    return 1.0 / lam if lam > 0.0 else math.inf
