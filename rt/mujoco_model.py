"""The MuJoCo model of an arm: built by MuJoCo's URDF importer, then the plant variant on it.

:func:`build_spec` is how :class:`rt.mujoco_sim.MujocoArm` builds its model (its module docstring
says what is in it); :func:`apply_steps` gives that model a plant variant
(:mod:`controller.variants`) the way the variant changes Pinocchio's model, but on MuJoCo's own
bodies, so that the load-time check of ``MujocoArm`` (M, g, Coriolis, tool position against the
perturbed Pinocchio model) compares two independent implementations of the variant:

* ``scale_masses``: every body's ``mass`` and ``fullinertia`` × the factor (centres kept);
* ``point_mass``: a welded body of that mass and no rotational inertia on the forearm body (the
  body of the joint that carries the control frame), 0.5 m along the direction from that joint to
  the control frame, inboard of the wrist sensor (unsensed);
* ``lengthen_forearm``: the forearm's rigid group (its body and the joint-less bodies welded
  below it: fixed URDF links, the sensor and tool bodies) stretched about the forearm joint: the
  ``pos`` of every body, site and geom in the group, and of the moving child bodies, × the factor;
  the group's centres of mass (``ipos``) × the factor, their ``fullinertia`` × the factor²;
* ``scale_friction``: nothing on the spec: MuJoCo's friction and damping are set from the
  plant's Pinocchio model (``MujocoArm``), which the variant already changed.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Sequence

import mujoco
import numpy as np
import pinocchio as pin

from controller.errors import ConfigError
from controller.robots import Robot
from controller.variants import Step, forearm_axis, forearm_joint
from rt.sim import PlantConfig

__all__ = ["VARIANT_PAYLOAD_BODY", "apply_steps", "build_spec", "stripped_urdf"]

_FT_BODY = "impedance_ft_sensor"
_FT_SITE = "impedance_ft_site"
_TOOL_BODY = "impedance_tool"
_PAYLOAD_BODY = "impedance_payload"
_PUSH_BODY = "impedance_disturbance"
_TOOL_SITE = "impedance_control_frame"
_SENSOR_SITE = "impedance_sensor_frame"
#: The body of a variant's point mass (``payload_5kg``), on the forearm, inboard of the sensor.
VARIANT_PAYLOAD_BODY = "impedance_variant_payload"


def stripped_urdf(robot: Robot) -> str:
    """The arm's URDF text for MuJoCo's importer: no visual/collision geometry, no joint range,
    the robot's locked joints fixed, the compiler options of the module docstring."""
    root = ET.fromstring(robot.urdf_path.read_text())
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for e in link.findall(tag):
                link.remove(e)
    for tag in ("gazebo", "transmission", "mujoco"):
        for e in root.findall(tag):
            root.remove(e)
    moving = set(list(robot.model.names)[1:])
    for joint in root.iter("joint"):
        if joint.get("type") in ("revolute", "continuous", "prismatic") and joint.get("name") not in moving:
            joint.set("type", "fixed")  # locked by load_robot/load_urdf at its neutral value 0
            for e in list(joint):
                if e.tag in ("axis", "limit", "dynamics", "mimic", "safety_controller", "calibration"):
                    joint.remove(e)
    for limit in root.iter("limit"):  # joint limits are off on both plants; MuJoCo would warn
        for key in ("lower", "upper"):  # (into ./MUJOCO_LOG.TXT) about an empty range
            limit.attrib.pop(key, None)
    fuse_fixed_links(root)
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", discardvisual="true", fusestatic="false",
                  balanceinertia="false", strippath="true")
    return ET.tostring(root, encoding="unicode")


#: The mass [kg] and principal inertia [kg·m²] a massless moving link is given for MuJoCo's
#: compiler (it refuses a moving body without either): a URDF's virtual link between two
#: joints, which Pinocchio takes as massless; the inertia also goes to a moving point mass
#: (iCub's l_wrist_1: 0.1 kg, no rotational inertia; r_hip_2: −5.4e-20 kg·m²). Far below what the load-time check of M
#: resolves (rt.mujoco_sim.AGREEMENT_TOLERANCE).
MASSLESS_MASS = 1e-9
MASSLESS_INERTIA = 1e-12


def _origin(element: ET.Element | None) -> pin.SE3:
    """A URDF ``<origin xyz rpy>`` (absent: identity)."""
    if element is None:
        return pin.SE3.Identity()
    xyz = [float(v) for v in element.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in element.get("rpy", "0 0 0").split()]
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(xyz))


def _inertia(inertial: ET.Element) -> pin.Inertia:
    """A URDF ``<inertial>`` as Pinocchio's spatial inertia, in its link's frame."""
    mass = float(inertial.find("mass").get("value", "0"))  # type: ignore[union-attr]
    e = inertial.find("inertia")
    get = (lambda k: 0.0) if e is None else (lambda k: float(e.get(k, "0")))
    rot = np.array([[get("ixx"), get("ixy"), get("ixz")],
                    [get("ixy"), get("iyy"), get("iyz")],
                    [get("ixz"), get("iyz"), get("izz")]])
    o = _origin(inertial.find("origin"))
    if mass == 0.0:  # rotational inertia alone (Bolt's feet: 0 kg), the same about any point
        return _rotational(o.rotation @ rot @ o.rotation.T)
    # FromDynamicParameters, not the constructor: it takes a URDF's non-physical inertia as
    # Pinocchio's parser does (iCub's links), for MuJoCo to judge the sum.
    c = o.translation
    i = o.rotation @ rot @ o.rotation.T + mass * (c @ c * np.eye(3) - np.outer(c, c))
    return pin.Inertia.FromDynamicParameters(np.array(
        [mass, *(mass * c), i[0, 0], i[0, 1], i[1, 1], i[0, 2], i[1, 2], i[2, 2]]))


def _rotational(tensor: np.ndarray, mass: float = 0.0) -> pin.Inertia:
    """A spatial inertia of ``mass`` at the origin with this rotational ``tensor``, unchecked
    (the constructor refuses a tensor with a negative entry, −1e-20 of rounding included)."""
    inertia = pin.Inertia.Zero()
    inertia.inertia = tensor
    inertia.mass = mass
    return inertia


def _write_inertial(link: ET.Element, inertia: pin.Inertia) -> None:
    for old in link.findall("inertial"):
        link.remove(old)
    el = ET.SubElement(link, "inertial")
    c, r = inertia.lever, inertia.inertia
    num = lambda x: repr(float(x))  # noqa: E731 (full precision, plain text)
    ET.SubElement(el, "origin", xyz=" ".join(num(x) for x in c), rpy="0 0 0")
    ET.SubElement(el, "mass", value=num(inertia.mass))
    ET.SubElement(el, "inertia", ixx=num(r[0, 0]), ixy=num(r[0, 1]), ixz=num(r[0, 2]),
                  iyy=num(r[1, 1]), iyz=num(r[1, 2]), izz=num(r[2, 2]))


def fuse_fixed_links(root: ET.Element) -> None:
    """Every link welded to a moving link by fixed joints gives its inertia to that link, as
    Pinocchio's URDF parser does; the links welded to the root give theirs to nothing (they do
    not move). In place, on the URDF tree.

    MuJoCo's compiler checks each body's own inertia (positive definite, the triangle
    inequality A + B ≥ C), also the welded ones; Pinocchio sums a moving link's welded links
    first. 89 of example-robot-data's arms carry a welded link MuJoCo refuses (TIAGo's
    ``base_antenna_left_link``: an inertia with a negative eigenvalue) where the sums are
    physical. A moving link whose sum is not is still refused, by MuJoCo, naming it; one with
    no mass (a virtual link between two joints) gets MASSLESS_MASS, one without a rotational
    inertia (a point mass, or nothing) MASSLESS_INERTIA.
    """
    links = {link.get("name"): link for link in root.iter("link")}
    parent_joint = {j.find("child").get("link"): j  # type: ignore[union-attr]
                    for j in root.iter("joint") if j.find("child") is not None}
    moving_links = {name for name, j in parent_joint.items() if j.get("type") != "fixed"}
    fused: dict[str, pin.Inertia] = {}
    for name, link in links.items():
        inertials = link.findall("inertial")
        anchor, placement = name, pin.SE3.Identity()
        while anchor not in moving_links and anchor in parent_joint:
            j = parent_joint[anchor]
            placement = _origin(j.find("origin")) * placement
            anchor = j.find("parent").get("link")  # type: ignore[union-attr]
        if anchor not in moving_links:  # welded to the root: never moves
            for old in inertials:
                link.remove(old)
            continue
        if anchor != name:
            for old in inertials:
                link.remove(old)
        own = _inertia(inertials[0]) if inertials else pin.Inertia.Zero()  # urdfdom: the first
        fused[anchor] = fused.get(anchor, pin.Inertia.Zero()) + placement.act(own)
    for name in moving_links:
        inertia = fused.get(name, pin.Inertia.Zero())
        tensor = inertia.inertia
        if np.max(np.abs(tensor)) < MASSLESS_INERTIA:  # a point mass or nothing (± rounding:
            tensor = tensor + MASSLESS_INERTIA * np.eye(3)  # iCub's r_hip_2 reads −5.4e-20)
        if inertia.mass == 0.0:  # a virtual link: its tensor (if any) kept, a trace of mass
            inertia = _rotational(tensor, MASSLESS_MASS)
        else:
            inertia.inertia = tensor
        if name in links:
            _write_inertial(links[name], inertia)


def _quat(R: np.ndarray) -> list[float]:
    q = pin.Quaternion(R)
    return [q.w, q.x, q.y, q.z]


def build_spec(robot: Robot, config: PlantConfig) -> mujoco.MjSpec:
    """The MuJoCo spec of ``robot`` with the sites, sensor bodies, sensors and actuators.

    Raises:
        ConfigError: The URDF has joints MuJoCo's importer maps differently (floating, planar),
            or the control and the sensor frame hang on different joints.
    """
    spec = mujoco.MjSpec.from_string(stripped_urdf(robot))
    model = robot.model
    fr_tool = model.frames[robot.frame_id]
    fr_sensor = model.frames[robot.sensor_frame_id]
    if fr_tool.parentJoint != fr_sensor.parentJoint:
        raise ConfigError(robot.name, f"control frame {robot.frame!r} and sensor frame "
                          f"{robot.sensor_frame!r} hang on different joints: not supported")

    body = _joint_body(spec, robot, fr_tool.parentJoint)
    oMs, oMt = fr_sensor.placement, fr_tool.placement
    sMt = oMs.actInv(oMt)
    body.add_site(name=_TOOL_SITE, pos=oMt.translation.tolist(), quat=_quat(oMt.rotation))
    body.add_site(name=_SENSOR_SITE, pos=oMs.translation.tolist(), quat=_quat(oMs.rotation))
    ft = body.add_body(name=_FT_BODY, pos=oMs.translation.tolist(), quat=_quat(oMs.rotation))
    ft.add_site(name=_FT_SITE)
    tool = ft.add_body(name=_TOOL_BODY, pos=sMt.translation.tolist(), quat=_quat(sMt.rotation))
    tool.add_body(name=_PAYLOAD_BODY)
    body.add_body(name=_PUSH_BODY, pos=oMt.translation.tolist(), quat=_quat(oMt.rotation))
    spec.add_sensor(name="ft_force", type=mujoco.mjtSensor.mjSENS_FORCE,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname=_FT_SITE)
    spec.add_sensor(name="ft_torque", type=mujoco.mjtSensor.mjSENS_TORQUE,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname=_FT_SITE)

    h = config.physics_dt
    for jid in range(1, model.njoints):
        j = spec.joint(model.names[jid])
        if j is None or j.type not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            raise ConfigError(robot.name, f"joint {model.names[jid]!r}: only revolute, continuous "
                              "and prismatic joints are supported on the MuJoCo plant")
        j.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        j.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
        # Dry friction as stiff as the step allows (MuJoCo's default softness lets a joint held
        # by friction creep at ~mm/s under the arm's own weight).
        j.solref_friction = [2.0 * h, 1.0]
        j.solimp_friction = [0.99, 0.999, 0.001, 0.5, 2.0]
        a = spec.add_actuator(name=f"motor_{model.names[jid]}", target=model.names[jid],
                              trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_motor()
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
        if config.torque_lag_hz is not None:
            a.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
            dynprm = np.zeros(len(a.dynprm))
            dynprm[0] = 1.0 / (2.0 * math.pi * config.torque_lag_hz)  # time constant [s]
            a.dynprm = dynprm
            a.actearly = True  # the lagged torque of this step acts in this step
    spec.option.timestep = h
    spec.option.gravity = np.asarray(model.gravity.linear, dtype=float)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    return spec


def _joint_body(spec: mujoco.MjSpec, robot: Robot, jid: int) -> mujoco.MjsBody:
    if jid == 0:
        return spec.worldbody
    j = spec.joint(robot.model.names[jid])
    if j is None:
        raise ConfigError(robot.name, f"joint {robot.model.names[jid]!r} missing in the MuJoCo model")
    return j.parent


def _rigid_group(body: mujoco.MjsBody) -> Iterator[mujoco.MjsBody]:
    """``body`` and the bodies welded below it (no joint in between), depth first."""
    yield body
    for child in body.bodies:
        if not child.joints:
            yield from _rigid_group(child)


def _scale_inertia(body: mujoco.MjsBody, factor: float) -> None:
    full = np.array(body.fullinertia, dtype=float)
    if np.isfinite(full[0]):
        body.fullinertia = full * factor
    else:
        body.inertia = np.array(body.inertia, dtype=float) * factor


def apply_steps(spec: mujoco.MjSpec, robot: Robot, steps: Sequence[Step]) -> None:
    """The plant variant's ``steps`` on ``spec`` (MuJoCo's import of ``robot``'s nominal URDF,
    with :func:`build_spec`'s sites and bodies), in place, in order (the module docstring).

    Args:
        spec: The spec to change (not compiled yet).
        robot: The nominal arm the spec was built from: the forearm joint and its direction to
            the control frame (:func:`controller.variants.forearm_joint`, ``forearm_axis``).
        steps: :attr:`controller.variants.PlantVariant.steps`.
    """
    for step in steps:
        if step.kind == "scale_masses":
            for body in spec.bodies:
                if body.explicitinertial and body.mass > 0.0:
                    body.mass = body.mass * step.value
                    _scale_inertia(body, step.value)
        elif step.kind == "point_mass":
            forearm = _joint_body(spec, robot, forearm_joint(robot))
            forearm.add_body(name=VARIANT_PAYLOAD_BODY, pos=(0.5 * forearm_axis(robot)).tolist(),
                             mass=float(step.value), ipos=[0.0, 0.0, 0.0],
                             inertia=[0.0, 0.0, 0.0], explicitinertial=True)
        elif step.kind == "lengthen_forearm":
            f = float(step.value)
            forearm = _joint_body(spec, robot, forearm_joint(robot))
            for body in _rigid_group(forearm):
                if body is not forearm:
                    body.pos = np.array(body.pos, dtype=float) * f
                for child in body.bodies:
                    if child.joints:  # the next moving link: its joint placement moves out
                        child.pos = np.array(child.pos, dtype=float) * f
                for element in list(body.sites) + list(body.geoms):
                    element.pos = np.array(element.pos, dtype=float) * f
                if body.explicitinertial and body.mass > 0.0:
                    body.ipos = np.array(body.ipos, dtype=float) * f
                    _scale_inertia(body, f * f)
        # "scale_friction": MujocoArm takes friction and damping from the plant's Pinocchio model.
