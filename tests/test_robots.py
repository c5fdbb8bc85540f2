import numpy as np
import pinocchio as pin
import pytest

from controller import (
    ConfigError,
    FrameNotFoundError,
    RobotNotFoundError,
    UrdfError,
    load_robot,
    load_urdf,
    robot_names,
)
from controller.robots import URDF_DIR


def test_paper_arm_matches_the_paper(artra3):
    m = artra3.model
    assert (m.nq, m.nv) == (3, 3)
    np.testing.assert_allclose(artra3.torque_limit, 120.0)
    np.testing.assert_allclose(m.friction, 0.034 * 120.0)
    d = m.createData()
    pin.framesForwardKinematics(m, d, np.array([0.0, 0.0, 0.0]))  # stretched horizontally
    elbow = d.oMi[m.getJointId("elbow")].translation
    shoulder = d.oMi[m.getJointId("shoulder_pitch")].translation
    tool = d.oMf[artra3.frame_id].translation
    assert np.linalg.norm(elbow - shoulder) == pytest.approx(0.45)
    assert np.linalg.norm(tool - elbow) == pytest.approx(0.60)
    assert artra3.sensor_frame == "ft_sensor" and artra3.frame == "tool"


def test_experiment_arm_moves_in_the_vertical_plane(artra2):
    m = artra2.model
    assert m.nv == 2
    d = m.createData()
    pin.computeJointJacobians(m, d, artra2.q_home)
    pin.updateFramePlacements(m, d)
    J = pin.getFrameJacobian(m, d, artra2.frame_id, pin.LOCAL_WORLD_ALIGNED)
    np.testing.assert_allclose(J[1], 0.0, atol=1e-12)  # no motion along y


@pytest.mark.parametrize("name", robot_names())
def test_every_registered_arm_loads_at_a_regular_home(name):
    robot = load_robot(name)
    m = robot.model
    d = m.createData()
    pin.computeJointJacobians(m, d, robot.q_home)
    pin.updateFramePlacements(m, d)
    J = pin.getFrameJacobian(m, d, robot.frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
    rank_needed = min(3, m.nv)
    assert np.linalg.svd(J, compute_uv=False)[rank_needed - 1] > 1e-2
    assert np.all(robot.torque_limit > 0)


def test_unknown_robot_lists_the_choices():
    with pytest.raises(RobotNotFoundError, match="ur5"):
        load_robot("ur42")


def test_unknown_frame_lists_the_frames_that_exist():
    with pytest.raises(FrameNotFoundError) as info:
        load_urdf(URDF_DIR / "artra3.urdf", frame="gripper")
    assert "tool" in str(info.value) and "ft_sensor" in str(info.value)
    assert "artra3.urdf" in str(info.value)


def test_missing_and_malformed_urdf_name_the_file(tmp_path):
    with pytest.raises(UrdfError, match="nope.urdf: file not found"):
        load_urdf(tmp_path / "nope.urdf", frame="tool")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(UrdfError, match="bad.urdf"):
        load_urdf(bad, frame="a")
    hostile = tmp_path / "hostile.urdf"
    hostile.write_text('<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaa">]><robot name="r"/>')
    with pytest.raises(UrdfError, match="ENTITY"):
        load_urdf(hostile, frame="a")


def test_negative_mass_is_refused(tmp_path):
    text = (URDF_DIR / "artra3.urdf").read_text().replace('<mass value="1.4"/>', '<mass value="-1.4"/>')
    path = tmp_path / "neg.urdf"
    path.write_text(text)
    with pytest.raises(UrdfError, match="mass"):
        load_urdf(path, frame="tool")


def test_missing_effort_limits_need_an_explicit_torque_limit(tmp_path):
    text = (URDF_DIR / "artra3.urdf").read_text().replace('effort="120"', 'effort="0"')
    path = tmp_path / "noeffort.urdf"
    path.write_text(text)
    with pytest.raises(ConfigError, match="torque_limit"):
        load_urdf(path, frame="tool")
    robot = load_urdf(path, frame="tool", torque_limit=50.0)
    np.testing.assert_allclose(robot.torque_limit, 50.0)
