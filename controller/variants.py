"""Plant variants: arms built differently from the controller's nominal model.

Users validate the controller against a *differently built* arm before trusting it on hardware
(issue 5): the controller keeps the nominal :class:`~controller.robots.Robot`, the simulated plant
gets a perturbed copy. Every perturbation is a small pure function ``Robot -> Robot`` that works on
any arm (a URDF of the user's or an ``example-robot-data`` arm); none modifies its argument.

The registry :data:`VARIANTS` names the perturbations of the paper's arm (SPEC §4) used by
``impedance validate --plant-variant NAME``:

========================  ===========================================================================
``nominal``               the model itself (the plant still has armature, lag, friction, noise)
``mass_plus20``           every link mass and rotational inertia × 1.2
``mass_minus20``          every link mass and rotational inertia × 0.8
``payload_5kg``           a 5.0 kg point mass 0.5 m from the elbow along the forearm (the paper's
                          handling weight), unknown to the controller and unsensed (inboard of the
                          wrist sensor)
``long_forearm``          the forearm (the body carrying the control frame) 10 % longer
``high_friction``         Coulomb and viscous joint friction × 2
========================  ===========================================================================

"Elbow" and "forearm" are generic: the joint that carries the control frame and its body, so the
same variants apply to any serial arm.

Each variant is also given as data (:attr:`PlantVariant.steps`, a tuple of :class:`Step`) so that
another engine can build the same plant from its own model: the MuJoCo plant
(:class:`rt.mujoco_sim.MujocoArm`, ``variant=``) applies the steps to the model MuJoCo imports
from the URDF (``rt.mujoco_model.apply_steps``) and checks the result against the Pinocchio model
that :func:`apply_steps` makes here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from controller.errors import ConfigError
from controller.robots import Robot


def _replace(robot: Robot, model: pin.Model, suffix: str) -> Robot:
    name = f"{robot.name}+{suffix}"
    model.name = name
    return robot.with_model(model, name)


def scaled_inertia(Y: pin.Inertia, mass: float = 1.0, lever: float = 1.0,
                   rotational: float | None = None) -> pin.Inertia:
    """``Y`` with its mass × ``mass``, its centre of mass × ``lever`` and its rotational inertia
    × ``rotational`` (default: × ``mass``).

    Copied and set, not constructed: Pinocchio's constructor refuses a rotational inertia whose
    eigenvalues are negative by rounding (iCub's point-mass links: −5e-20 kg·m²), which the URDF
    check accepts as positive semi-definite.
    """
    out = pin.Inertia(Y)
    out.mass = Y.mass * mass
    out.lever = Y.lever * lever
    out.inertia = Y.inertia * (mass if rotational is None else rotational)
    return out


def scale_link_masses(robot: Robot, factor: float) -> Robot:
    """Every moving body's mass and rotational inertia × ``factor`` (centres of mass kept).

    Args:
        robot: Any arm.
        factor: Mass factor (> 0), e.g. 1.2 for links 20 % heavier than modelled.

    Returns:
        A new :class:`Robot` on a perturbed copy of the model.

    Raises:
        ConfigError: ``factor`` is not finite and > 0.
    """
    if not (np.isfinite(factor) and factor > 0.0):
        raise ConfigError(robot.name, f"mass factor {factor!r} must be finite and > 0")
    model = robot.copy_model()
    for j in range(1, model.njoints):
        model.inertias[j] = scaled_inertia(model.inertias[j], factor)
    return _replace(robot, model, f"mass_x{factor:g}")


def forearm_joint(robot: Robot) -> int:
    """Id of the joint whose body carries the control frame (the "elbow" of the forearm)."""
    return int(robot.model.frames[robot.frame_id].parentJoint)


def forearm_axis(robot: Robot) -> np.ndarray:
    """Unit vector (in the forearm joint's frame) from that joint to the control frame.

    Raises:
        ConfigError: the control frame sits on the joint axis origin (no forearm direction).
    """
    p = np.array(robot.model.frames[robot.frame_id].placement.translation, dtype=float)
    n = float(np.linalg.norm(p))
    if n < 1e-6:
        raise ConfigError(robot.name, "the control frame is at its joint's origin: no forearm axis")
    return p / n


def add_point_mass(
    robot: Robot, mass_kg: float, joint_id: int | None = None, offset: np.ndarray | None = None
) -> Robot:
    """Rigidly attach a point mass to one body of the model.

    Args:
        robot: Any arm.
        mass_kg: Point mass [kg] (≥ 0).
        joint_id: The body's joint; defaults to :func:`forearm_joint`.
        offset: Position in that joint's frame [m]; defaults to 0.5 m along :func:`forearm_axis`
            (the paper's handling weight: 5.0 kg at 0.5 m from the elbow).

    Returns:
        A new :class:`Robot` whose model carries the mass.
    """
    if not (np.isfinite(mass_kg) and mass_kg >= 0.0):
        raise ConfigError(robot.name, f"point mass {mass_kg!r} kg must be finite and >= 0")
    j = forearm_joint(robot) if joint_id is None else int(joint_id)
    if not 0 < j < robot.model.njoints:
        raise ConfigError(robot.name, f"joint id {j} out of range 1..{robot.model.njoints - 1}")
    p = 0.5 * forearm_axis(robot) if offset is None else np.asarray(offset, dtype=float).reshape(3)
    model = robot.copy_model()
    model.inertias[j] = model.inertias[j] + pin.Inertia(float(mass_kg), p, np.zeros((3, 3)))
    return _replace(robot, model, f"payload_{mass_kg:g}kg")


def lengthen_link(robot: Robot, factor: float, joint_id: int | None = None) -> Robot:
    """Stretch one link (default: the forearm) by ``factor`` along its own geometry.

    Everything attached to the link's joint frame moves outward by ``factor``: the placements of
    its child joints and frames (wrist, force sensor, tool) and its centre of mass. The link keeps
    its mass; its rotational inertia about the centre of mass grows as ``factor²`` (a stretched
    rod). The controller's model keeps the nominal length, so its J, FK and M are all wrong.

    Args:
        robot: Any arm.
        factor: Length factor (> 0), e.g. 1.1 for a forearm 10 % longer.
        joint_id: The link's joint; defaults to :func:`forearm_joint`.

    Returns:
        A new :class:`Robot` on a perturbed copy of the model.
    """
    if not (np.isfinite(factor) and factor > 0.0):
        raise ConfigError(robot.name, f"length factor {factor!r} must be finite and > 0")
    j = forearm_joint(robot) if joint_id is None else int(joint_id)
    model = robot.copy_model()
    for child in range(j + 1, model.njoints):
        if model.parents[child] == j:
            M = model.jointPlacements[child]
            model.jointPlacements[child] = pin.SE3(M.rotation, M.translation * factor)
    for i, fr in enumerate(model.frames):
        if fr.parentJoint == j and fr.type != pin.FrameType.JOINT:
            fr.placement = pin.SE3(fr.placement.rotation, fr.placement.translation * factor)
            model.frames[i] = fr
    model.inertias[j] = scaled_inertia(model.inertias[j], lever=factor, rotational=factor**2)
    return _replace(robot, model, f"link_x{factor:g}")


def scale_friction(robot: Robot, coulomb: float = 2.0, viscous: float | None = None) -> Robot:
    """Joint friction of the URDF (``<dynamics friction damping>``) × the given factors.

    The simulated plant (:class:`rt.sim.SimulatedArm`) takes its Coulomb and viscous friction from
    the model it is given; the controller never uses them.

    Args:
        robot: Any arm.
        coulomb: Factor on Coulomb/static friction (≥ 0).
        viscous: Factor on viscous friction (≥ 0); defaults to ``coulomb``.
    """
    viscous = coulomb if viscous is None else viscous
    for name, value in (("coulomb", coulomb), ("viscous", viscous)):
        if not (np.isfinite(value) and value >= 0.0):
            raise ConfigError(robot.name, f"{name} friction factor {value!r} must be finite and >= 0")
    model = robot.copy_model()
    model.friction = np.array(model.friction, dtype=float) * coulomb
    model.damping = np.array(model.damping, dtype=float) * viscous
    return _replace(robot, model, f"friction_x{coulomb:g}")


#: The kinds of :class:`Step` and the function of this module each one calls.
STEP_KINDS = ("scale_masses", "point_mass", "lengthen_forearm", "scale_friction")


@dataclasses.dataclass(frozen=True)
class Step:
    """One perturbation as data (engine-independent).

    Attributes:
        kind: ``"scale_masses"`` (:func:`scale_link_masses`, ``value`` the factor),
            ``"point_mass"`` (:func:`add_point_mass` at its default place, 0.5 m from the elbow
            along the forearm; ``value`` the mass [kg]), ``"lengthen_forearm"``
            (:func:`lengthen_link` on the forearm, ``value`` the length factor),
            ``"scale_friction"`` (:func:`scale_friction`, ``value`` the Coulomb and viscous factor).
        value: The step's one parameter.
    """

    kind: str
    value: float

    def __post_init__(self) -> None:
        if self.kind not in STEP_KINDS:
            raise ConfigError("plant variant", f"unknown step {self.kind!r}; "
                              f"choose one of: {', '.join(STEP_KINDS)}")

    def apply(self, robot: Robot) -> Robot:
        """The step on ``robot``'s Pinocchio model (a new :class:`Robot`)."""
        if self.kind == "scale_masses":
            return scale_link_masses(robot, self.value)
        if self.kind == "point_mass":
            return add_point_mass(robot, self.value)
        if self.kind == "lengthen_forearm":
            return lengthen_link(robot, self.value)
        return scale_friction(robot, self.value)


def apply_steps(robot: Robot, steps: tuple[Step, ...]) -> Robot:
    """``steps`` in order on ``robot`` (a copy of its model even when there is none)."""
    out = robot.with_model(robot.copy_model())
    for step in steps:
        out = step.apply(out)
    return out


@dataclasses.dataclass(frozen=True)
class PlantVariant:
    """A named perturbation of an arm.

    Attributes:
        name: Registry key (``--plant-variant NAME``).
        description: One line for the help text and reports.
        steps: The perturbation as data (:class:`Step`), for engines that do not build their
            model from Pinocchio's (``rt.mujoco_sim.MujocoArm``).
        apply: ``Robot -> Robot``; the result's model is the plant's. Defaults to
            :func:`apply_steps` of ``steps``.
    """

    name: str
    description: str
    steps: tuple[Step, ...] = ()
    apply: Callable[[Robot], Robot] | None = None

    def __call__(self, robot: Robot) -> Robot:
        out = apply_steps(robot, self.steps) if self.apply is None else self.apply(robot)
        name = robot.name if self.name == "nominal" else f"{robot.name}+{self.name}"
        out.model.name = name
        return dataclasses.replace(out, name=name)


#: Named plant variants (data: they pickle into worker processes).
VARIANTS: dict[str, PlantVariant] = {
    v.name: v
    for v in (
        PlantVariant("nominal", "the nominal model (plant imperfections only)"),
        PlantVariant("mass_plus20", "link masses and inertias +20 %",
                     (Step("scale_masses", 1.2),)),
        PlantVariant("mass_minus20", "link masses and inertias -20 %",
                     (Step("scale_masses", 0.8),)),
        PlantVariant("payload_5kg", "5.0 kg at 0.5 m from the elbow, unmodelled, unsensed",
                     (Step("point_mass", 5.0),)),
        PlantVariant("long_forearm", "forearm 10 % longer than modelled",
                     (Step("lengthen_forearm", 1.1),)),
        PlantVariant("high_friction", "joint Coulomb and viscous friction x2",
                     (Step("scale_friction", 2.0),)),
    )
}


def variant_names() -> list[str]:
    """Names accepted by :func:`get_variant` (and ``--plant-variant``)."""
    return list(VARIANTS)


def get_variant(name: str) -> PlantVariant:
    """The registered variant ``name``.

    Raises:
        ConfigError: unknown name (the message lists the valid ones).
    """
    try:
        return VARIANTS[name]
    except KeyError:
        raise ConfigError(
            "plant variant", f"unknown {name!r}; choose one of: {', '.join(VARIANTS)}"
        ) from None


def apply_variant(robot: Robot, name: str) -> Robot:
    """``get_variant(name)(robot)``: the plant for ``robot`` built the way ``name`` says."""
    return get_variant(name)(robot)
