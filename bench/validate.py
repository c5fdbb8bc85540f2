"""``impedance validate``: the controller against arms built differently from its model.

For each arm, the controller runs on the arm's nominal model while the simulated plant
(:class:`rt.sim.SimulatedArm`) is a different arm: link masses +10 % (``mass_scale``), unmodelled
reflected rotor inertia (armature), joint friction, the 20 Hz actuator torque lag, torque
non-linearity and noisy, quantised sensors — plus, with ``--plant-variant``, one of the
perturbations of :mod:`controller.variants` (masses ±20 %, a 5 kg payload, a longer forearm, more
friction). The fixed battery, each run in the three modes (conventional, PD, PID):

1. **hold** a pose for ``HOLD_S`` under the model error plus an unsensed constant endpoint
   force d of two friction bands (:func:`friction_band`): the steady-state error ``‖X − X_d‖``
   (mean over the last 0.5 s);
2. **force step**: a constant *sensed* force ``F`` (world −z, or the task's last position axis) at
   the endpoint, at least two friction bands; the realised stiffness ``|F| / |Δx|`` along the
   force (quasi-static: after ``FORCE_S``) is compared with ``K_o`` on that axis;
3. **track** a slow trajectory (a raised-cosine stroke of a few cm at 0.25 Hz, then a rest at
   its end point): RMS ``‖X − X_d‖`` over the stroke;
4. **approach a singular pose**: the target follows the forward kinematics of a joint path from
   home to the most singular configuration one joint can reach (elbow stretched, wrist axes
   aligned...), found by a scan of ``σ_min(J)``: the command stays finite and bounded (Jᵀ only).

Timing **[choice]**: control at 1 kHz, plant physics at ``PHYSICS_DT`` = 5e-4 s (coarser than the
simulator's default 1e-4 s, to keep a full ``--all`` sweep to minutes; the 20 Hz torque lag's
8 ms time constant still spans 16 physics steps, two per control cycle; see docs/VALIDATION.md).

Gains per arm are derived from the arm (no per-arm tuning table), see :func:`design`. "Stable"
means bounded, finite and not diverging (:func:`_stable`), not "settled". A check that cannot move
the arm (friction holding the joints) is reported as a failure of the battery (:func:`summarise`).

The sweep runs on a local process pool (progress on stderr) or, with ``--scheduler
tcp://HOST:PORT``, on a Dask distributed cluster (``pip install 'impedance-pid[dask]'``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from bench.args import UsageError, input_file, int_range, output_file, scheduler_address
from bench.pool import PoolInterrupted, run_pool
from controller import (
    CompensatorGains,
    ImpedanceController,
    Robot,
    TargetImpedance,
    TaskSpace,
    load_robot,
    load_urdf,
    robot_names,
)
from controller.analysis import (
    _jacobian,
    mass_matrix,
    stable_target_inertia,
    task_inertia,
)
from controller.robots import URDF_DIR
from controller.variants import VARIANTS, apply_variant, scale_link_masses
from rt.sim import PlantConfig, SimulatedArm

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
MODES = ("conventional", "pd", "pid")

#: Control period [s] (1 kHz) and plant integration step [s] (see the module docstring).
CONTROL_DT = 1e-3
PHYSICS_DT = 5e-4
#: Durations of the battery [s]. The hold and the force step are long enough for the PID
#: integral to work through the plant's friction (stick-slip: the integral's rate falls with the
#: error) and for the slowest arm to become quasi-static: the xArm7, whose URDF viscous friction
#: (10 N·m·s/rad at the shoulder, 2 at the wrist) is many times its 0.5 kg / 0.0125 kg·m² target
#: damping, rings at ~0.2 Hz through its wrist friction: PID stiffness error 11.6 / 6.0 / 9.8 /
#: 6.3 / 1.4 / 0.7 % at 4 / 6 / 7 / 8 / 10 / 12 s after the step (docs/VALIDATION.md). TRACK_S is one period of the 0.25 Hz stroke, followed by
#: TRACK_REST_S holding its end point (the part the stability check looks at).
HOLD_S = 4.0
FORCE_S = 10.0
TRACK_S = 4.0
TRACK_REST_S = 1.5
SINGULAR_S = 3.0
#: Link masses and inertias of every plant relative to the model (PlantConfig.mass_scale).
PLANT_MASS_SCALE = 1.1
#: Steady-state windows [s].
WINDOW_S = 0.5

#: Pass thresholds.
STIFFNESS_TOL_PCT = 5.0  # PID realised stiffness within 5 % of K_o
SSE_RATIO = 0.1  # PID steady-state error below 10 % of conventional's ...
SSE_FLOOR_M = 2e-4  # ... or below 0.2 mm (when conventional's is itself tiny)
SATURATION_MAX = 0.01  # PID runs saturate the torque on < 1 % of cycles
NULL_DRIFT_MAX_RAD = 0.1  # redundant arms: joint drift while holding (PID)
#: Stability ("bounded, finite, not diverging", docs/VALIDATION.md): joint speeds below
#: SPEED_MAX_RAD_S; no sustained growth of the error envelope or of the joint-speed envelope
#: over the last three WINDOW_S windows of a phase (growth that does not slow down and whose
#: last step exceeds the floor).
SPEED_MAX_RAD_S = 20.0
GROWTH_FLOOR_M = 1e-3
GROWTH_FLOOR_RAD_S = 0.05
#: Battery validity: a check that cannot move the arm is a failure of the battery. Conventional
#: must move the endpoint by at least MOVE_FRACTION of the impedance's prediction (|d| / K_o
#: while holding, |F| / K_o in every mode under the force step).
MOVE_FRACTION = 0.25

#: Arms of ``--all`` (every registered arm except the 9-DOF Panda variant with its fingers, whose
#: finger joints are prismatic grippers rather than arm joints) and the arms the variants apply to.
ALL_ARMS = tuple(n for n in robot_names() if n != "panda_fingers")
VARIANT_ARMS = ("artra3", "artra2")


# ----------------------------------------------------------------------------------------------
# what to run
# ----------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ArmJob:
    """One arm of the sweep (picklable: the worker loads the URDFs itself).

    Attributes:
        robot: Short name (``load_robot``), or ``None`` with ``urdf``.
        urdf: URDF path (with ``frame``).
        frame: Control frame of ``urdf``.
        variant: Plant variant (:data:`controller.variants.VARIANTS`).
        seed: Seed of the plant's noise and torque non-linearity.
    """

    robot: str | None = None
    urdf: str | None = None
    frame: str | None = None
    variant: str = "nominal"
    seed: int = 0

    @property
    def label(self) -> str:
        base = self.robot or Path(self.urdf or "?").stem
        return base if self.variant == "nominal" else f"{base}+{self.variant}"

    def load(self) -> Robot:
        """The controller's nominal model of this arm."""
        if self.robot is not None:
            return load_robot(self.robot)
        if self.urdf is None or self.frame is None:
            raise ValueError("an ArmJob needs robot, or urdf and frame")
        robot = load_urdf(self.urdf, frame=self.frame)
        q_home = _non_singular_home(robot)
        return dataclasses.replace(robot, q_home=q_home)


def all_jobs(seed: int = 0) -> list[ArmJob]:
    """``--all``: every arm, plus every variant of the paper's arm (3-DOF and 2-DOF)."""
    jobs = [ArmJob(robot=name, seed=seed) for name in ALL_ARMS]
    jobs += [ArmJob(robot=arm, variant=v, seed=seed) for arm in VARIANT_ARMS for v in VARIANTS
             if v != "nominal"]
    return jobs


# ----------------------------------------------------------------------------------------------
# design from the arm
# ----------------------------------------------------------------------------------------------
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
        force: Sensed force of the force step, world axes [N]: sized for 5 cm at K_o (at most
            10 % of the reach), and at least FRICTION_MARGIN friction bands.
        force_axis: Task row of the force step.
        hold_disturbance: Unsensed constant endpoint force during the hold and the force step,
            world axes [N]: FRICTION_MARGIN friction bands along the force step's axis, signed
            to add to the plant's gravity-model error (:func:`hold_direction`), so that the hold
            check moves the arm whatever its friction (SPEC §2: e_ss = d / K_o conventional,
            d / (K_o + K_p) PD, 0 PID).
        friction_band: The plant's friction band at the endpoint along the force direction [N]
            (:func:`friction_band`).
        stroke: Trajectory stroke, world axes [m].
        q_singular: The singular configuration approached.
        armature: The plant's reflected rotor inertia [kg·m²], (nv,).
        mu_max: Largest eigenvalue μ of Λ̂⁻¹ M_o at home (SPEC §2), for the report.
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
DAMPING_ZETA = 1.0
#: The plant's reflected rotor inertia on arms without a documented value: this fraction of the
#: nominal joint-space inertia diagonal at home (the paper's arm: 0.04 kg·m², SPEC §4).
ARMATURE_FRACTION = 0.2
#: Plant friction where the URDF gives none [choice]: Coulomb FRICTION_GRAVITY_FRACTION of the
#: arm's gravity-torque scale g_s = max_i |g_i(q_home)| (at least 1e-3 × the largest rated torque),
#: shared out in proportion to each joint's rated torque, and the same figure per rad/s viscous.
#: 5 % is the paper's arm as simulated here: 4.08 N·m × 0.25 = 1.02 N·m sliding friction under
#: joint torque feedback against a 20.2 N·m shoulder gravity torque. A fraction of the *rated*
#: torque is not used: the URDF ratings of the SO arms (10–35 N·m for 0.5–0.6 kg) and of the UR3
#: (330 N·m) are far above what gravity loads them with, so friction would lock them.
FRICTION_GRAVITY_FRACTION = 0.05
#: URDF Coulomb friction is the open-loop figure; under joint torque feedback it is this fraction
#: (as bench/paper.py: sliding friction with the paper's torque loop).
URDF_FRICTION_SCALE = 0.25
#: The battery's disturbances exceed the plant's friction band (the endpoint force that breaks
#: every loaded joint free) by this factor: the unsensed hold disturbance is FRICTION_MARGIN
#: bands, the sensed force step at least that.
FRICTION_MARGIN = 2.0


def task_for(robot: Robot) -> TaskSpace:
    """6-D pose for ≥ 6 joints; otherwise position on the world axes the arm moves most."""
    if robot.nv >= 6:
        return TaskSpace.pose()
    J = _jacobian(robot.model, robot.model.createData(), robot.q_home, robot.frame_id)[:3]
    rank = int(np.linalg.matrix_rank(J, tol=1e-6))
    k = min(3, rank)
    order = np.argsort(-np.linalg.norm(J, axis=1))[:k]
    return TaskSpace(tuple(sorted(int(i) for i in order)))


def design(robot: Robot, variant: str = "nominal") -> Setup:
    """Gains and battery parameters derived from the arm's nominal model.

    The gains depend on the nominal model only; the battery's disturbances also on the plant's
    friction (``variant``: :data:`controller.variants.VARIANTS`), see :func:`friction_band`.

    * M_o: the paper's 2.0 kg (0.05 kg·m² rotational), halved until the acceleration loop of
      :func:`acceleration_loop_matrix` (nominal plant, the controller's 40 Hz filter, a 20 Hz
      lag) has no eigenvalue outside the unit circle at home; K_o, B_o from 1.0 Hz, ζ 0.4; the
      compensator from 2.0 Hz, ζ 0.7 (the paper's).
    * The PID integral bound: the task force that takes the weakest joint to its limit at the
      reach, so the integrator can hold a real payload but never winds up past saturation.
    * Null space of a redundant task (nv > task dim): ``K_q = M̂_ii (2π·0.2 Hz)²`` and
      ``D = 2·1.0·(2π·0.5 Hz) M̂_ii`` on the diagonal of the nominal inertia at home
      (docs/VALIDATION.md).
    """
    model = robot.model
    data = model.createData()
    q = robot.q_home
    task = task_for(robot)
    rows = task.rows
    n = task.dim
    Lam = task_inertia(model, q, robot.frame_id, rows)
    m_o = np.array([NOMINAL_INERTIA_KG] * task.n_position + [NOMINAL_INERTIA_ROT] * (n - task.n_position))
    # Halve M_o until the discrete acceleration loop (filter + lag, nominal plant) has no
    # eigenvalue outside the unit circle; marginal ones (|λ| = 1, the null space) are left to
    # the joint damping and posture term.
    m_o = stable_target_inertia(robot, task, m_o, q, dt=CONTROL_DT)
    mu = float(np.max(np.linalg.eigvals(np.linalg.solve(Lam, np.diag(m_o))).real))
    imp = TargetImpedance.from_frequency(m_o, IMPEDANCE_HZ, IMPEDANCE_ZETA)

    pin.framesForwardKinematics(model, data, q)
    p_ee = data.oMf[robot.frame_id].translation.copy()
    first = int(np.flatnonzero(np.array(model.nvs[1:]) > 0)[0]) + 1
    reach = float(np.linalg.norm(p_ee - data.oMi[first].translation))
    reach = max(reach, 0.05)
    f_lim = float(np.min(robot.torque_limit)) / reach
    lim = np.full(n, f_lim)
    lim[task.n_position:] = float(np.min(robot.torque_limit))
    comp = CompensatorGains.design(imp, frequency_hz=COMPENSATOR_HZ,
                                   damping_ratio=COMPENSATOR_ZETA, integral_limit=lim)

    M = mass_matrix(model, data, q)
    nv = model.nv
    if nv > n:
        k_q = np.diag(M) * (2.0 * math.pi * POSTURE_HZ) ** 2
        d_q = 2.0 * DAMPING_ZETA * (2.0 * math.pi * DAMPING_HZ) * np.diag(M)
    else:
        k_q = np.zeros(nv)
        d_q = np.zeros(nv)

    pos_axes = task.position_axes
    force_axis_world = 2 if 2 in pos_axes else pos_axes[-1]
    force_row = pos_axes.index(force_axis_world)
    unit = np.zeros(3)
    unit[force_axis_world] = -1.0
    plant = plant_robot(robot, variant)
    band = friction_band(plant, robot.q_home, unit)
    disp = min(0.05, 0.1 * reach)  # expected displacement under the force step [m]
    force = unit * max(float(imp.stiffness[force_row]) * disp, FRICTION_MARGIN * band)
    hold_disturbance = hold_direction(robot, plant, unit) * FRICTION_MARGIN * band
    stroke = np.zeros(3)
    a = min(0.04, 0.1 * reach)
    for ax in pos_axes[:2]:
        stroke[ax] = a / math.sqrt(min(2, len(pos_axes)))
    if robot.urdf_path.resolve().parent == URDF_DIR:  # the project's arms (artra2, artra3)
        armature = np.full(nv, 0.04)  # SPEC §4: rotor 2.5e-5 kg·m² × 40²
    else:
        armature = np.maximum(ARMATURE_FRACTION * np.diag(M), 1e-5)
    return Setup(
        task=task, impedance=imp, compensator=comp, joint_damping=d_q, posture_stiffness=k_q,
        reach=reach, force=force, force_axis=force_row, hold_disturbance=hold_disturbance,
        friction_band=band, stroke=stroke,
        q_singular=singular_configuration(robot, task), armature=armature, mu_max=mu,
    )


def singular_configuration(robot: Robot, task: TaskSpace, span: float = 2.0) -> np.ndarray:
    """The most singular configuration reachable by moving one joint from home.

    Scans each joint over its limits (at most ±``span`` rad from home) and returns the
    configuration of smallest ``σ_min(J_task) / σ_max(J_task)``.
    """
    model = robot.model
    data = model.createData()
    rows = task.rows
    q0 = robot.q_home
    best, best_q = np.inf, q0.copy()
    for j in range(1, model.njoints):
        if model.nvs[j] != 1:
            continue
        iv, iq = model.idx_vs[j], model.idx_qs[j]
        lo, hi = -span, span
        if model.nqs[j] == 1:
            lo = max(lo, float(model.lowerPositionLimit[iq]) - float(q0[iq]) + 0.02)
            hi = min(hi, float(model.upperPositionLimit[iq]) - float(q0[iq]) - 0.02)
        for dq in np.linspace(lo, hi, 41):
            step = np.zeros(model.nv)
            step[iv] = dq
            q = pin.integrate(model, q0, step)
            s = np.linalg.svd(_jacobian(model, data, q, robot.frame_id)[rows], compute_uv=False)
            c = s[-1] / s[0]
            if c < best - 1e-9 or (abs(c - best) <= 1e-9 and abs(dq) < 1e-12):
                best, best_q = c, q
    return best_q


def _non_singular_home(robot: Robot) -> np.ndarray:
    """For a user URDF: a configuration away from the neutral one's typical singularities."""
    model = robot.model
    q = pin.neutral(model)
    step = np.full(model.nv, 0.4)
    step[::2] *= -1.0
    q = pin.integrate(model, q, step)
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    if model.nq == model.nv:
        finite = np.isfinite(lo) & np.isfinite(hi)
        q[finite] = np.clip(q[finite], lo[finite] + 0.05, hi[finite] - 0.05)
    return q


def plant_friction(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """The plant's joint friction for the nominal arm: (Coulomb [N·m], viscous [N·m·s/rad]).

    From the URDF where it gives Coulomb friction (× :data:`URDF_FRICTION_SCALE`, viscous as
    given); otherwise :data:`FRICTION_GRAVITY_FRACTION` of the arm's gravity-torque scale, in
    proportion to each joint's rated torque (Coulomb, and the same per rad/s viscous, at least
    the URDF's damping).
    """
    model = robot.model
    coulomb = np.array(model.friction, dtype=float)
    viscous = np.array(model.damping, dtype=float)
    if coulomb.any():
        return URDF_FRICTION_SCALE * coulomb, viscous
    rated = np.asarray(robot.torque_limit, dtype=float)
    g = pin.computeGeneralizedGravity(model, model.createData(), robot.q_home)
    g_scale = max(float(np.max(np.abs(g))), 1e-3 * float(np.max(rated)))
    share = FRICTION_GRAVITY_FRACTION * g_scale * rated / float(np.max(rated))
    return share, np.maximum(viscous, share)


def plant_robot(robot: Robot, variant: str = "nominal") -> Robot:
    """The plant's arm before the simulator's own errors: the friction of :func:`plant_friction`,
    then the variant (so that ``high_friction`` doubles the default friction too)."""
    coulomb, viscous = plant_friction(robot)
    model = robot.copy_model()
    model.friction = coulomb
    model.damping = viscous
    return apply_variant(dataclasses.replace(robot, model=model), variant)


def friction_band(plant: Robot, q: np.ndarray, unit: np.ndarray) -> float:
    """The endpoint force along ``unit`` that breaks every loaded joint of ``plant`` free at q [N].

    Joint i carries ``|uᵀ J_i|`` N·m per N (J: world-aligned position Jacobian); the loaded
    joints are those carrying at least 20 % of the most loaded one's share. The band is the
    largest ``coulomb_i / |uᵀ J_i|`` over them (Coulomb = static friction in the simulator).
    """
    model = plant.model
    J = _jacobian(model, model.createData(), q, plant.frame_id)[:3]
    lever = np.abs(unit @ J)
    coulomb = np.array(model.friction, dtype=float)
    loaded = lever >= 0.2 * float(np.max(lever))
    if not loaded.any() or float(np.max(lever)) <= 0.0:
        return 0.0
    return float(np.max(coulomb[loaded] / lever[loaded]))


def hold_direction(robot: Robot, plant: Robot, unit: np.ndarray) -> np.ndarray:
    """``±unit``: the sign along which an endpoint force adds to the gravity-model error at home.

    The controller compensates its model's gravity ĝ; the plant (``plant`` with its masses
    × :data:`PLANT_MASS_SCALE`) needs g, so the arm feels the joint torque ĝ − g. A force f at
    the endpoint adds Jᵀ f; the hold disturbance takes the sign for which the two add (a lighter
    plant, ``mass_minus20``, is pushed up by its over-compensated gravity: the disturbance then
    pushes up too, instead of cancelling it). ``unit`` (downwards) when they are orthogonal.
    """
    q = robot.q_home
    model = robot.model
    g_hat = pin.computeGeneralizedGravity(model, model.createData(), q)
    heavy = scale_link_masses(plant, PLANT_MASS_SCALE).model
    g = pin.computeGeneralizedGravity(heavy, heavy.createData(), q)
    J = _jacobian(model, model.createData(), q, robot.frame_id)[:3]
    along = float((g_hat - g) @ (J.T @ unit))
    return -unit if along < 0.0 else unit.copy()


def plant_for(robot: Robot, setup: Setup, variant: str, seed: int) -> SimulatedArm:
    """The simulated arm: friction, the variant, masses +10 %, armature, lag, noise."""
    plant = plant_robot(robot, variant)
    # Force sensor noise/resolution relative to the force step (a small arm carries a small
    # sensor): 0.05 N / 0.02 N at a 1.6 N step (the paper's arm), proportionally less below.
    scale = min(1.0, float(np.linalg.norm(setup.force)) / 1.6)
    cfg = PlantConfig(
        physics_dt=PHYSICS_DT, armature=setup.armature, mass_scale=PLANT_MASS_SCALE,
        friction_scale=1.0, force_noise=0.05 * scale, force_resolution=0.02 * scale,
    )
    return SimulatedArm(plant, cfg, seed=seed)


# ----------------------------------------------------------------------------------------------
# the battery
# ----------------------------------------------------------------------------------------------
@dataclasses.dataclass
class Trace:
    """Per-cycle records of one closed-loop run (measured X, true X, commands)."""

    x: np.ndarray  # controller's measured X (position axes, world) [m]
    x_true: np.ndarray  # plant's true endpoint [m]
    x_d: np.ndarray  # target [m]
    x_m: np.ndarray  # virtual reference X_m, the ideal impedance response to the sensed force [m]
    rot_err: np.ndarray  # ‖log(R_d Rᵀ)‖ [rad] (pose tasks)
    tau_ratio: np.ndarray  # max_i |τ_i| / limit_i
    saturated: np.ndarray
    v_max: np.ndarray  # max |v_true| [rad/s]
    q: np.ndarray
    finite: bool


def _controller(robot: Robot, setup: Setup, mode: str) -> ImpedanceController:
    return ImpedanceController(
        robot, setup.task, setup.impedance, setup.compensator, mode=mode,
        joint_damping=setup.joint_damping, posture_stiffness=setup.posture_stiffness,
    )


def closed_loop(
    ctrl: ImpedanceController,
    arm: SimulatedArm,
    seconds: float,
    hook: Callable[[int, ImpedanceController, SimulatedArm], None] | None = None,
) -> Trace:
    """Run ``ctrl`` against ``arm`` at :data:`CONTROL_DT` from its current state."""
    s = arm.read()
    ctrl.reset(s.q, s.v)
    n = int(round(seconds / CONTROL_DT))
    npos = ctrl.task.n_position
    x = np.empty((n, npos))
    xt = np.empty((n, 3))
    xd = np.empty((n, npos))
    xm = np.empty((n, npos))
    rot = np.zeros(n)
    ratio = np.empty(n)
    sat = np.zeros(n, dtype=bool)
    vmax = np.empty(n)
    qs = np.empty((n, arm.model.nq))
    limit = ctrl.torque_limit
    finite = True
    for k in range(n):
        if hook is not None:
            hook(k, ctrl, arm)
        s = arm.read()
        tau = ctrl.update(s.q, s.v, s.wrench, CONTROL_DT if k else 0.0)
        finite &= bool(np.all(np.isfinite(tau)))
        ratio[k] = float(np.max(np.abs(tau) / limit))
        sat[k] = ctrl.saturated
        arm.step(tau, CONTROL_DT)
        x[k] = ctrl.x
        xd[k] = ctrl.x_d
        xm[k] = ctrl.x_m
        xt[k] = arm.endpoint_position()
        if ctrl.task.orientation:
            rot[k] = float(np.linalg.norm(ctrl.target_error[3:]))
        vmax[k] = float(np.max(np.abs(arm.v)))
        qs[k] = arm.q
        if not (np.all(np.isfinite(arm.q)) and vmax[k] < 1e3):
            finite = False
            break
    if not finite:
        k += 1
        x, xt, xd, xm, rot, ratio, sat, vmax, qs = (
            a[:k] for a in (x, xt, xd, xm, rot, ratio, sat, vmax, qs))
    return Trace(x, xt, xd, xm, rot, ratio, sat, vmax, qs, finite)


def _growing(envelope: np.ndarray, window: int, floor: float) -> bool:
    """Sustained growth of a non-negative signal over its last three ``window``-cycle windows.

    With E1, E2, E3 the maxima over those windows: E1 < E2 < E3, the last rise no smaller than
    the one before (growth that does not slow down: exponential divergence, or a drift at
    constant speed), and the last rise above ``floor``. A converging response (a slow sag
    towards d / K_o, a decaying oscillation) rises less and less and is not growing; a bounded
    limit cycle does not rise at all.
    """
    n = len(envelope)
    if window < 1 or n < 3 * window:
        return False
    e1, e2, e3 = (float(np.max(envelope[n - (3 - i) * window: n - (2 - i) * window]))
                  for i in range(3))
    return e3 - e2 > floor and e2 - e1 > 0.0 and e3 - e2 >= (e2 - e1) * (1.0 - 1e-9)


def _stable(tr: Trace, start: int = 0, stop: int | None = None,
            growth_start: int | None = None) -> tuple[bool, str]:
    """"Stable" = bounded, finite and not diverging over the cycles ``start:stop`` of a run.

    ``growth_start``: judge growth over ``growth_start:stop`` only (where the reference no longer
    moves: a tracking error that follows the stroke's phase is not a divergence); speeds are
    bounded over ``start:stop`` anyway.

    Finite positions and torques (``tr.finite``); joint speeds below :data:`SPEED_MAX_RAD_S`;
    neither the error envelope ``‖X − X_m‖`` (against the ideal impedance response: under the
    force step the endpoint is meant to move to X_m) nor the joint-speed envelope growing
    (:func:`_growing` over the last three windows of WINDOW_S, or of a third of a shorter
    phase). Whether the arm has *settled* is not asked: a large slow sag of the conventional
    law under an unsensed payload is the d / K_o behaviour the compensator exists to remove
    (docs/VALIDATION.md).

    Returns:
        ``(stable, reason)``; the reason is empty when stable.
    """
    if not tr.finite:
        return False, "non-finite state or torque"
    stop = len(tr.x) if stop is None else stop
    v = tr.v_max[start:stop]
    if len(v) == 0:
        return False, "no cycles"
    if float(np.max(v)) >= SPEED_MAX_RAD_S:
        return False, f"joint speed {float(np.max(v)):.1f} rad/s >= {SPEED_MAX_RAD_S:g}"
    if growth_start is not None:
        start = growth_start
        v = tr.v_max[start:stop]
    window = min(int(round(WINDOW_S / CONTROL_DT)), len(v) // 3)
    err = np.linalg.norm(tr.x[start:stop] - tr.x_m[start:stop], axis=1)
    if _growing(err, window, GROWTH_FLOOR_M):
        return False, "error envelope growing"
    if _growing(v, window, GROWTH_FLOOR_RAD_S):
        return False, "joint-speed envelope growing"
    return True, ""


def hold_and_force_step(robot: Robot, setup: Setup, job: ArmJob, mode: str) -> dict[str, Any]:
    """Battery items 1 and 2 in one run: hold for HOLD_S, then the sensed force for FORCE_S."""
    arm = plant_for(robot, setup, job.variant, job.seed)
    arm.reset(robot.q_home)
    arm.disturbance_force = setup.hold_disturbance.copy()  # unsensed, the whole run
    ctrl = _controller(robot, setup, mode)
    k_step = int(round(HOLD_S / CONTROL_DT))
    force = setup.force.copy()

    def hook(k: int, c: ImpedanceController, a: SimulatedArm) -> None:
        if k == k_step:
            a.environment = lambda p, v: force

    tr = closed_loop(ctrl, arm, HOLD_S + FORCE_S, hook)
    w = int(round(WINDOW_S / CONTROL_DT))
    out: dict[str, Any] = {"finite": tr.finite}
    if not tr.finite or len(tr.x) < k_step + w:
        out.update(stable=False, unstable_reason="non-finite state or torque", sse_m=math.inf,
                   stiffness_error_pct=math.inf, displacement_m=0.0,
                   peak_tau_ratio=float(np.max(tr.tau_ratio, initial=0.0)), saturation=1.0,
                   null_drift_rad=math.inf, rot_sse_rad=math.inf)
        return out
    hold = slice(k_step - w, k_step)
    end = slice(len(tr.x) - w, len(tr.x))
    sse = float(np.linalg.norm(np.mean(tr.x[hold] - tr.x_d[hold], axis=0)))
    fa = setup.force_axis
    f = float(np.linalg.norm(force))
    dx = float(np.mean(tr.x[end, fa]) - np.mean(tr.x[hold, fa]))
    dx_true_vec = np.mean(tr.x_true[end], axis=0) - np.mean(tr.x_true[hold], axis=0)
    unit = force / f
    dx_true = float(dx_true_vec @ unit)
    k_o = float(setup.impedance.stiffness[fa])
    k_meas = f / abs(dx) if dx != 0.0 else math.inf
    k_true = f / abs(dx_true) if dx_true != 0.0 else math.inf
    drift = float(np.max(np.abs(tr.q[:k_step] - tr.q[0])))
    ok_hold, why_hold = _stable(tr, 0, k_step)
    ok_force, why_force = _stable(tr, k_step)
    out.update(
        stable=ok_hold and ok_force,
        unstable_reason="; ".join(f"{phase}: {why}" for phase, why in
                                  (("hold", why_hold), ("force step", why_force)) if why),
        sse_m=sse,
        displacement_m=abs(dx),
        rot_sse_rad=float(np.mean(tr.rot_err[hold])),
        stiffness_target=k_o,
        stiffness_realised=k_meas,
        stiffness_error_pct=100.0 * abs(k_meas / k_o - 1.0),
        stiffness_realised_true=k_true,
        stiffness_error_true_pct=100.0 * abs(k_true / k_o - 1.0),
        peak_tau_ratio=float(np.max(tr.tau_ratio)),
        saturation=float(np.mean(tr.saturated)),
        null_drift_rad=drift,
    )
    return out


def track(robot: Robot, setup: Setup, job: ArmJob, mode: str) -> dict[str, Any]:
    """Battery item 3: X_d = X_0 + stroke (1 − cos ω t)/2, ω = 2π·0.25 Hz, for TRACK_S."""
    arm = plant_for(robot, setup, job.variant, job.seed)
    arm.reset(robot.q_home)
    ctrl = _controller(robot, setup, mode)
    w = 2.0 * math.pi * 0.25
    axes = list(setup.task.position_axes)
    stroke = setup.stroke[axes]
    n = setup.task.dim
    x0 = np.zeros(len(axes))
    R0 = np.eye(3)
    xd = np.zeros(n)
    xdd = np.zeros(n)

    k_rest = int(round(TRACK_S / CONTROL_DT))

    def hook(k: int, c: ImpedanceController, a: SimulatedArm) -> None:
        if k == 0 or k > k_rest:
            return
        if k == 1:
            x0[:] = c.x_d
            R0[:] = c.R_d
        t = k * CONTROL_DT
        if k == k_rest:  # the rest: hold the stroke's end point
            xd.fill(0.0)
            xdd.fill(0.0)
        else:
            xd[: len(axes)] = stroke * 0.5 * w * math.sin(w * t)
            xdd[: len(axes)] = stroke * 0.5 * w * w * math.cos(w * t)
        c.set_target(x0 + stroke * 0.5 * (1.0 - math.cos(w * t)), xd, xdd,
                     R0 if c.task.orientation else None)

    tr = closed_loop(ctrl, arm, TRACK_S + TRACK_REST_S, hook)
    if not tr.finite:
        return {"finite": False, "stable": False, "unstable_reason": "non-finite state or torque",
                "rms_m": math.inf, "peak_tau_ratio": float(np.max(tr.tau_ratio, initial=0.0)),
                "saturation": 1.0}
    e = np.linalg.norm(tr.x[1:k_rest] - tr.x_d[1:k_rest], axis=1)
    # Speeds bounded over the whole run; growth judged over the rest, where the reference no
    # longer moves (a tracking error that follows the stroke's phase is not a divergence).
    ok, why = _stable(tr, 1, growth_start=k_rest)
    return {
        "finite": True,
        "stable": ok,
        "unstable_reason": why,
        "rms_m": float(np.sqrt(np.mean(e**2))),
        "peak_tau_ratio": float(np.max(tr.tau_ratio)),
        "saturation": float(np.mean(tr.saturated)),
    }


def approach_singular(robot: Robot, setup: Setup, job: ArmJob, mode: str) -> dict[str, Any]:
    """Battery item 4: the target follows FK(q(s)), q(s) from home to ``q_singular``.

    ``s`` is a smoothstep over the first 2/3 of SINGULAR_S, then the target holds the singular
    pose. Twist targets come from the nominal J·q̇ (exact), accelerations are left at 0.
    """
    model = robot.model
    data = model.createData()
    arm = plant_for(robot, setup, job.variant, job.seed)
    arm.reset(robot.q_home)
    ctrl = _controller(robot, setup, mode)
    t_move = SINGULAR_S * 2.0 / 3.0
    delta = pin.difference(model, robot.q_home, setup.q_singular)
    axes = list(setup.task.position_axes)
    rows = setup.task.rows
    sv_end = np.linalg.svd(_jacobian(model, data, setup.q_singular, robot.frame_id)[rows],
                           compute_uv=False)

    def hook(k: int, c: ImpedanceController, a: SimulatedArm) -> None:
        if k == 0:
            return
        t = min(k * CONTROL_DT, t_move) / t_move
        s = t * t * (3.0 - 2.0 * t)
        ds = (6.0 * t * (1.0 - t)) / t_move if k * CONTROL_DT < t_move else 0.0
        q = pin.integrate(model, robot.q_home, s * delta)
        J = _jacobian(model, data, q, robot.frame_id)  # also updates data.oMf
        oMf = data.oMf[robot.frame_id]
        twist = (J @ (ds * delta))[rows]
        c.set_target(oMf.translation[axes], twist, None,
                     oMf.rotation.copy() if c.task.orientation else None)

    tr = closed_loop(ctrl, arm, SINGULAR_S, hook)
    k_hold = int(round(t_move / CONTROL_DT))
    out: dict[str, Any] = {
        "finite": tr.finite,
        "sigma_min_end": float(sv_end[-1]),
        "cond_end": float(sv_end[-1] / sv_end[0]),
        "peak_tau_ratio": float(np.max(tr.tau_ratio, initial=0.0)),
    }
    if not tr.finite:
        out.update(stable=False, unstable_reason="non-finite state or torque",
                   final_error_m=math.inf, saturation=1.0)
        return out
    ok, why = _stable(tr, 1, growth_start=k_hold)  # growth: while the target holds the pose
    out.update(
        stable=ok,
        unstable_reason=why,
        final_error_m=float(np.linalg.norm(tr.x[-1] - tr.x_d[-1])),
        saturation=float(np.mean(tr.saturated)),
    )
    return out


def validate_arm(job: ArmJob) -> dict[str, Any]:
    """The full battery on one arm, in the three modes; the checks and the verdict."""
    t0 = time.perf_counter()
    robot = job.load()
    setup = design(robot, job.variant)
    runs: dict[str, dict[str, Any]] = {}
    for mode in MODES:
        runs[mode] = {
            "hold_force": hold_and_force_step(robot, setup, job, mode),
            "track": track(robot, setup, job, mode),
            "singular": approach_singular(robot, setup, job, mode),
        }
    return summarise(job, robot, setup, runs, time.perf_counter() - t0)


def summarise(job: ArmJob, robot: Robot, setup: Setup, runs: dict[str, dict[str, Any]],
              wall_s: float) -> dict[str, Any]:
    """Checks (each failure names the arm and the check) and the JSON record of one arm."""
    label = job.label
    failures: list[str] = []
    stable = True
    for mode, r in runs.items():
        for test, m in r.items():
            if not m["stable"]:
                stable = False
                why = m.get("unstable_reason")
                failures.append(f"{label}: {test} ({mode}) not stable" + (f": {why}" if why else ""))
    pid, conv = runs["pid"], runs["conventional"]
    # Battery validity: a check that cannot move the arm measures nothing (friction holds the
    # joints); that is a failure of the battery, never a 0.000 mm pass.
    k_o = float(setup.impedance.stiffness[setup.force_axis])
    d = float(np.linalg.norm(setup.hold_disturbance))
    sse_conv = conv["hold_force"]["sse_m"]
    if not sse_conv >= MOVE_FRACTION * d / k_o:
        failures.append(
            f"{label}: battery: hold (conventional) moved the endpoint {1e3 * sse_conv:.3f} mm "
            f"under the unsensed {d:.3g} N (|d|/K_o = {1e3 * d / k_o:.2f} mm): friction holds the "
            "joints, the hold check measures nothing")
    f = float(np.linalg.norm(setup.force))
    for mode in MODES:
        moved = runs[mode]["hold_force"].get("displacement_m", 0.0)
        if not moved >= MOVE_FRACTION * f / k_o:
            failures.append(
                f"{label}: battery: force step ({mode}) moved the endpoint {1e3 * moved:.3f} mm "
                f"under {f:.3g} N (|F|/K_o = {1e3 * f / k_o:.2f} mm): friction holds the joints, "
                "the stiffness check measures nothing")
    stiff = pid["hold_force"]["stiffness_error_pct"]
    if not stiff <= STIFFNESS_TOL_PCT:
        failures.append(f"{label}: stiffness (pid) realised {stiff:.2f} % off K_o "
                        f"(limit {STIFFNESS_TOL_PCT} %)")
    sse = {m: runs[m]["hold_force"]["sse_m"] for m in MODES}
    if not (sse["pid"] <= SSE_RATIO * sse["conventional"] or sse["pid"] <= SSE_FLOOR_M):
        failures.append(f"{label}: steady-state error (pid) {1e3 * sse['pid']:.3f} mm not far "
                        f"below conventional's {1e3 * sse['conventional']:.3f} mm")
    sat = max(pid[t]["saturation"] for t in pid)
    if sat > SATURATION_MAX:
        failures.append(f"{label}: torque (pid) saturated on {100 * sat:.1f} % of cycles")
    if not pid["track"]["rms_m"] <= max(conv["track"]["rms_m"], SSE_FLOOR_M) * 1.05:
        failures.append(f"{label}: tracking (pid) rms {1e3 * pid['track']['rms_m']:.2f} mm worse "
                        f"than conventional's {1e3 * conv['track']['rms_m']:.2f} mm")
    redundant = robot.nv > setup.task.dim
    drift = pid["hold_force"]["null_drift_rad"]
    if redundant and not drift <= NULL_DRIFT_MAX_RAD:
        failures.append(f"{label}: null space (pid) drifted {drift:.3f} rad while holding "
                        f"(limit {NULL_DRIFT_MAX_RAD})")
    peak = max(m["peak_tau_ratio"] for r in runs.values() for m in r.values())
    return {
        "name": label,
        "nv": robot.nv,
        "task_dim": setup.task.dim,
        "task": str(setup.task),
        "stable": stable,
        "stiffness_error_pct": stiff,
        "stiffness_error_true_pct": pid["hold_force"].get("stiffness_error_true_pct"),
        "sse_m": sse,
        "tracking_rms_m": {m: runs[m]["track"]["rms_m"] for m in MODES},
        "peak_tau_ratio": peak,
        "passed": not failures,
        "failures": failures,
        "design": {
            "inertia": setup.impedance.inertia.tolist(),
            "stiffness": setup.impedance.stiffness.tolist(),
            "damping": setup.impedance.damping.tolist(),
            "mu_max": setup.mu_max,
            "joint_damping": setup.joint_damping.tolist(),
            "posture_stiffness": setup.posture_stiffness.tolist(),
            "force_n": setup.force.tolist(),
            "hold_disturbance_n": setup.hold_disturbance.tolist(),
            "friction_band_n": setup.friction_band,
            "armature": setup.armature.tolist(),
            "singular_cond": runs["pid"]["singular"]["cond_end"],
        },
        "runs": runs,
        "wall_s": wall_s,
    }


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _failed_record(job: ArmJob, exc: BaseException) -> dict[str, Any]:
    return {"name": job.label, "nv": None, "task_dim": None, "stable": False,
            "stiffness_error_pct": None, "sse_m": {m: None for m in MODES},
            "peak_tau_ratio": None, "passed": False,
            "failures": [f"{job.label}: battery raised {type(exc).__name__}: {exc}"]}


def _safe_validate(job: ArmJob) -> dict[str, Any]:
    try:
        return validate_arm(job)
    except Exception as exc:  # a failure names the arm; the sweep goes on
        return _failed_record(job, exc)


# ----------------------------------------------------------------------------------------------
# executors
# ----------------------------------------------------------------------------------------------
def _progress(done: int, total: int, label: str, start: float, stream: Any) -> None:
    width = 24
    fill = int(round(width * done / total))
    stream.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {done}/{total} "
                 f"{time.perf_counter() - start:6.1f} s  {label:<28}")
    if done == total:
        stream.write("\n")
    stream.flush()


def run_local(jobs: Sequence[ArmJob], workers: int | None = None, progress: bool = True
              ) -> list[dict[str, Any]]:
    """Every job on a local process pool (``workers=1``: in this process).

    Raises:
        bench.pool.PoolInterrupted: Ctrl-C: the workers are terminated; it carries the records
            that were complete.
    """
    start = time.perf_counter()

    def report(i: int, record: dict[str, Any], n_done: int) -> None:
        if progress:
            _progress(n_done, len(jobs), jobs[i].label, start, sys.stderr)

    return run_pool(_safe_validate, jobs, workers, on_done=report)


def run_dask(jobs: Sequence[ArmJob], scheduler: Any, progress: bool = True) -> list[dict[str, Any]]:
    """Every job on a Dask distributed cluster.

    Args:
        jobs: The sweep.
        scheduler: ``tcp://HOST:PORT`` of a running scheduler, or a ``distributed.Client`` /
            ``LocalCluster`` object.
        progress: Progress on stderr.

    Raises:
        ImportError: Dask distributed is not installed (``pip install 'impedance-pid[dask]'``).
    """
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError as exc:
        raise ImportError(
            "--scheduler needs Dask distributed: pip install 'impedance-pid[dask]'"
        ) from exc
    own = not isinstance(scheduler, Client)
    client = Client(scheduler) if own else scheduler
    start = time.perf_counter()
    futures: list[Any] = []
    results: dict[int, dict[str, Any]] = {}
    try:
        futures = client.map(_safe_validate, list(jobs), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in dask_completed(futures):
            i = index[fut.key]
            results[i] = fut.result()
            if progress:
                _progress(len(results), len(jobs), jobs[i].label, start, sys.stderr)
        return [results[i] for i in range(len(jobs))]
    except KeyboardInterrupt:
        # Keep what finished, cancel the rest on the cluster (tasks already running in a
        # worker's thread finish there: Dask cannot interrupt them).
        for i, fut in enumerate(futures):
            if i not in results and fut.status == "finished":
                results[i] = fut.result()
        if futures:
            client.cancel(futures)
        raise PoolInterrupted(results, len(jobs)) from None
    finally:
        if own:
            client.close(timeout=5)


# ----------------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------------
def _mm(value: float | None) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{1e3 * value:.3f}"


def _num(value: float | None, digits: int) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def format_table(results: Iterable[dict[str, Any]]) -> str:
    """Arm, DOF, stable, stiffness error, steady-state error per mode, peak τ/limit, pass."""
    head = (f"{'arm':<28}{'DOF':>4}{'task':>6}{'stable':>8}{'K err %':>9}"
            f"{'sse conv mm':>13}{'sse PD mm':>11}{'sse PID mm':>12}{'τ/limit':>9}{'pass':>6}")
    lines = [head, "-" * len(head)]
    for r in results:
        sse = r["sse_m"]
        k = r["stiffness_error_pct"]
        lines.append(
            f"{r['name']:<28}{r['nv'] if r['nv'] is not None else '?':>4}"
            f"{r.get('task', '?'):>6}{str(r['stable']):>8}"
            f"{_num(k, 2):>9}"
            f"{_mm(sse['conventional']):>13}{_mm(sse['pd']):>11}{_mm(sse['pid']):>12}"
            f"{_num(r['peak_tau_ratio'], 2):>9}"
            f"{'yes' if r['passed'] else 'NO':>6}"
        )
    return "\n".join(lines)


def to_json(results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The ``--json`` document: ``{"arms": [...], "passed": bool, "settings": {...}}``."""
    return {
        "arms": [_jsonable(r) for r in results],
        "passed": all(r["passed"] for r in results),
        "settings": {"control_dt_s": CONTROL_DT, "physics_dt_s": PHYSICS_DT,
                     "stiffness_tol_pct": STIFFNESS_TOL_PCT, "sse_ratio": SSE_RATIO},
    }


def jobs_from_args(args: argparse.Namespace) -> list[ArmJob]:
    """The sweep asked for on the command line.

    Raises:
        bench.args.UsageError: ``--urdf`` without ``--frame``, or ``--frame`` without ``--urdf``.
    """
    variants = args.plant_variant or ["nominal"]
    if args.frame and not args.urdf:
        raise UsageError("--frame is the control frame of --urdf PATH, which is missing")
    if args.all:
        return all_jobs(seed=args.seed)
    if args.urdf:
        if not args.frame:
            raise UsageError("--urdf needs --frame FRAME")
        return [ArmJob(urdf=str(args.urdf), frame=args.frame, variant=v, seed=args.seed)
                for v in variants]
    names = args.robot or ["artra2"]
    return [ArmJob(robot=n, variant=v, seed=args.seed) for n in names for v in variants]


def main(args: argparse.Namespace) -> int:
    jobs = jobs_from_args(args)
    for job in {j.urdf: j for j in jobs if j.urdf}.values():
        job.load()  # a bad URDF or frame is the user's: refused here (exit 2), not per worker
    try:
        if args.scheduler:
            results = run_dask(jobs, args.scheduler, progress=not args.quiet)
        else:
            results = run_local(jobs, workers=args.jobs, progress=not args.quiet)
    except PoolInterrupted as stop:
        results = [stop.done[i] for i in sorted(stop.done)]
        if not args.quiet:
            sys.stderr.write("\n")
        print(f"Interrupted: {len(results)} of {len(jobs)} arms finished, {stop.cancelled} "
              "cancelled" + (" (no JSON written)" if args.json else ""))
        if results:
            print(format_table(results))
            for f in (f for r in results for f in r["failures"]):
                print(f"FAIL {f}")
        return 130
    print(f"Validation battery (hold, force step, slow trajectory, singular approach) x "
          f"(conventional, PD, PID); plant != model; control {1e3 * CONTROL_DT:g} ms, "
          f"physics {1e3 * PHYSICS_DT:g} ms")
    print(format_table(results))
    failures = [f for r in results for f in r["failures"]]
    for f in failures:
        print(f"FAIL {f}")
    n_pass = sum(r["passed"] for r in results)
    print(f"{n_pass}/{len(results)} arms passed")
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(to_json(results), indent=2))
        print(f"wrote {path}")
    return 0 if not failures else 1


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``impedance validate``."""
    p = subparsers.add_parser(
        "validate", help="validate the law against arms built differently from its model",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--robot", action="append", metavar="NAME", choices=robot_names(),
                   help=f"arm by short name (repeatable): {', '.join(robot_names())}")
    p.add_argument("--urdf", metavar="PATH", type=input_file(), help="any arm's URDF (with --frame)")
    p.add_argument("--frame", metavar="FRAME", help="control frame of --urdf")
    p.add_argument("--plant-variant", action="append", metavar="NAME", choices=list(VARIANTS),
                   help=f"plant variant (repeatable): {', '.join(VARIANTS)}")
    p.add_argument("--all", action="store_true",
                   help="every arm plus every variant of the paper's arm (artra3, artra2)")
    p.add_argument("--json", metavar="PATH", type=output_file(), help="write the results as JSON")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", type=scheduler_address(),
                   help="run on a Dask distributed cluster instead of the local process pool")
    p.add_argument("--jobs", type=int_range(1, 256), default=None,
                   help="local worker processes (default: cores)")
    p.add_argument("--seed", type=int_range(0, 2**32 - 1), default=0)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=main)
