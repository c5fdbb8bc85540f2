"""Which joints of a URDF take a torque command: its ros_control declarations.

A robot description written for ros_control says how each actuated joint is commanded: ROS 1
``<transmission>`` elements name a ``<hardwareInterface>`` per joint (or per actuator) —
``EffortJointInterface``, ``PositionJointInterface``, ``VelocityJointInterface``,
``JointStateInterface`` (read only) — and ROS 2 ``<ros2_control>`` blocks list each joint's
``<command_interface name="effort|position|velocity"/>``. TIAGo's URDF declares its arm joints
with an effort interface and its torso lift, head and hand drives with a position interface
only: those are position-controlled on the robot, and its finger joints (a reducer's outputs,
``JointStateInterface`` only) are not driven at all.

A torque law cannot command such a joint, so :func:`controller.load_urdf` locks it when the URDF
makes the distinction: where it declares an effort interface for some joints, a joint declared
without one is not torque-controlled (:func:`not_torque_controlled`). A URDF whose declarations
are all position (UR, xArm7, SO-100: the Gazebo set-up of a position-controlled driver) or that
declares none says nothing about torque, and every joint is taken as torque-controlled.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

#: What ``load_urdf(transmissions=)``, ``--transmissions`` and the TOML key accept: lock the
#: joints declared without a torque command, or take every chain joint as torque-controlled.
POLICIES = ("lock", "ignore")
#: ROS 1 interfaces that command nothing (they read the joint's state): a joint listed with
#: these alone is passive.
STATE_ONLY = ("JointStateInterface",)


def _interface(name: str) -> str:
    """``hardware_interface/EffortJointInterface`` or ``hardware_interface::…`` → the last
    component, stripped."""
    return name.strip().replace("::", "/").rsplit("/", 1)[-1].strip()


def declared_interfaces(root: ET.Element) -> dict[str, tuple[str, ...]]:
    """``{joint: command interfaces}`` declared by a URDF's ros_control elements.

    ROS 1: the ``<hardwareInterface>`` names of each ``<transmission>``'s ``<joint>`` (or, where
    the joint names none, of its ``<actuator>``), their last path component
    (``hardware_interface/EffortJointInterface`` → ``EffortJointInterface``), state-only ones
    left out; a transmission that names no interface at all (PR2's ``pr2_mechanism_model``
    ones, actuators only) declares nothing. ROS 2: each ``<ros2_control>`` joint's
    ``<command_interface>`` names. A joint declared with state interfaces alone maps to ``()``;
    a joint not declared is absent.
    """
    out: dict[str, list[str]] = {}
    for t in root.iter("transmission"):
        actuator = [_interface(h.text or "") for a in t.findall("actuator")
                    for h in a.iter("hardwareInterface")]
        for j in t.findall("joint"):
            kinds = [_interface(h.text or "") for h in j.iter("hardwareInterface")] or actuator
            kinds = [k for k in kinds if k]
            if kinds:  # none named (PR2's pr2_mechanism transmissions): not declared
                out.setdefault(j.get("name", "").strip(), []).extend(
                    k for k in kinds if k not in STATE_ONLY)
    for block in root.iter("ros2_control"):
        for j in block.findall("joint"):
            out.setdefault(j.get("name", "").strip(), []).extend(
                k for c in j.findall("command_interface") if (k := c.get("name", "").strip()))
    return {name: tuple(dict.fromkeys(kinds)) for name, kinds in out.items() if name}


def takes_effort(interfaces: tuple[str, ...]) -> bool:
    """Whether one of these command interfaces is a torque (effort) command."""
    return any("effort" in k.lower() for k in interfaces)


def not_torque_controlled(root: ET.Element) -> dict[str, tuple[str, ...]]:
    """``{joint: its command interfaces}`` for the joints the URDF declares without an effort
    interface, where it declares one for another joint; ``{}`` where it declares none."""
    declared = declared_interfaces(root)
    if not any(takes_effort(k) for k in declared.values()):
        return {}
    return {name: kinds for name, kinds in declared.items() if not takes_effort(kinds)}


def describe(joints: dict[str, tuple[str, ...]]) -> str:
    """``torso_lift_joint (PositionJointInterface), hand_index_flex_1_joint (state only)``."""
    return ", ".join(f"{name} ({'/'.join(kinds) or 'state only'})"
                     for name, kinds in joints.items())
