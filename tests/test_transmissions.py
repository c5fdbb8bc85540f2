"""Joints a torque law cannot command: the URDF's ros_control declarations (issue 11).

TIAGo's URDFs declare the arm's joints with an effort interface and the torso lift, head and
hand drives with a position interface only (its finger joints with a state interface only):
the loader locks those, says so, and refuses a chain that keeps no torque-controlled joint.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from controller import ConfigError
from controller.robots import example_robot_data_dir, load_urdf
from controller.transmissions import declared_interfaces, not_torque_controlled
from controller.validation.arms import ArmJob
from controller.validation.battery import _safe_validate
from controller.validation.discover import jobs_for_urdf

ERD = example_robot_data_dir()
TIAGO_DUAL = ERD / "tiago_description/robots/tiago_dual.urdf"
TIAGO_NO_HAND = ERD / "tiago_description/robots/tiago_no_hand.urdf"
UR5 = ERD / "ur_description/urdf/ur5_robot.urdf"


def _ros1(joint: str, *interfaces: str, on_actuator: bool = False) -> str:
    names = "".join(f"<hardwareInterface>hardware_interface/{i}</hardwareInterface>"
                    for i in interfaces)
    if on_actuator:
        return (f'<transmission name="t_{joint}"><type>transmission_interface/SimpleTransmission'
                f'</type><joint name="{joint}"/><actuator name="m_{joint}">{names}'
                "</actuator></transmission>")
    return (f'<transmission name="t_{joint}"><joint name="{joint}">{names}</joint>'
            f'<actuator name="m_{joint}"/></transmission>')


def _ros2(joint: str, *commands: str) -> str:
    return (f'<ros2_control name="s_{joint}" type="system"><joint name="{joint}">'
            + "".join(f'<command_interface name="{c}"/>' for c in commands)
            + '<state_interface name="position"/></joint></ros2_control>')


def _root(*elements: str) -> ET.Element:
    return ET.fromstring(f'<robot name="r">{"".join(elements)}</robot>')


def test_ros1_and_ros2_declarations_are_read():
    root = _root(_ros1("a", "EffortJointInterface", "JointStateInterface"),
                 _ros1("b", "PositionJointInterface", on_actuator=True),
                 _ros1("c", "JointStateInterface"), _ros2("d", "effort"), _ros2("e", "position"))
    assert declared_interfaces(root) == {"a": ("EffortJointInterface",),
                                         "b": ("PositionJointInterface",), "c": (),
                                         "d": ("effort",), "e": ("position",)}
    assert not_torque_controlled(root) == {"b": ("PositionJointInterface",), "c": (),
                                           "e": ("position",)}


@pytest.mark.parametrize("elements", [
    (),  # no declaration: nothing said about torque
    (_ros1("a", "PositionJointInterface"), _ros1("b", "VelocityJointInterface")),
    (_ros2("a", "position"),),
])
def test_a_urdf_that_declares_no_effort_interface_locks_nothing(elements):
    """UR, xArm7 and SO-100 declare position interfaces only (a Gazebo set-up): their joints
    stay the arm's."""
    assert not_torque_controlled(_root(*elements)) == {}


def test_tiago_dual_fingertip_is_its_arm_with_torso_and_fingers_locked():
    robot = load_urdf(TIAGO_DUAL, frame="hand_left_index_flex_3_link", torque_limit="gravity")
    assert list(robot.model.names)[1:] == [f"arm_left_{i}_joint" for i in range(1, 8)]
    assert {"torso_lift_joint", "hand_left_index_joint",
            "hand_left_index_flex_3_joint"} <= set(robot.locked)
    note = next(n for n in robot.notes if "not torque-controlled" in n)
    assert "torso_lift_joint (PositionJointInterface)" in note
    assert "hand_left_index_flex_3_joint (state only)" in note
    kept = load_urdf(TIAGO_DUAL, frame="hand_left_index_flex_3_link", torque_limit="gravity",
                     transmissions="ignore")
    assert kept.nv == 15 and "torso_lift_joint" in kept.model.names


def test_tiago_head_has_no_torque_controlled_joint_and_is_refused_naming_them():
    with pytest.raises(ConfigError, match=r"takes a torque command.*torso_lift_joint "
                                          r"\(PositionJointInterface\).*head_2_joint"):
        load_urdf(TIAGO_DUAL, frame="xtion_depth_optical_frame", torque_limit="gravity")
    with pytest.raises(ConfigError, match="transmissions='locked'; valid: lock, ignore"):
        load_urdf(TIAGO_DUAL, frame="xtion_depth_optical_frame", transmissions="locked")


def test_a_position_only_urdf_keeps_its_joints():
    assert load_urdf(UR5, frame="tool0").nv == 6


def test_the_sweep_refuses_the_head_with_the_reason():
    jobs = {j.frame: j for j in jobs_for_urdf(TIAGO_NO_HAND)}
    out = _safe_validate(jobs["xtion_depth_optical_frame"])
    assert out["status"] == "refused"
    assert "takes a torque command" in out["reason"] and "head_1_joint" in out["reason"]


def test_the_transmissions_policy_reaches_the_loader_through_a_job():
    job = ArmJob(urdf=str(TIAGO_NO_HAND), frame="wrist_ft_tool_link", transmissions="ignore")
    assert "torso_lift_joint" in job.load().model.names
    assert "torso_lift_joint" not in ArmJob(urdf=str(TIAGO_NO_HAND),
                                           frame="wrist_ft_tool_link").load().model.names


def test_a_toml_next_to_the_urdf_sets_the_policy(tmp_path):
    urdf = tmp_path / "tiago.urdf"
    urdf.write_bytes(TIAGO_NO_HAND.read_bytes())
    urdf.with_suffix(".toml").write_text('frame = "wrist_ft_tool_link"\ntransmissions = "ignore"\n')
    (job,) = jobs_for_urdf(urdf)
    assert job.transmissions == "ignore" and job.refused is None
    urdf.with_suffix(".toml").write_text('frame = "wrist_ft_tool_link"\ntransmissions = "off"\n')
    (job,) = jobs_for_urdf(urdf)
    assert "'transmissions' must be \"lock\" or \"ignore\", not 'off'" in job.refused


def test_ros2_declarations_lock_tiago_pros_torso_and_its_gripper_before_the_mimic_check():
    """TIAGo Pro declares in ROS 2 form. Its fingertip hangs on a mimic joint declared
    read-only: locked as declared, the chain loads without a lock_joints of the gripper's drive
    (read before the mimic check, which would refuse a mimic joint on the chain)."""
    robot = load_urdf(ERD / "tiago_pro_description/robots/tiago_pro.urdf",
                      frame="gripper_right_fingertip_left_link", torque_limit="gravity")
    assert list(robot.model.names)[1:] == [f"arm_right_{i}_joint" for i in range(1, 8)]
    note = next(n for n in robot.notes if "not torque-controlled" in n)
    assert "torso_lift_joint (position)" in note
    assert "gripper_right_inner_finger_left_joint (state only)" in note


def test_a_transmission_that_names_no_interface_declares_nothing():
    """PR2's pr2_mechanism transmissions name an actuator only: the joint is undeclared (not
    "state only"), so nothing is locked beside an effort-declared joint."""
    root = _root(_ros1("a", "EffortJointInterface"),
                 '<transmission name="t_b" type="SimpleTransmission"><actuator name="m_b"/>'
                 '<joint name="b"/><mechanicalReduction>10</mechanicalReduction></transmission>',
                 _ros1(" c ", " hardware_interface::JointStateInterface "),
                 _ros2("d", "effort", " "))
    assert declared_interfaces(root) == {"a": ("EffortJointInterface",), "c": (),
                                         "d": ("effort",)}
    assert not_torque_controlled(root) == {"c": ()}


def _mimic_urdf(tmp_path, finger_interface):
    link = ('<link name="{0}"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" '
            'iyy="0.01" iyz="0" izz="0.01"/></inertial></link>')
    joint = ('<joint name="{0}" type="revolute"><parent link="{1}"/><child link="{2}"/>'
             '<origin xyz="0 0 0.2"/><axis xyz="0 1 0"/>'
             '<limit lower="-2" upper="2" effort="50" velocity="2"/>{3}</joint>')
    text = ('<robot name="m">' + "".join(link.format(n) for n in ("base", "l1", "l2", "tip"))
            + joint.format("j1", "base", "l1", "") + joint.format("drive", "l1", "l2", "")
            + joint.format("finger", "l2", "tip", '<mimic joint="drive" multiplier="1"/>')
            + _ros1("j1", "EffortJointInterface") + _ros1("drive", "EffortJointInterface")
            + _ros1("finger", finger_interface) + "</robot>")
    path = tmp_path / "mimic.urdf"
    path.write_text(text)
    return path


def test_a_passive_mimic_joint_whose_drive_moves_is_refused_not_frozen(tmp_path):
    """A mimic finger declared read-only on a chain whose drive takes effort: locking it would
    leave it behind its drive (the note would say it follows a locked primary), so the loader
    refuses it, naming the drive to lock."""
    path = _mimic_urdf(tmp_path, "JointStateInterface")
    with pytest.raises(ConfigError, match=r"'finger' mimics 'drive', which the chain to 'tip' "
                                          r"moves: locked \(its URDF declares it without an "
                                          r"effort interface\).*lock 'drive' too"):
        load_urdf(path, frame="tip", home="neutral")
    robot = load_urdf(path, frame="tip", home="neutral", lock_joints=["drive"])
    assert list(robot.model.names)[1:] == ["j1"]
    assert {"drive", "finger"} <= set(robot.locked)


def test_the_refusal_names_the_root_link_and_what_the_user_locked():
    with pytest.raises(ConfigError, match=r"between the root link 'base_footprint' and "
                                          r"'xtion_depth_optical_frame'.*--transmissions ignore"):
        load_urdf(TIAGO_NO_HAND, frame="xtion_depth_optical_frame", torque_limit="gravity")
    with pytest.raises(ConfigError, match=r"head_1_joint \(PositionJointInterface\).*"
                                          r"\['head_2_joint'\] locked as asked"):
        load_urdf(TIAGO_NO_HAND, frame="xtion_depth_optical_frame", torque_limit="gravity",
                  lock_joints=["head_2_joint"])
