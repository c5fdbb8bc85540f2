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

from controller import Robot
from controller.analysis import _jacobian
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
