"""The validation battery's design rules: gains and disturbances derived from the arm.

Everything :mod:`controller.validation.battery` needs for one arm comes from its nominal model,
with no per-arm tuning table (:func:`design`, :class:`Setup`): the task space (:func:`task_for`),
the target impedance (the paper's 2.0 kg, 1.0 Hz, ζ 0.4, halved until the acceleration loop is
stable), the compensator, the null-space terms of a redundant task, the force step and the
unsensed hold disturbance sized from the plant's friction band (:func:`friction_band`,
:func:`hold_direction`), the stroke of the slow trajectory and the singular configuration the
battery approaches (:func:`singular_configuration`). The plant
(:mod:`controller.validation.plant`) is the arm built differently from that model.

Unlike the control law (``controller`` proper: no time, no I/O, no simulator),
``controller.validation`` depends on ``rt``'s plants (:class:`rt.sim.SimulatedArm`, and
:class:`rt.mujoco_sim.MujocoArm` for ``plant="mujoco"``): it is what a user calls to validate
the law on an arm from Python. ``impedance validate`` (``bench/validate.py``) is its command.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from typing import Any

import numpy as np
import pinocchio as pin

from controller import CompensatorGains, ImpedanceController, Robot, TargetImpedance, TaskSpace
from controller.analysis import Stability, _jacobian, mass_matrix, stability_of, task_inertia
from controller.home import GRAVITY_FRACTION
from controller.robots import URDF_DIR
from controller.task import task_fit, task_for  # noqa: F401 (task_for: re-exported)
from controller.validation.budget import (  # noqa: F401 (re-exported: their old home)
    BUCKLING_USE,
    FILTER_HZ,
    STEP_LOAD_MAX,
    acceleration_filter,
    buckling_load,
    step_load_cap,
    step_response,
)
from controller.validation.plant import (  # noqa: F401 (re-exported: the old home of these)
    ARMATURE_FRACTION,
    BAND_MOBILITY,
    CONTROL_DT,
    FRICTION_GRAVITY_FRACTION,
    PHYSICS_DT,
    PLANT_MASS_SCALE,
    PLANTS,
    URDF_FRICTION_SCALE,
    axis_reach,
    friction_band,
    hold_direction,
    plant_for,
    plant_friction,
    plant_robot,
    sliding_band,
    static_load,
)
from controller.validation.posture import (  # noqa: F401 (re-exported: their old home)
    GRAVITY_STIFFNESS_MARGIN,
    NULL_DEFLECTION_RAD,
    POSTURE_FACTOR_MAX,
    POSTURE_ROUNDS,
    gravity_stiffness_magnitude,
    null_basis,
    null_space_deflection,
    posture_in_null_space,
    posture_springs,
    posture_stiffening,
)
from controller.variants import scale_link_masses


@dataclasses.dataclass(frozen=True)
class Setup:
    """Everything the battery needs for one arm, derived from its nominal model.

    Attributes:
        task: The task space: 6-D pose for arms with ≥ 6 joints, else position on the axes the
            arm can move (``xz`` for the paper's 2-DOF arm).
        impedance: Target impedance.
        compensator: PD/PID gains (paper: error dynamics 2.0 Hz, ζ 0.7).
        joint_damping: Null-space damping D [N·m·s/rad] (0 for non-redundant tasks).
        posture_stiffness: Null-space posture stiffness K_q [N·m/rad] (0 for non-redundant).
        reach: Distance from the first joint to the endpoint at home [m].
        force: Sensed force of the force step, world axes [N]: along ``hold_disturbance``
            (world ±z, or ± the task's last position axis; another position axis where the
            joints cannot carry FRICTION_MARGIN friction bands along that one), sized for 5 cm
            at K_o (at most 10 % of the reach and AXIS_REACH_USE of the chain's travel along it,
            :func:`axis_reach`), its load within STEP_LOAD_MAX of the ratings at rest and in
            its transient (:func:`controller.validation.budget.step_load_cap`), and at least
            FRICTION_MARGIN friction bands.
        force_axis: Task row of the force step.
        hold_disturbance: Unsensed constant endpoint force during the hold and the force step,
            world axes [N]: FRICTION_MARGIN friction bands along the force step's axis, signed
            to add to the plant's gravity-model error (:func:`hold_direction`), so that the hold
            check moves the arm whatever its friction (SPEC §2: e_ss = d / K_o conventional,
            d / (K_o + K_p) PD, 0 PID).
        friction_band: The plant's friction band at the endpoint along the force direction [N]
            (:func:`battery_band`).
        stroke: Trajectory stroke, world axes [m].
        q_singular: The singular configuration approached.
        armature: The plant's reflected rotor inertia [kg·m²], (nv,).
        mu_max: Largest eigenvalue μ of Λ̂⁻¹ M_o at home (SPEC §2), for the report.
        task_reason: Why this task (:func:`controller.task.task_fit`), one sentence.
        gain_rule: Which candidate of :func:`stable_gains` the gains come from (one line).
        stability: The linearised closed loop of the least stable mode on the design plant
            (:func:`controller.analysis.stability_of`); ``stability.stable`` False when no
            candidate is stable (the battery refuses the arm).
        acceleration_filter_hz: The law's acceleration estimator cut-off [Hz]: its default,
            lower where the velocity noise through the law would take more than
            NOISE_LOAD_MAX of a rating (:func:`controller.validation.budget.acceleration_filter`).
        singular_slowdown: The singular approach's duration over its nominal one: set by the
            battery (:func:`controller.validation.battery.singular_pace`), 1 in the design.
    """

    task: TaskSpace
    impedance: TargetImpedance
    compensator: CompensatorGains
    joint_damping: np.ndarray
    posture_stiffness: np.ndarray
    reach: float
    force: np.ndarray
    force_axis: int
    hold_disturbance: np.ndarray
    friction_band: float
    stroke: np.ndarray
    q_singular: np.ndarray
    armature: np.ndarray
    mu_max: float
    gain_rule: str = ""
    stability: Stability | None = None
    task_reason: str = ""
    acceleration_filter_hz: float = FILTER_HZ[0]
    singular_slowdown: float = 1.0


def design_hash(robot: Robot, setup: Setup) -> str:
    """16 hex digits of SHA-256 over everything of the design a battery run reads: the home, the
    locked joints, the task, the gains (impedance, compensator, joint damping, posture, the
    acceleration filter where it is not the law's default), the forces, the stroke, the
    singular pose and the battery's pace towards it (where slowed), the armature, bit for bit.

    The runs are deterministic for a given plant, variant and seed, so an arm whose hash did
    not change between two versions of the rules validates the same: re-run only the others
    (``impedance validate --design-only --json`` lists every arm's hash: 240 arms in 93 s).
    """
    h = hashlib.sha256()
    imp, comp = setup.impedance, setup.compensator
    for x in (robot.q_home, imp.inertia, imp.stiffness, imp.damping, comp.kp, comp.kv, comp.ki,
              comp.kp_pid, comp.kv_pid, comp.integral_limit, setup.joint_damping,
              setup.posture_stiffness, setup.force, setup.hold_disturbance, setup.stroke,
              setup.q_singular, setup.armature, [setup.reach, setup.friction_band]):
        a = np.ascontiguousarray(np.asarray(x if x is not None else [], dtype=np.float64))
        h.update(np.int64(a.size).tobytes() + a.tobytes())
    # At their defaults these two leave the hashes of the versions before them unchanged.
    if setup.acceleration_filter_hz != FILTER_HZ[0]:
        h.update(np.float64(setup.acceleration_filter_hz).tobytes())
    if setup.singular_slowdown != 1.0:
        h.update(b"pace" + np.float64(setup.singular_slowdown).tobytes())
    locked = sorted((k, tuple(float(x) for x in v)) for k, v in robot.locked_values.items())
    h.update(repr((robot.locked, locked, tuple(setup.task.rows), setup.force_axis)).encode())
    return h.hexdigest()[:16]


#: Nominal target impedance (the paper's vertical axis: 2.0 kg, 1.0 Hz, ζ 0.4) and rotational
#: inertia [kg·m²]; halved on arms where the acceleration loop would be unstable (design()).
NOMINAL_INERTIA_KG = 2.0
NOMINAL_INERTIA_ROT = 0.05
IMPEDANCE_HZ = 1.0
IMPEDANCE_ZETA = 0.4
COMPENSATOR_HZ = 2.0
COMPENSATOR_ZETA = 0.7
#: Null space (redundant tasks), on the diagonal M̂_ii of the nominal inertia at home: a weak
#: posture stiffness K_q = M̂_ii (2π POSTURE_HZ)² and the damping D = 2 ζ (2π DAMPING_HZ) M̂_ii.
POSTURE_HZ = 0.2
DAMPING_HZ = 0.5
#: A pose-capable arm on the position task (no stable gains held its pose) keeps its
#: orientation with the posture term alone: K_q at this frequency, D critically damped at it.
FALLBACK_POSTURE_HZ = 1.0
DAMPING_ZETA = 1.0
#: The battery's disturbances exceed the plant's friction band (the endpoint force that breaks
#: every loaded joint free) by this factor: the unsensed hold disturbance is FRICTION_MARGIN
#: bands, the sensed force step at least that.
FRICTION_MARGIN = 2.0
#: ... and move the endpoint by at most this fraction of the reach (the target stiffness is
#: raised where FRICTION_MARGIN bands would move it further): a farther step leaves the region
#: about home where the stiffness is defined (UR5's URDF, 0.37 m of a 0.58 m reach at 1 Hz,
#: ran into its workspace boundary at 0.25 m and read 48 % stiffer).
STEP_REACH_FRACTION = 0.3
#: ... and by at most this fraction **[choice]** of how far the chain can move along the force
#: with its other position axes held (:func:`axis_reach`): the reach from the first joint says
#: nothing about a head whose camera rises 36 mm at most (Talos: the step asked 51 mm, and the
#: PID read 52 % off K_o at the end of the chain's travel).
AXIS_REACH_USE = 0.5
#: Where the chain can move less than TRAVEL_MIN [m] along the force with its other axes held
#: (alex's head, σ_min/σ_max 0.019 at home), the step is its friction floor: the displacement
#: it is sized for is never below DISP_MIN [m] **[choice]**, so that a frictionless chain still
#: gets a push.
TRAVEL_MIN = 1e-3
DISP_MIN = 1e-4


def design(robot: Robot, variant: str = "nominal") -> Setup:
    """Gains and battery parameters derived from the arm's nominal model.

    The gains depend on the nominal model only; the battery's disturbances also on the plant's
    friction (``variant``: :data:`controller.variants.VARIANTS`), see :func:`friction_band`.

    * M_o, K_o, B_o, the compensator, the joint damping: the first candidate of
      :func:`stable_gains` whose linearised closed loop (every mode, the design plant of
      :func:`design_plant_model`) is stable — the paper's 2.0 kg (0.05 kg·m² rotational) at
      1.0 Hz, ζ 0.4, compensator 2.0 Hz, ζ 0.7 where it is.
    * The PID integral bound: per task axis, the force along it that takes the first joint to
      its rating through Jᵀ at home, so the integrator can hold a real payload but never winds
      up past saturation.
    * Null space of a redundant task (nv > task dim): ``K_q = M̂_ii (2π·0.2 Hz)²`` and
      ``D = 2·1.0·(2π·0.5 Hz) M̂_ii`` on the diagonal of the nominal inertia at home, K_q
      scaled up on each joint that would give way more than :data:`NULL_DEFLECTION_RAD` to
      a 10 % gravity error (:func:`posture_stiffening`; docs/VALIDATION.md).
    * The acceleration filter: the law's 40 Hz, lower where the velocity noise through the law
      would take more than NOISE_LOAD_MAX of a rating; the force step within STEP_LOAD_MAX at
      rest and through its transient (:mod:`controller.validation.budget`).
    * The force step's axis: world z where the task has it (else its last position axis);
      where FRICTION_MARGIN friction bands along it would load a joint past STEP_LOAD_MAX of
      its rating, or held and stepped take more than BUCKLING_USE of the buckling load (PR2's
      laser tilt: its torso's 60 N band against a tilt joint that buckles at 0.5 N), the next
      position axis whose bands the joints carry, said in ``task_reason``.
    """
    fit = task_fit(robot)
    pos_axes = fit.task.position_axes
    first = 2 if 2 in pos_axes else pos_axes[-1]
    refused: list[str] = []  # why each axis tried could not carry its friction floor
    for axis in (first, *(a for a in pos_axes if a != first)):
        setup, why = _design_along(robot, fit.task, fit.reason, variant, axis)
        if why is None or not refused:
            chosen = setup
        if why is None:
            break
        refused.append(f"along {'xyz'[axis]}, {why}")
    else:
        return dataclasses.replace(chosen, task_reason=chosen.task_reason + (
            f"; no axis carries the force step's friction floor ({'; '.join(refused)})"))
    if refused:
        chosen = dataclasses.replace(chosen, task_reason=chosen.task_reason + (
            f"; the force step along {'xyz'[axis]}: {'; '.join(refused)}"))
    return chosen


def _design_along(robot: Robot, task: TaskSpace, task_reason: str, variant: str,
                  force_axis_world: int) -> tuple[Setup, str | None]:
    """:func:`design` with the force step along world axis ``force_axis_world``, and why the
    joints cannot carry its friction floor (FRICTION_MARGIN bands, hold and step) within
    STEP_LOAD_MAX of their ratings and BUCKLING_USE of the buckling load (``None`` where
    they can)."""
    model = robot.model
    data = model.createData()
    q = robot.q_home
    M = mass_matrix(model, data, q)
    nv = model.nv
    if robot.urdf_path.resolve().parent == URDF_DIR:  # the project's arms (artra2, artra3)
        armature = np.full(nv, 0.04)  # SPEC §4: rotor 2.5e-5 kg·m² × 40²
    else:
        armature = np.maximum(ARMATURE_FRACTION * np.diag(M), 1e-5)
    pin.framesForwardKinematics(model, data, q)
    p_ee = data.oMf[robot.frame_id].translation.copy()
    first = int(np.flatnonzero(np.array(model.nvs[1:]) > 0)[0]) + 1
    reach = float(np.linalg.norm(p_ee - data.oMi[first].translation))
    reach = max(reach, 0.05)
    pos_axes = task.position_axes
    unit = np.zeros(3)
    unit[force_axis_world] = -1.0
    # How far the chain can go along the force axis, either way (the sign is the plant's).
    travel = min(axis_reach(robot, pos_axes, sign * unit, 2.0 * STEP_REACH_FRACTION * reach)
                 for sign in (1.0, -1.0))
    if travel < TRAVEL_MIN:
        task_reason += (f"; the chain moves less than {1e3 * TRAVEL_MIN:g} mm along the force "
                        "with its other axes held: the force step is its friction floor")
    # expected displacement under the force step [m]
    disp = max(min(0.05, 0.1 * reach, AXIS_REACH_USE * travel), DISP_MIN)
    nominal_plant = plant_robot(robot)
    design_plant = design_plant_model(robot, armature)
    gains, chosen = _gains_for_the_step(
        robot, task, design_plant, nominal_plant, unit, reach,
        max(min(STEP_REACH_FRACTION * reach, AXIS_REACH_USE * travel), DISP_MIN))
    if chosen is not task:
        task_reason += ("; no stable gains hold the pose with the paper's target inertia: "
                        "position xyz (orientation left to the null-space terms)")
        task = chosen
    filter_hz, filter_note, stability = acceleration_filter(robot, task, gains, design_plant,
                                                            CONTROL_DT, STABLE_RADIUS)
    rows = task.rows
    imp, comp, d_q, k_q = gains.impedance, gains.compensator, gains.joint_damping, gains.posture
    Lam = task_inertia(model, q, robot.frame_id, rows)
    mu = float(np.max(np.linalg.eigvals(np.linalg.solve(Lam, np.diag(imp.inertia))).real))

    pos_axes = task.position_axes
    force_row = pos_axes.index(force_axis_world)
    plant = nominal_plant if variant == "nominal" else plant_robot(robot, variant)
    band = battery_band(robot, plant, unit, task.rows, imp.stiffness, k_q)
    # The force step pushes the way the hold disturbance does: after the hold, friction already
    # acts against that direction, so the step moves the arm by |F| / K. Against it, friction
    # first has to turn round (two bands of hysteresis): Talos's head moved 1.6 mm where its
    # static stiffness predicts 20 mm under a step that undid the 4 N hold disturbance. Without
    # friction there is no hold disturbance, and the step keeps pushing down.
    if band > 0.0:
        unit = hold_direction(robot, plant, unit)
    hold_disturbance = unit * FRICTION_MARGIN * band
    # The push's load, at rest and through its transient in every mode, within STEP_LOAD_MAX:
    # simple_humanoid's waist held 60 % of its rating at rest under a 72 N step and saturated
    # at 0.3 s (the linearised loop: a 130 % peak in the PID mode, the joint damping resisting
    # the task's motion).
    response = step_response(robot, task, gains, unit, design_plant, filter_hz, CONTROL_DT)
    # The friction floor, held and stepped, within BUCKLING_USE of the buckling load too, or
    # the step goes along another axis (design): alex's left arm buckles at 40 N along z, and
    # its hold and step of 11 N each drifted its null space 0.13 rad.
    loaded = step_load_cap(robot, plant, unit, hold_disturbance, response)
    buckling = buckling_load(robot, task, imp.stiffness + np.minimum(comp.kp, comp.kp_pid), k_q,
                             unit)
    push = min(float(imp.stiffness[force_row]) * disp, loaded)
    floor = FRICTION_MARGIN * band
    force = unit * max(push, floor)
    why = None
    if floor > min(loaded, BUCKLING_USE * buckling - floor):
        why = (f"{FRICTION_MARGIN:g} friction bands ({floor:.3g} N) "
               + (f"would load a joint past {STEP_LOAD_MAX:.0%} of its rating" if floor > loaded
                  else f"held and stepped would buckle the arm (at {buckling:.3g} N)"))
    stroke = np.zeros(3)
    a = min(0.04, 0.1 * reach)
    for ax in pos_axes[:2]:
        stroke[ax] = a / math.sqrt(min(2, len(pos_axes)))
    return Setup(
        task=task, impedance=imp, compensator=comp, joint_damping=d_q, posture_stiffness=k_q,
        reach=reach, force=force, force_axis=force_row, hold_disturbance=hold_disturbance,
        friction_band=band, stroke=stroke,
        q_singular=singular_configuration(robot, task), armature=armature, mu_max=mu,
        gain_rule=gains.rule + filter_note, stability=stability, task_reason=task_reason,
        acceleration_filter_hz=filter_hz,
    ), why


def _gains_for_the_step(robot: Robot, task: TaskSpace, plant_model: pin.Model,
                        nominal_plant: Robot, unit: np.ndarray, reach: float,
                        span: float) -> tuple[Gains, TaskSpace]:
    """:func:`search_gains` with the force step's friction floor: FRICTION_MARGIN bands move
    the endpoint at most ``span`` (STEP_REACH_FRACTION of the reach, AXIS_REACH_USE of the
    travel). The band is :func:`friction_band` first; where :func:`battery_band` with the gains
    found is smaller (two bands would overload a joint), the search runs again from it."""
    band = friction_band(nominal_plant, robot.q_home, unit, task.rows)
    gains, chosen = search_gains(robot, task, plant_model, reach, FRICTION_MARGIN * band / span)
    sliding = battery_band(robot, nominal_plant, unit, chosen.rows, gains.impedance.stiffness,
                           gains.posture)
    if sliding < band:  # the stiffness was raised for a band the battery will not push
        gains, chosen = search_gains(robot, task, plant_model, reach,
                                     FRICTION_MARGIN * sliding / span)
    return gains, chosen


def battery_band(robot: Robot, plant: Robot, unit: np.ndarray, rows: tuple[int, ...],
                 stiffness: np.ndarray, posture_stiffness: np.ndarray) -> float:
    """The friction band the battery's disturbances are sized from [N]: :func:`friction_band`;
    where FRICTION_MARGIN of those bands, held and stepped (:func:`step_load_cap`), would load
    a joint past STEP_LOAD_MAX of its rating, the smaller :func:`sliding_band` of the
    conventional law with these gains (PR2's right arm: 18.4 N, the wrist loaded to 137 %,
    against 0.76 N under which friction holds back half of the displacement)."""
    band = friction_band(plant, robot.q_home, unit, rows)
    if band <= 0.0:
        return band
    pushed = hold_direction(robot, plant, unit)
    if step_load_cap(robot, plant, pushed, pushed * FRICTION_MARGIN * band) >= FRICTION_MARGIN * band:
        return band
    try:
        return min(band, sliding_band(plant, robot.q_home, pushed, rows, stiffness,
                                      posture_stiffness))
    except ArithmeticError:  # the QP did not solve: the band as friction_band sizes it
        return band


def search_gains(robot: Robot, task: TaskSpace, plant_model: pin.Model, reach: float,
                 k_friction: float = 0.0) -> tuple[Gains, TaskSpace]:
    """The gains :func:`design` takes, and the task they are for.

    The paper's values (halved) on the task that fits; then, for a pose, on the position task
    (orientation left to joint damping and posture); then inertias from the arm's own task
    inertia, pose before position; a pose with the posture raised per joint, then with one
    factor (:func:`posture_stiffening`: per joint, Talos's and Romeo's grippers found no stable
    pose gains and lost their orientation). The first stable one wins (:func:`pick`,
    docs/VALIDATION.md). Every candidate's position stiffness is at least ``k_friction``; where
    no candidate is stable with it, the search runs again without it (stability first: the
    force step then moves further than STEP_REACH_FRACTION).
    """
    position = TaskSpace.position("xyz")
    tries = [(task, ("paper",))]
    if task.orientation:
        tries += [(position, ("paper",)), (task, ("task",)), (position, ("task",))]
    else:
        tries += [(task, ("task",))]
    results: list[tuple[Gains, tuple[Gains, TaskSpace]]] = []
    for k_floor in (k_friction, 0.0) if k_friction > 0.0 else (0.0,):
        for t, families in tries:
            hz = FALLBACK_POSTURE_HZ if (task.orientation and not t.orientation) else POSTURE_HZ
            floor = np.where(np.arange(t.dim) < t.n_position, k_floor, 0.0)
            for per_joint in (True, False) if t.orientation else (True,):
                g = stable_gains(robot, t, plant_model, integral_limits(robot, t, reach),
                                 families, hz, stiffness_floor=floor, per_joint=per_joint)
                results.append((g, (g, t)))
                if g.stability.radius < STABLE_RADIUS:
                    break
            if g.stability.radius < STABLE_RADIUS:
                break
        if any(g.stability.stable for g, _ in results):
            break
    return pick(results)


def integral_limits(robot: Robot, task: TaskSpace, reach: float) -> np.ndarray:
    """The PID integral bound per task axis [N, N·m]: the force (moment) along the axis that
    takes the first joint to its rating through Jᵀ at home, ``min_i τ_max,i / |J_ri|``.

    A wrist rated 3 N·m at 0.1 m from the tool does not bound the integral as if it were at the
    reach (TIAGo: 2.3 N that way, below the hold's own disturbance). An axis no joint moves
    falls back to the weakest rating at the reach.
    """
    model = robot.model
    lever = np.abs(_jacobian(model, model.createData(), robot.q_home, robot.frame_id)[task.rows])
    rated = np.asarray(robot.torque_limit, dtype=float)
    per_joint = np.where(lever > 1e-9, rated / np.maximum(lever, 1e-12), np.inf)
    lim = per_joint.min(axis=1)
    fallback = np.where(np.arange(task.dim) < task.n_position, rated.min() / reach, rated.min())
    return np.where(np.isfinite(lim), lim, fallback)


@dataclasses.dataclass(frozen=True)
class Gains:
    """One candidate of :func:`stable_gains` and its closed loop on the design plant."""

    impedance: TargetImpedance
    compensator: CompensatorGains
    joint_damping: np.ndarray
    posture: np.ndarray
    rule: str
    stability: Stability


#: A candidate is taken when every mode's spectral radius is below this (a decay time under
#: 2 s, half the battery's hold: slower modes read as drift; the xArm7's pose at 2.7 s failed
#: the hold where its position task at 0.4 s passes). Where none is, the first whose modes all
#: decay; where none does, the least unstable one, and the battery refuses the arm.
STABLE_RADIUS = 1.0 - 5e-4
#: Halvings of the paper's target inertia tried before the task-inertia candidates.
PAPER_HALVINGS = 6
#: Task-inertia candidates: M_o,i = c / (J M̂⁻¹ Jᵀ)_ii, natural frequency f (compensator 2 f).
TASK_INERTIA_FRACTIONS = (1.0, 0.5, 0.25)
TASK_INERTIA_HZ = (1.0, 2.0)


def design_plant_model(robot: Robot, armature: np.ndarray) -> pin.Model:
    """The plant the gains are checked on: the battery's nominal plant without its friction.

    Link masses × :data:`PLANT_MASS_SCALE` and the armature; the 20 Hz lag is the analysis's.
    Friction is left out: it damps, and a loop that is only stable with it is not stable.
    """
    model = scale_link_masses(robot, PLANT_MASS_SCALE).model
    model.armature = np.asarray(armature, dtype=float).copy()
    return model


def gravity_stiffness_floor(robot: Robot, task: TaskSpace, M: np.ndarray) -> np.ndarray:
    """Per task axis, ``GRAVITY_STIFFNESS_MARGIN × (J̄ᵀ |Ĝ| J̄)_ii`` [N/m, N·m/rad].

    Ĝ = ∂ĝ/∂q at home (symmetric: the Hessian of the potential), |Ĝ| its absolute value
    (eigenvalues' magnitudes), J̄ = M⁻¹ Jᵀ Λ the dynamically consistent map from task to joint
    motion: the gravity stiffness an axis would feel if gravity were wrong by 100 %. Analysis
    only (Λ is inverted here, never in the law).
    """
    model = robot.model
    data = model.createData()
    G_abs = gravity_stiffness_magnitude(robot)
    J = _jacobian(model, data, robot.q_home, robot.frame_id)[task.rows]
    MinvJt = np.linalg.solve(M, J.T)
    J_bar = MinvJt @ np.linalg.inv(J @ MinvJt)
    return GRAVITY_STIFFNESS_MARGIN * np.diag(J_bar.T @ G_abs @ J_bar)


def _impedance(m_o: np.ndarray, hz: float, floor: np.ndarray) -> TargetImpedance:
    """M_o at ``hz`` and ζ :data:`IMPEDANCE_ZETA`, the stiffness raised to ``floor`` where it
    is below (that axis then rings faster, with the same ζ)."""
    k = np.maximum(m_o * (2.0 * math.pi * hz) ** 2, floor)
    return TargetImpedance(inertia=m_o, damping=2.0 * IMPEDANCE_ZETA * np.sqrt(k * m_o),
                           stiffness=k)


def _candidates(robot: Robot, task: TaskSpace, M: np.ndarray,  # noqa: ANN202 (generator)
                families: tuple[str, ...] = ("paper", "task")):
    """(rule, M_o, natural frequency [Hz], damp every joint, raise the stiffness to the gravity
    floor) in the order :func:`stable_gains` tries them: each inertia first as it is, then with
    the floor (a stiffer axis the loop may not need)."""
    n_pos = task.n_position
    paper = np.array([NOMINAL_INERTIA_KG] * n_pos + [NOMINAL_INERTIA_ROT] * (task.dim - n_pos))
    floored = ", stiffness raised to the gravity floor"
    for k in range(PAPER_HALVINGS + 1 if "paper" in families else 0):
        rule = "the paper's target inertia" + (f" / {2 ** k}" if k else "")
        yield rule, paper / 2 ** k, IMPEDANCE_HZ, False, False
        yield rule + floored, paper / 2 ** k, IMPEDANCE_HZ, False, True
    J = _jacobian(robot.model, robot.model.createData(), robot.q_home, robot.frame_id)[task.rows]
    axis_mass = 1.0 / np.diag(J @ np.linalg.solve(M, J.T))  # each axis with the others free
    for hz in TASK_INERTIA_HZ if "task" in families else ():
        for c in TASK_INERTIA_FRACTIONS:
            rule = f"{c:g} × the task's own inertia 1/(J M⁻¹ Jᵀ)_ii, {hz:g} Hz, joint damping"
            yield rule, c * axis_mass, hz, True, False
            yield rule + floored, c * axis_mass, hz, True, True


def stable_gains(robot: Robot, task: TaskSpace, plant: pin.Model, integral_limit: np.ndarray,
                 families: tuple[str, ...] = ("paper", "task"), posture_hz: float = POSTURE_HZ,
                 stiffness_floor: np.ndarray | None = None, per_joint: bool = True) -> Gains:
    """The first candidate gains whose linearised closed loop is stable in every mode.

    Candidates, in order (:func:`_candidates`): the paper's target inertia (2.0 kg, 0.05 kg·m²)
    halved up to :data:`PAPER_HALVINGS` times, at 1.0 Hz, ζ 0.4 — the rule until issue 11,
    which judged the acceleration loop alone; then, where a 6-D task's inertia is too
    anisotropic for any scale of it (UR3, Kinova, xArm7: Λ's eigenvalues span 3–4 decades, and
    the wrist's rotational inertia is 1e-3 kg·m² against the paper's 0.05), a target inertia
    from the arm's own task inertia per axis and joint damping on every joint (the delayed
    acceleration feedback cancels inertia a little late, a negative damping that joint damping
    pays for). Each candidate is judged by :func:`controller.analysis.stability_of` on
    ``plant`` with the 20 Hz lag, in the three modes; the least stable mode's figure is kept.
    Without a stable candidate, the least unstable one is returned with ``stability.stable``
    False. ``stiffness_floor`` (per task axis) raises every candidate's stiffness where it is
    below (:func:`design`: the force step's friction floor), said in the rule. ``per_joint``:
    :func:`posture_stiffening`'s rule.
    """
    M = mass_matrix(robot.model, robot.model.createData(), robot.q_home)
    nv = robot.nv
    redundant = nv > task.dim
    tried: list[Gains] = []
    floor = gravity_stiffness_floor(robot, task, M)
    base = np.zeros(task.dim) if stiffness_floor is None else np.asarray(stiffness_floor, float)
    k_q = posture_springs(robot, M, posture_hz) if redundant else np.zeros(nv)
    # Stiffer where the null space would give way to the gravity-model error: K_q,i × s_i on
    # the joints that sag, the damping at each one's raised frequency (√s_i: same damping ratio).
    stiffen = posture_stiffening(robot, task, k_q, per_joint) if redundant else np.ones(nv)
    # On the diagonal the springs at POSTURE_HZ; what the position fallback's FALLBACK_POSTURE_HZ
    # and the factors add above them acts in the null space only (posture_in_null_space): on
    # the diagonal, PR2's arms and TIAGo dual's right palms found no stable pose gains, and
    # simple_humanoid_classical's right ankle read 6.3 % off K_o.
    if redundant:
        k_diag = k_q if posture_hz <= POSTURE_HZ else posture_springs(robot, M, POSTURE_HZ)
        k_q = posture_in_null_space(robot, task, k_diag, stiffen * k_q)
    raised = int(np.sum(stiffen > 1.0))
    error = f"{PLANT_MASS_SCALE - 1.0:.0%} gravity error"
    if not raised:
        posture_note = ""
    elif np.all(stiffen == stiffen[0]):
        posture_note = (f", posture × {stiffen[0]:.3g} (the null space within "
                        f"{NULL_DEFLECTION_RAD} rad of a {error})")
    else:
        posture_note = (f", posture × up to {stiffen.max():.3g} on {raised} of {nv} joints "
                        f"(each joint's null-space sag within {NULL_DEFLECTION_RAD} rad of a "
                        f"{error})")
    for rule, m_o, hz, damp_all, floored in _candidates(robot, task, M, families):
        imp = _impedance(m_o, hz, np.maximum(base, floor) if floored else base)
        if np.any(base > m_o * (2.0 * math.pi * hz) ** 2):
            rule += f", stiffness at least {base.max():.4g} (the force step's friction floor)"
        comp = CompensatorGains.design(imp, frequency_hz=(COMPENSATOR_HZ / IMPEDANCE_HZ)
                                       * imp.natural_frequency_hz,
                                       damping_ratio=COMPENSATOR_ZETA,
                                       integral_limit=integral_limit)
        rule += posture_note
        damping_hz = np.maximum(DAMPING_HZ, posture_hz * np.sqrt(stiffen))
        d_q = 2.0 * DAMPING_ZETA * (2.0 * math.pi * damping_hz) * np.diag(M)
        if not (redundant or damp_all):
            d_q = np.zeros(nv)
        worst = max((stability_of(robot, task, imp, comp, mode, joint_damping=d_q,
                                  posture_stiffness=k_q, plant_model=plant, dt=CONTROL_DT)
                     for mode in ("conventional", "pd", "pid")), key=lambda st: st.radius)
        tried.append(Gains(imp, comp, d_q, k_q, rule, worst))
        if worst.radius < STABLE_RADIUS:
            break
    return pick([(g, g) for g in tried])


def pick(results: list[tuple[Gains, Any]]) -> tuple[Gains, Any] | Gains:
    """The first result below :data:`STABLE_RADIUS`, else the first that decays (ρ < 1), else
    the least unstable: ``results`` are (gains, payload) in order of preference; the payload of
    the one picked is returned (the gains themselves where the payload is the gains)."""
    for test in (lambda g: g.stability.radius < STABLE_RADIUS, lambda g: g.stability.stable):
        for g, payload in results:
            if test(g):
                return payload
    return min(results, key=lambda r: r[0].stability.radius)[1]


#: The singular approach moves one joint where that brings σ_min/σ_max of the task Jacobian
#: below this **[choice]** (the registered arms: 0.0006–0.08, Kinova 0.15); otherwise also the line
#: to the neutral configuration (Kinova and Talos stretched upright or hanging: 0.0 and 0.06).
SINGULAR_COND = 0.1


def singular_configuration(robot: Robot, task: TaskSpace, span: float = 2.0) -> np.ndarray:
    """The most singular configuration reachable on a straight joint-space line from home.

    The lines: each joint alone over its limits (at most ±``span`` rad from home), both ways;
    where none gets below :data:`SINGULAR_COND`, also the line to the neutral configuration
    (where many arms hang stretched: singular and unloaded). Each is scanned outwards from home
    (41 points per side) and the configuration of smallest ``σ_min(J_task) / σ_max(J_task)``
    is returned. A line ends where gravity exceeds :data:`controller.home.GRAVITY_FRACTION` of
    a rating (or the home's own load, if larger), as
    the home's search does: the approach (which follows the same line) tests the law at a
    singularity, not an arm that cannot hold itself there (Talos's arm stretched sideways
    needed its shoulder's whole 22 N·m and saturated on 53 % of the run).
    """
    model = robot.model
    data = model.createData()
    q0 = robot.q_home
    limit = np.asarray(robot.torque_limit, dtype=float)

    def load(q: np.ndarray) -> float:
        return float(np.max(np.abs(pin.computeGeneralizedGravity(model, data, q)) / limit))

    def cond(q: np.ndarray) -> float:
        sv = np.linalg.svd(_jacobian(model, data, q, robot.frame_id)[task.rows], compute_uv=False)
        return float(sv[-1] / sv[0])

    lines = []  # (direction, steps along it outwards from home, one side per list)
    for j in range(1, model.njoints):
        if model.nvs[j] != 1:
            continue
        iv, iq = model.idx_vs[j], model.idx_qs[j]
        lo, hi = -span, span
        if model.nqs[j] == 1:
            lo = max(lo, float(model.lowerPositionLimit[iq]) - float(q0[iq]) + 0.02)
            hi = min(hi, float(model.upperPositionLimit[iq]) - float(q0[iq]) - 0.02)
        unit = np.zeros(model.nv)
        unit[iv] = 1.0
        grid = np.linspace(lo, hi, 41)
        lines += [(unit, grid[grid > 0.0]), (unit, grid[grid < 0.0][::-1])]
    to_neutral = (pin.difference(model, q0, pin.neutral(model)), np.linspace(0.0, 1.0, 41)[1:])

    allowed = max(GRAVITY_FRACTION, load(q0))  # a home already beyond it: no worse than home

    def scan(lines: list[tuple[np.ndarray, np.ndarray]], best: tuple[float, np.ndarray]):
        for direction, steps in lines:
            for s in steps:
                q = pin.integrate(model, q0, s * direction)
                if load(q) > allowed:
                    break
                c = cond(q)
                if c < best[0] - 1e-9:
                    best = (c, q)
        return best

    best = scan(lines, (cond(q0), q0.copy()))
    if best[0] > SINGULAR_COND:  # the neutral line only where one joint does not get there
        best = scan([to_neutral], best)
    return best[1]


def controller_for(robot: Robot, setup: Setup, mode: str) -> ImpedanceController:
    """The controller the battery runs on ``robot`` in ``mode``, from :func:`design`'s gains."""
    return ImpedanceController(
        robot, setup.task, setup.impedance, setup.compensator, mode=mode,
        joint_damping=setup.joint_damping, posture_stiffness=setup.posture_stiffness,
        acceleration_filter_hz=setup.acceleration_filter_hz,
    )


_controller = controller_for
