"""The battery's plant: the arm built differently from the controller's model.

:func:`plant_for` is the simulated arm the battery runs on: the friction of
:func:`plant_friction` (the URDF's, or a fraction of the arm's gravity load where it gives
none), the variant of :mod:`controller.variants`, masses +10 %, the armature, the 20 Hz torque
lag and noisy sensors, on the project's plant (:class:`rt.sim.SimulatedArm`) or MuJoCo's.
:func:`friction_band` and :func:`hold_direction` size and sign the battery's disturbances from
that plant.

Timing **[choice]**: control at 1 kHz, plant physics at ``PHYSICS_DT`` = 5e-4 s (coarser than the
simulator's default 1e-4 s, to keep a full ``--all`` sweep to minutes; the 20 Hz torque lag's
8 ms time constant still spans 16 physics steps, two per control cycle; see docs/VALIDATION.md).
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
import proxsuite

from controller import Robot
from controller.analysis import _jacobian, conventional_joint_stiffness
from controller.checks import chain_reach
from controller.errors import ConfigError
from controller.variants import apply_variant, scale_link_masses
from rt.sim import PlantConfig, SimulatedArm

if TYPE_CHECKING:
    from controller.validation.design import Setup

#: Control period [s] (1 kHz) and plant integration step [s] (see the module docstring).
CONTROL_DT = 1e-3
PHYSICS_DT = 5e-4
#: Link masses and inertias of every plant relative to the model (PlantConfig.mass_scale).
PLANT_MASS_SCALE = 1.1
#: The plants :func:`plant_for` builds.
PLANTS = ("pinocchio", "mujoco")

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

#: :func:`friction_band` of a redundant chain: the joints freed first must give the task at
#: least this fraction of the whole chain's σ_min **[choice]** (less, and the few free joints
#: would move far to follow the force: not the stiffness of the arm).
BAND_MOBILITY = 0.5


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


def static_load(robot: Robot, plant: Robot) -> tuple[np.ndarray, np.ndarray]:
    """What an endpoint force costs the plant's joints at home: ``(g, Jᵀ)``, the plant's
    gravity torque (link masses × PLANT_MASS_SCALE) [N·m] and the transposed position Jacobian
    [N·m/N], so that a force F at the endpoint needs ``g − Jᵀ F``. The force step's cap
    (:func:`controller.validation.design.step_load_cap`) and the battery's torque check
    (:func:`controller.validation.battery.torque_feasibility`) both read it."""
    model = scale_link_masses(plant, PLANT_MASS_SCALE).model
    q = robot.q_home
    g = pin.computeGeneralizedGravity(model, model.createData(), q)
    return g, _jacobian(robot.model, robot.model.createData(), q, robot.frame_id)[:3].T


def friction_band(plant: Robot, q: np.ndarray, unit: np.ndarray,
                  rows: tuple[int, ...] | None = None) -> float:
    """The endpoint force along ``unit`` that frees enough joints of ``plant`` at q [N].

    Joint i carries ``|uᵀ J_i|`` N·m per N (J: world-aligned position Jacobian) and breaks free
    at ``b_i = coulomb_i / |uᵀ J_i|`` (Coulomb = static friction in the simulator); the loaded
    joints are those carrying at least 20 % of the most loaded one's share. Without ``rows``
    the band frees every loaded joint: the largest b_i. With the task's ``rows`` (of the 6-D
    Jacobian, the angular ones × the chain's reach), a redundant chain needs only the loaded
    joints of smallest b_i (any joint the force loads, prismatic or revolute: the 20 % share
    compares N with N·m) whose columns give the task at least :data:`BAND_MOBILITY` of the
    whole chain's σ_min there: the endpoint then has the task's mobility with the others stuck,
    and the realised stiffness is K_o (``J_freeᵀ (F − K_o Δx) = 0`` with ``J_free`` of full
    row rank). A lift or torso joint that carries the whole upper body (PR2's: 60 N of
    friction) no longer sets the force for the arm above it. Never more than without
    ``rows``: a non-redundant chain gets the largest b_i of its loaded joints, as before.
    """
    model = plant.model
    J6 = _jacobian(model, model.createData(), q, plant.frame_id)
    lever = np.abs(unit @ J6[:3])
    coulomb = np.array(model.friction, dtype=float)
    top = float(np.max(lever)) if lever.size else 0.0
    if top <= 0.0:
        return 0.0
    loaded = np.flatnonzero(lever >= 0.2 * top)
    breakaway = coulomb[loaded] / lever[loaded]
    every = float(np.max(breakaway))
    if rows is None:
        return every
    _, reach = chain_reach(model, plant.frame_id)
    scale = np.ones(6)
    scale[3:] = reach if math.isfinite(reach) and reach > 0 else 1.0
    Jt = (scale[:, None] * J6)[list(rows)]
    dim = len(rows)
    whole = np.linalg.svd(Jt, compute_uv=False)
    if whole.size < dim or whole[dim - 1] <= 0.0:
        return every
    carrying = np.flatnonzero(lever > 1e-9 * top)
    b = coulomb[carrying] / lever[carrying]
    order = np.argsort(b, kind="stable")
    for n in range(dim, len(order) + 1):
        free = carrying[order[:n]]
        sv = np.linalg.svd(Jt[:, free], compute_uv=False)
        if sv.size >= dim and sv[dim - 1] >= BAND_MOBILITY * whole[dim - 1]:
            return min(float(b[order[n - 1]]), every)
    return every


#: :func:`sliding_band`: the endpoint force at which friction holds back at most this fraction
#: **[choice]** of the conventional law's static displacement along it.
SLIDING_HELD_BACK = 0.5


def sliding_band(plant: Robot, q: np.ndarray, unit: np.ndarray, rows: tuple[int, ...],
                 stiffness: np.ndarray, posture_stiffness: np.ndarray) -> float:
    """The endpoint force along ``unit`` [N] under which the plant's friction holds back at most
    SLIDING_HELD_BACK of the conventional law's static displacement.

    At rest the conventional law is a set of springs, ``K = Jᵀ K_o J + K_q`` on the task
    ``rows`` (:func:`controller.analysis.static_stiffness`). Loaded from rest by an endpoint
    force f, a joint slides only where its share of the load beats its Coulomb friction c_i;
    the arm comes to rest at ``argmin ½ Δqᵀ K Δq − (Jᵀ f)ᵀ Δq + Σ c_i |Δq_i|`` (a QP, solved
    with proxsuite; without friction Δq = K⁻¹ Jᵀ f). The part of the frictionless displacement
    along ``unit`` it reaches grows with |f|: bisection on |f|. Unlike :func:`friction_band`
    it asks nothing of a joint the force hardly loads: PR2's upper-arm roll, 1 cm of lever
    and 0.18 N·m of friction, set its pose task's band at 18 N (the wrist then loaded to 137 %
    of its rating by two bands); friction holds back half of the displacement at 0.76 N.
    """
    model = plant.model
    J6 = _jacobian(model, model.createData(), q, plant.frame_id)
    c = np.array(model.friction, dtype=float)
    if not np.any(c > 0.0):
        return 0.0
    K = conventional_joint_stiffness(J6[list(rows)], stiffness, posture_stiffness)
    lever = np.asarray(unit, dtype=float) @ J6[:3]
    free_along = float(lever @ np.linalg.lstsq(K, lever, rcond=None)[0])  # per newton
    if free_along <= 0.0:
        return math.inf  # the springs do not move the endpoint along unit: nothing to size

    def held(f: float) -> float:
        return 1.0 - float(lever @ _rest_with_friction(K, f * lever, c)) / (f * free_along)

    hi = float(np.max(c)) / max(float(np.max(np.abs(lever))), 1e-12)  # a start; doubled below
    lo = 0.0
    for _ in range(60):  # friction is bounded: held(f) -> 0 as f grows
        if held(hi) <= SLIDING_HELD_BACK:
            break
        lo, hi = hi, 2.0 * hi
    for _ in range(40):  # to 1e-12 of the bracket
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if held(mid) > SLIDING_HELD_BACK else (lo, mid)
    return hi


def _rest_with_friction(K: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``argmin ½ xᵀ K x − bᵀ x + Σ c_i |x_i|`` as a QP in (x, t), ``|x| ≤ t`` (proxsuite)."""
    n = len(b)
    H = np.zeros((2 * n, 2 * n))
    H[:n, :n] = 0.5 * (K + K.T)
    eye = np.eye(n)
    C = np.block([[eye, -eye], [-eye, -eye]])
    qp = proxsuite.proxqp.dense.QP(2 * n, 0, 2 * n)
    qp.settings.eps_abs = 1e-10 * max(1.0, float(np.max(np.abs(b))), float(np.max(c)))
    qp.settings.verbose = False
    qp.init(H, np.concatenate([-b, c]), None, None, C, np.full(2 * n, -1e30), np.zeros(2 * n))
    qp.solve()
    if qp.results.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
        raise ArithmeticError(f"the friction rest QP did not solve ({qp.results.info.status})")
    return np.array(qp.results.x[:n])


#: :func:`axis_reach`: the continuation's step (the limit over this many steps, at least 1 mm)
#: and the position error [m] at which a step counts as reached.
AXIS_REACH_STEPS = 50
AXIS_REACH_TOL_M = 1e-4


def axis_reach(robot: Robot, axes: tuple[int, ...], unit: np.ndarray, limit: float) -> float:
    """How far [m] the endpoint can move from home along ``unit`` (world) with its other
    position ``axes`` held, within the joint limits: at most ``limit``.

    A continuation from home in steps of ``limit / AXIS_REACH_STEPS``, each solved by damped
    least squares on the position rows (the joints at a limit they push against left out), and
    ended where a step's error stays above AXIS_REACH_TOL_M. Analysis only (no inverse
    kinematics runs in the law): the force step must not ask for a displacement the chain
    cannot make — Talos's head camera rises 36 mm at most with its x and y held (head_1 at its
    lower limit), where the force step asked for 51 mm and the PID read 52 % off K_o.
    """
    model = robot.model
    data = model.createData()
    fid = robot.frame_id
    rows = list(axes)
    ranged = ranged_joints(model)
    q = robot.q_home.copy()
    pin.framesForwardKinematics(model, data, q)
    p0 = data.oMf[fid].translation.copy()
    h = max(limit / AXIS_REACH_STEPS, 1e-3)
    s = 0.0
    while s < limit:
        s_next = min(s + h, limit)
        target = (p0 + s_next * np.asarray(unit, dtype=float))[rows]
        err = math.inf
        for _ in range(30):
            J = _jacobian(model, data, q, fid)[rows]  # also updates data.oMf
            e = target - data.oMf[fid].translation[rows]
            err = float(np.linalg.norm(e))
            if err < 0.1 * AXIS_REACH_TOL_M:
                break
            dq = _dls(J, e)
            x, push = q[ranged.iq], dq[ranged.iv]
            blocked = np.zeros(model.nv, dtype=bool)
            blocked[ranged.iv] = (((x <= ranged.lower + 1e-9) & (push < 0))
                                  | ((x >= ranged.upper - 1e-9) & (push > 0)))
            if blocked.any():
                dq = _dls(J * ~blocked, e)
            q = pin.integrate(model, q, dq)
            q[ranged.iq] = np.clip(q[ranged.iq], ranged.lower, ranged.upper)
        if err > AXIS_REACH_TOL_M:
            return s
        s = s_next
    return s


def _dls(J: np.ndarray, e: np.ndarray, damping: float = 1e-3) -> np.ndarray:
    """The damped least-squares step ``Jᵀ (J Jᵀ + λ² I)⁻¹ e``."""
    return J.T @ np.linalg.solve(J @ J.T + damping ** 2 * np.eye(len(e)), e)


@dataclasses.dataclass(frozen=True)
class RangedJoints:
    """The one-coordinate joints (nq = nv = 1) whose URDF gives a range (upper > lower): the
    others (continuous and multi-DOF joints, the double pendulum's ``lower = upper = 0``) have
    none. Indices into q (``iq``) and v (``iv``), the joint ids and their limits."""

    ids: np.ndarray
    iq: np.ndarray
    iv: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


def ranged_joints(model: pin.Model) -> RangedJoints:
    """The joints of ``model`` that have a position range (:class:`RangedJoints`)."""
    rows = [(j, jm.idx_q, jm.idx_v) for j, jm in
            ((j, model.joints[j]) for j in range(1, model.njoints))
            if jm.nq == 1 and jm.nv == 1
            and model.upperPositionLimit[jm.idx_q] > model.lowerPositionLimit[jm.idx_q]]
    ids, iq, iv = (np.array([r[k] for r in rows], dtype=int) for k in range(3))
    return RangedJoints(ids, iq, iv, np.array(model.lowerPositionLimit)[iq],
                        np.array(model.upperPositionLimit)[iq])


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


def plant_for(robot: Robot, setup: Setup, variant: str, seed: int, plant: str = "pinocchio"
              ) -> Any:
    """The simulated arm: friction, the variant, masses +10 %, armature, lag, noise.

    Args:
        plant: ``"pinocchio"``: :class:`rt.sim.SimulatedArm` (the project's plant, Karnopp
            friction); ``"mujoco"``: :class:`rt.mujoco_sim.MujocoArm`, the same
            :class:`~rt.sim.PlantConfig` on MuJoCo's physics (its dry friction is a soft
            constraint: a joint held by friction creeps), built from the plant arm's URDF
            with the variant applied to MuJoCo's model and checked against ``arm_model``.

    Raises:
        controller.errors.ConfigError: ``plant`` is unknown, or the MuJoCo plant refuses the
            arm (a joint type it does not map, a model that disagrees with Pinocchio's:
            :class:`rt.mujoco_sim.ModelMismatchError`).
    """
    if plant not in PLANTS:
        raise ConfigError("plant", f"{plant!r} is not one of {', '.join(PLANTS)}")
    arm_model = plant_robot(robot, variant)
    # Force sensor noise/resolution relative to the force step (a small arm carries a small
    # sensor): 0.05 N / 0.02 N at a 1.6 N step (the paper's arm), proportionally less below.
    scale = min(1.0, float(np.linalg.norm(setup.force)) / 1.6)
    cfg = PlantConfig(
        physics_dt=PHYSICS_DT, armature=setup.armature, mass_scale=PLANT_MASS_SCALE,
        friction_scale=1.0, force_noise=0.05 * scale, force_resolution=0.02 * scale,
    )
    if plant == "mujoco":
        from rt.mujoco_sim import MujocoArm  # MuJoCo is an optional extra

        # MuJoCo builds its model from the URDF: the variant goes onto that model, and the
        # Pinocchio plant model it is checked against is arm_model (the same variant).
        return MujocoArm(plant_robot(robot), cfg, seed=seed, variant=variant)
    return SimulatedArm(arm_model, cfg, seed=seed)
