"""The arm is a chain, its home works, its task fits it (issue 11, the loader side).

Every robot is an ``example-robot-data`` one (or a copy of one given a floating root); each is
loaded once per module.
"""

from __future__ import annotations

import re
import tracemalloc

import numpy as np
import pinocchio as pin
import pytest

from controller import ConfigError, ImpedanceController, TargetImpedance, TaskSpace, load_robot
from controller.home import GRAVITY_FRACTION, gravity_load
from controller.robots import example_robot_data_dir, load_urdf
from controller.task import task_fit, task_for

ERD = example_robot_data_dir()
BAXTER = ERD / "baxter_description/urdf/baxter.urdf"
TIAGO = ERD / "tiago_description/robots/tiago_no_hand.urdf"
SOLO12 = ERD / "solo_description/robots/solo12.urdf"
TALOS_ARM = ERD / "talos_data/robots/talos_left_arm.urdf"
PANDA = ERD / "panda_description/urdf/panda.urdf"
UR5 = ERD / "ur_description/urdf/ur5_robot.urdf"


def _position_sigma_min(robot, q=None):
    q = robot.q_home if q is None else q
    J = pin.computeFrameJacobian(robot.model, robot.model.createData(), q, robot.frame_id,
                                 pin.LOCAL_WORLD_ALIGNED)
    return float(np.linalg.svd(J[:3], compute_uv=False)[min(3, robot.nv) - 1])


def _bench_home(robot):
    """The home bench/validate gave a user URDF before issue 11 (neutral ± 0.4 rad)."""
    m = robot.model
    step = np.full(m.nv, 0.4)
    step[::2] *= -1.0
    q = pin.integrate(m, pin.neutral(m), step)
    lo, hi = m.lowerPositionLimit, m.upperPositionLimit
    return np.clip(q, lo + 0.05, hi - 0.05)


@pytest.fixture(scope="module")
def baxter():
    return load_urdf(BAXTER, frame="left_gripper")


@pytest.fixture(scope="module")
def tiago():
    """TIAGo's chain as a torque-controlled one (its URDF declares the torso lift and the wrist
    position-controlled: tests/test_transmissions.py)."""
    return load_urdf(TIAGO, frame="arm_7_link", transmissions="ignore")


@pytest.fixture(scope="module")
def solo_leg():
    return load_urdf(SOLO12, frame="HL_FOOT")


@pytest.fixture(scope="module")
def talos_arm():
    return load_urdf(TALOS_ARM, frame="arm_left_7_link")


# ------------------------------------------------------------------------------------------
# the arm is a chain
# ------------------------------------------------------------------------------------------
def test_baxter_left_arm_is_its_seven_joints_the_rest_locked(baxter):
    assert baxter.nv == baxter.nq == 7
    assert list(baxter.model.names)[1:] == ["left_s0", "left_s1", "left_e0", "left_e1",
                                            "left_w0", "left_w1", "left_w2"]
    assert set(baxter.locked) == {
        "head_pan", "l_gripper_l_finger_joint", "l_gripper_r_finger_joint",
        "r_gripper_l_finger_joint", "r_gripper_r_finger_joint",
        *(f"right_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2"))}
    assert baxter.locked_values["right_s0"] == (0.0,)
    assert baxter.locked_values["l_gripper_r_finger_joint"] == ()  # a mimic: follows its primary
    assert any("mimic joints" in n and "l_gripper_r_finger_joint" in n for n in baxter.notes)


@pytest.mark.parametrize("path, frame, arm, legs", [
    ("anymal_b_simple_description/robots/anymal-kinova.urdf", "j2s6s200_end_effector",
     [f"j2s6s200_joint_{i}" for i in range(1, 7)], ["LF_HAA", "RH_KFE"]),
    ("b1_description/urdf/b1-z1.urdf", "gripperStator",
     [f"joint{i}" for i in range(1, 7)], ["FL_hip_joint", "RR_calf_joint", "jointGripper"]),
])
def test_a_quadrupeds_arm_is_the_arm_without_the_legs(path, frame, arm, legs):
    robot = load_urdf(ERD / path, frame=frame)
    assert list(robot.model.names)[1:] == arm and robot.nv == 6
    assert set(legs) <= set(robot.locked)
    assert len(robot.locked) == {6: 12}.get(len(arm), 0) + (1 if "jointGripper" in legs else 0)
    assert task_for(robot) == TaskSpace.pose()


def test_tiago_arm_is_torso_and_arm_with_wheels_and_head_locked(tiago):
    assert list(tiago.model.names)[1:] == ["torso_lift_joint"] + [f"arm_{i}_joint"
                                                                  for i in range(1, 8)]
    assert set(tiago.locked) == {"head_1_joint", "head_2_joint", "wheel_left_joint",
                                 "wheel_right_joint"}
    assert tiago.locked_values["wheel_left_joint"] == (1.0, 0.0)  # continuous: (cos, sin)
    assert tiago.nq == tiago.nv == 8
    # By default the joints the URDF declares without an effort interface are locked too.
    default = load_urdf(TIAGO, frame="arm_7_link")
    assert list(default.model.names)[1:] == [f"arm_{i}_joint" for i in range(1, 5)]
    assert {"torso_lift_joint", "arm_5_joint", "arm_6_joint", "arm_7_joint"} <= set(default.locked)


def test_base_link_starts_the_chain_and_lock_sets_the_value():
    robot = load_urdf(TIAGO, frame="arm_7_link", base="torso_lift_link",
                      lock={"torso_lift_joint": 0.2}, transmissions="ignore")
    assert robot.nv == 7 and robot.base == "torso_lift_link"
    assert "torso_lift_joint" in robot.locked
    assert robot.locked_values["torso_lift_joint"] == pytest.approx((0.2,))
    with pytest.raises(ConfigError, match="not between the root"):
        load_urdf(TIAGO, frame="arm_7_link", base="head_2_link")
    with pytest.raises(ConfigError, match="beyond the joint's limits"):
        load_urdf(TIAGO, frame="arm_7_link", lock={"torso_lift_joint": 2.0})
    with pytest.raises(ConfigError, match="unknown joints"):
        load_urdf(TIAGO, frame="arm_7_link", lock={"elbow": 0.0})


def test_registered_arms_keep_their_joints_and_homes():
    panda = load_robot("panda")
    assert panda.nv == 7 and panda.locked == ("panda_finger_joint1", "panda_finger_joint2")
    assert panda.home_source == "registered"
    fingers = load_robot("panda_fingers")  # the whole tree, mimic ignored: as before
    assert fingers.nv == 9 and fingers.locked == ()
    np.testing.assert_array_equal(load_robot("ur5").q_home,
                                  [0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])


# ------------------------------------------------------------------------------------------
# floating roots and mimic joints
# ------------------------------------------------------------------------------------------
def test_free_flyer_root_is_fixed_with_a_note_or_refused():
    robot = load_urdf(UR5, frame="tool0", root_joint=pin.JointModelFreeFlyer())
    assert robot.nv == 6 and robot.locked == ("root_joint",)
    assert robot.locked_values["root_joint"] == (0.0,) * 6 + (1.0,)
    assert any("floating joint 'root_joint'" in n and "fixed" in n for n in robot.notes)
    np.testing.assert_array_equal(robot.torque_limit, load_robot("ur5").torque_limit)
    with pytest.raises(ConfigError, match="floating joint on the chain"):
        load_urdf(UR5, frame="tool0", root_joint=pin.JointModelFreeFlyer(), floating="refuse")


@pytest.mark.parametrize("kind", ["floating", "planar"])
def test_a_floating_or_planar_joint_in_the_urdf_is_recognised(tmp_path, kind):
    text = UR5.read_text()
    root = (f'<link name="ground"/><joint name="base_{kind}" type="{kind}"><parent '
            f'link="ground"/><child link="world"/><axis xyz="0 0 1"/></joint>')  # above UR5's root
    path = tmp_path / f"ur5_{kind}.urdf"
    path.write_text(re.sub(r"(<robot[^>]*>)", r"\1" + root, text, count=1))
    robot = load_urdf(path, frame="tool0", home="neutral")
    assert robot.nv == 6 and robot.locked == (f"base_{kind}",)
    assert any(f"{kind} joint 'base_{kind}'" in n for n in robot.notes)
    with pytest.raises(ConfigError, match=f"{kind} joint on the chain"):
        load_urdf(path, frame="tool0", floating="refuse")


def test_mimic_joints_are_mimic_locked_off_the_chain_refused_on_it():
    left = load_urdf(PANDA, frame="panda_leftfinger", home="neutral")
    assert left.nv == 8 and left.locked == ("panda_finger_joint2",)  # the mimic, off the chain
    with pytest.raises(ConfigError, match="panda_finger_joint2.*mimics another joint"):
        load_urdf(PANDA, frame="panda_rightfinger")
    independent = load_urdf(PANDA, frame="panda_rightfinger", mimic=False, home="neutral")
    assert independent.nv == 8 and independent.locked == ("panda_finger_joint1",)
    with pytest.raises(ConfigError, match="mimic joint"):
        load_urdf(PANDA, frame="panda_hand_tcp", lock={"panda_finger_joint2": 0.01})


def test_mimic_joints_pinocchio_cannot_build_are_locked_where_their_primary_puts_them():
    """Talos's full model: Pinocchio 4.1 refuses its grippers' mimic joints ("the parent joint
    of the mimic joint is not in the kinematic tree"). The arm to a fingertip is read without
    them, each mimic joint locked at multiplier × its locked primary + offset; a chain that
    moves a primary is refused, naming it."""
    talos = ERD / "talos_data/robots/talos_full_v2.urdf"
    arm = load_urdf(talos, frame="gripper_left_fingertip_1_link", home="neutral",
                    lock={"gripper_left_joint": -0.5})
    assert arm.nv == 9  # the torso's two joints and the arm's seven
    assert any("cannot build the mimic joints" in n for n in arm.notes)
    assert arm.locked_values["gripper_left_inner_double_joint"] == (-0.5,)  # multiplier 1
    assert arm.locked_values["gripper_left_fingertip_1_joint"] == (0.5,)  # multiplier -1
    with pytest.raises(ConfigError, match="mimics 'gripper_left_joint'.*moves its primary"):
        load_urdf(talos, frame="gripper_left_motor_double_link", transmissions="ignore")
    # The URDF declares the gripper's drive position-controlled: by default it is locked.
    assert "gripper_left_joint" in load_urdf(talos, frame="gripper_left_motor_double_link",
                                             home="neutral").locked


def test_a_locked_gripper_drive_locks_the_mimic_joints_on_the_chain_with_it():
    pr2 = ERD / "pr2_description/urdf/pr2.urdf"
    frame = "l_gripper_l_finger_tip_link"
    with pytest.raises(ConfigError, match="lock its primary 'l_gripper_l_finger_joint'"):
        load_urdf(pr2, frame=frame)
    arm = load_urdf(pr2, frame=frame, lock_joints=["l_gripper_l_finger_joint"], home="neutral")
    assert arm.nv == 8  # the torso lift and the seven arm joints
    assert {"l_gripper_l_finger_joint", "l_gripper_l_finger_tip_joint"} <= set(arm.locked)
    assert not any(arm.model.joints[j].shortname() == "JointModelMimic"
                   for j in range(1, arm.model.njoints))
    right = load_urdf(PANDA, frame="panda_rightfinger", lock_joints=["panda_finger_joint1"],
                      home="neutral")
    assert right.nv == 7 and set(right.locked) == {"panda_finger_joint1", "panda_finger_joint2"}


def test_an_arm_without_effort_limits_gets_derived_ones_only_when_asked():
    path = ERD / "double_pendulum_description/urdf/double_pendulum.urdf"
    with pytest.raises(ConfigError, match="no positive, finite effort limit"):
        load_urdf(path, frame="link2")
    arm = load_urdf(path, frame="link2", torque_limit="gravity")
    from controller.home import stretched_gravity_bound

    bound = stretched_gravity_bound(arm.model)
    np.testing.assert_allclose(arm.torque_limit, np.maximum(2 * bound, 0.25 * 2 * bound.max()))
    assert any("no effort limit in the URDF: assumed" in n for n in arm.notes)
    # The bound is an upper bound of the gravity torque over configurations.
    rng = np.random.default_rng(0)
    data = arm.model.createData()
    worst = max(np.max(np.abs(pin.computeGeneralizedGravity(arm.model, data, q)) / bound)
                for q in rng.uniform(-np.pi, np.pi, (500, arm.model.nq)))
    assert 0.5 < worst <= 1.0
    # Limits the URDF gives are kept.
    ur5 = load_urdf(UR5, frame="tool0", torque_limit="gravity", home="neutral")
    np.testing.assert_array_equal(ur5.torque_limit, load_urdf(UR5, frame="tool0",
                                                              home="neutral").torque_limit)
    with pytest.raises(ConfigError, match="valid: N·m values, 'gravity'"):
        load_urdf(path, frame="link2", torque_limit="rated")


# ------------------------------------------------------------------------------------------
# continuous joints and the posture term
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiago_whole():
    """TIAGo's whole tree: the two wheels are continuous joints (nq = nv + 2)."""
    return load_urdf(TIAGO, frame="arm_7_link", chain=False, home="neutral",
                     torque_limit=100.0)  # [N·m]


@pytest.mark.parametrize("matrix", [False, True])
@pytest.mark.parametrize("name", ["kinova", "tiago_whole"])
def test_posture_term_is_the_tangent_space_difference_on_continuous_joints(name, matrix,
                                                                           tiago_whole):
    """K_q (q_posture ⊖ q), with K_q one spring per joint or a symmetric (nv, nv) matrix."""
    robot = tiago_whole if name == "tiago_whole" else load_robot("kinova")
    assert robot.nq > robot.nv
    imp = TargetImpedance.from_frequency(1.0, 1.0, 0.7)
    k_q = np.linspace(0.5, 1.5, robot.nv)  # [N·m/rad]
    if matrix:
        R = np.linalg.qr(np.random.default_rng(5).normal(size=(robot.nv,) * 2))[0]
        k_q = R @ np.diag(k_q) @ R.T
    rng = np.random.default_rng(3)
    q_posture = pin.integrate(robot.model, robot.q_home, rng.uniform(-2.5, 2.5, robot.nv))
    kwargs = dict(mode="conventional", torque_limit=1e4, q_posture=q_posture)
    with_k = ImpedanceController(robot, TaskSpace.position("xyz"), imp,
                                 posture_stiffness=k_q, **kwargs)
    without = ImpedanceController(robot, TaskSpace.position("xyz"), imp, **kwargs)
    q, v, w = robot.q_home, np.zeros(robot.nv), np.zeros(6)
    for ctrl in (with_k, without):
        ctrl.reset(q, v)
    diff = np.asarray(with_k.update(q, v, w, 0.0)) - np.asarray(without.update(q, v, w, 0.0))
    delta = pin.difference(robot.model, q, q_posture)
    np.testing.assert_allclose(diff, k_q @ delta if matrix else k_q * delta, atol=1e-9)


@pytest.mark.parametrize("backend", ["python", "auto"])
@pytest.mark.parametrize("k_q", [1.0, "matrix"])
def test_posture_term_on_continuous_joints_allocates_nothing(k_q, backend):
    robot = load_robot("kinova")
    if k_q == "matrix":
        k_q = np.eye(robot.nv) + 0.1
    ctrl = ImpedanceController(robot, TaskSpace.pose(), TargetImpedance.from_frequency(
        [2.0] * 3 + [0.05] * 3, 1.0, 0.4), posture_stiffness=k_q, joint_damping=1.0,
        backend=backend)
    q, v, w = robot.q_home.copy(), np.zeros(robot.nv), np.zeros(6)
    ctrl.reset(q, v)
    for _ in range(200):
        ctrl.update(q, v, w, 1e-3)
    tracemalloc.start()
    try:
        for _ in range(1000):
            ctrl.update(q, v, w, 1e-3)
        base, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        for _ in range(5000):
            ctrl.update(q, v, w, 1e-3)
        now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert now - base <= 0 and peak - base < 4096


# ------------------------------------------------------------------------------------------
# a home that works
# ------------------------------------------------------------------------------------------
def test_talos_arm_automatic_home_is_well_conditioned_and_within_limits(talos_arm):
    assert talos_arm.home_source == "automatic" and talos_arm.locked == ("gripper_left_joint",)
    old = _position_sigma_min(talos_arm, _bench_home(talos_arm))
    assert old < 0.01  # the 0.0055 m/rad
    assert _position_sigma_min(talos_arm) > 0.1  # [m/rad]
    m = talos_arm.model
    assert np.all(talos_arm.q_home >= m.lowerPositionLimit)
    assert np.all(talos_arm.q_home <= m.upperPositionLimit)
    assert gravity_load(talos_arm).worst <= GRAVITY_FRACTION
    again = load_urdf(TALOS_ARM, frame="arm_left_7_link")
    np.testing.assert_array_equal(again.q_home, talos_arm.q_home)  # seeded: deterministic
    assert any(n.startswith("automatic home: σ_min") for n in talos_arm.notes)


@pytest.mark.parametrize("path, frame", [
    ("hextilt_description/urdf/hextilt_flying_arm_5.urdf", "flying_arm_5__gripper"),
    ("borinot_description/urdf/borinot_flying_arm_2.urdf", "flying_arm_2__ee"),
])
def test_flying_arms_get_a_better_conditioned_home(path, frame):
    robot = load_urdf(ERD / path, frame=frame)
    assert _position_sigma_min(robot) > 2 * _position_sigma_min(robot, _bench_home(robot))
    assert _position_sigma_min(robot) > 0.05  # [m/rad]
    assert gravity_load(robot).feasible


def test_baxter_home_keeps_the_shoulder_gravity_within_half_its_rating(baxter):
    load = gravity_load(baxter)
    assert load.worst <= GRAVITY_FRACTION and load.feasible


def test_home_values_set_the_home_and_are_checked():
    home = [0.0, 0.3, 0.0, -1.2, 0.0, 1.5, 0.0]
    robot = load_urdf(PANDA, frame="panda_hand_tcp", home=home)
    np.testing.assert_allclose(robot.q_home, home)
    assert robot.home_source == "given"
    with pytest.raises(ConfigError, match="7 finite joint values"):
        load_urdf(PANDA, frame="panda_hand_tcp", home=[0.0] * 6)
    with pytest.raises(ConfigError, match="panda_joint4 = 1 not in"):
        load_urdf(PANDA, frame="panda_hand_tcp", home=[0.0, 0.3, 0.0, 1.0, 0.0, 1.5, 0.0])


def test_gravity_beyond_a_rating_is_reported_before_any_run():
    path = ERD / "double_pendulum_description/urdf/double_pendulum_simple.urdf"
    robot = load_urdf(path, frame="link3", home=[0.5, 1.0], torque_limit=[0.05, 1.0])
    load = gravity_load(robot)
    assert not load.feasible and load.joint == "joint1"
    assert re.fullmatch(r"gravity at home needs \d+ % of joint1's rating "
                        r"\(0\.\d+ of 0\.05 N·m\)", load.message)
    assert load.message in robot.notes
    assert load.worst == pytest.approx(abs(load.torque[0]) / 0.05)
    # The automatic home looks for one within the bound (here: the links hanging low).
    auto = load_urdf(path, frame="link3", torque_limit=[0.05, 1.0])
    assert gravity_load(auto).worst <= GRAVITY_FRACTION
    assert not any(n.startswith("gravity at home needs") for n in auto.notes)


# ------------------------------------------------------------------------------------------
# a task that fits the chain
# ------------------------------------------------------------------------------------------
def test_solo12_leg_is_three_joints_and_gets_a_position_task(solo_leg):
    assert list(solo_leg.model.names)[1:] == ["HL_HAA", "HL_HFE", "HL_KFE"]
    assert len(solo_leg.locked) == 9
    fit = task_fit(solo_leg)
    assert fit.task == TaskSpace.position("xyz")
    assert "3 joints cannot hold a pose" in fit.reason


def test_task_fit_matches_the_quoted_tasks_of_the_registered_arms():
    expected = {"artra2": "xz", "double_pendulum": "yz", "so100": "xyz", "artra3": "xyz",
                "panda": "pose", "ur5": "pose", "z1": "pose"}
    for name, task in expected.items():
        assert str(task_for(load_robot(name))) == task, name


def test_a_direction_the_chain_barely_moves_is_left_out_of_the_position_task():
    """alex's head chain (spine and neck, 5 joints): at its best home the position rows reach
    σ 0.0114 m/rad in their weakest direction, 1.9 % of the best; the stiffness read 6.9 % off
    K_o on xyz, and passes on the two axes it moves (0.47 %)."""
    from controller.task import POSITION_COND_MIN

    robot = load_urdf(ERD / "alex_description/urdf/alex_nub_hands.urdf", frame="Head")
    fit = task_fit(robot)
    sv = fit.position_singular_values
    assert sv[2] < POSITION_COND_MIN * sv[0] < sv[1]
    assert fit.task.dim == 2 and "too weak to be stiff along" in fit.reason


def test_a_rank_deficient_six_joint_chain_gets_a_position_task():
    robot = load_robot("ur5")
    q = robot.q_home.copy()
    q[2] = 0.0  # elbow stretched: the 6-D Jacobian loses rank
    fit = task_fit(robot, q)
    assert not fit.task.orientation and re.search(r"6-D Jacobian has rank [1-5]", fit.reason)
    assert pytest.approx(fit.singular_values[5], abs=1e-9) == 0.0


@pytest.mark.parametrize("path, frame", [
    ("anymal_c_simple_description/urdf/anymal.urdf", "RH_FOOT"),  # joints named as their links
    ("b1_description/urdf/b1-z1.urdf", "gripperMover"),  # a fixed joint named as a link
])
def test_frames_sharing_a_name_do_not_stop_the_locking(path, frame):
    robot = load_urdf(ERD / path, frame=frame, home="neutral", torque_limit=100.0)  # [N·m]
    assert robot.locked and all("#" not in n for n in robot.model.names)
    assert all("#" not in f.name for f in robot.model.frames)


PENDULUM = """<robot name="pendulum">
  <link name="base"/>
  <link name="arm"><inertial><origin xyz="0.15 0 0"/><mass value="1"/>
    <inertia ixx="0.001" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="tip"/>
  <joint name="swing" type="revolute"><parent link="base"/><child link="arm"/>
    <axis xyz="0 1 0"/><limit effort="20" velocity="3" lower="-2" upper="2"/></joint>
  <joint name="tip_fixed" type="fixed"><parent link="arm"/><child link="tip"/>
    <origin xyz="0.3 0 0"/></joint>
</robot>
"""


def test_a_one_joint_arm_loads_designs_and_runs(tmp_path):
    """Pinocchio's bindings return a 6-vector, not a 6 × 1 matrix, for one joint's Jacobian:
    the automatic home, the task fit and the law all read it (Baxter's display, a head pan,
    raised "1-dimensional array given" in the sweep)."""
    path = tmp_path / "pendulum.urdf"
    path.write_text(PENDULUM)
    robot = load_urdf(path, frame="tip")
    task = task_fit(robot).task
    assert robot.nv == 1 and task.dim == 1
    ctrl = ImpedanceController(robot, task, TargetImpedance.from_frequency(1.0, 1.0, 0.7))
    ctrl.reset(robot.q_home)
    tau = ctrl.update(robot.q_home, np.zeros(1), np.zeros(6), 1e-3)
    g = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), robot.q_home)
    assert tau.shape == (1,) and np.allclose(tau, g)  # at rest on its target: gravity only

