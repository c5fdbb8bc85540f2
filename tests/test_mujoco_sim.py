"""The MuJoCo plant (rt/mujoco_sim.py): built from the URDF by MuJoCo's importer, it agrees with
Pinocchio at load, behaves like the project's plant where physics says it must, and runs the
paper's experiment (issue 13)."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from bench.cli import main
from bench.paper import Experiment
from controller import load_robot
from controller.validation import design, plant_for
from controller.variants import PlantVariant, Step, apply_variant
from rt.mujoco_sim import ModelMismatchError, MujocoArm
from rt.sim import PlantConfig, SimulatedArm

DT = 1e-3  # control period [s]
G = 9.81  # [m/s²]


@pytest.fixture(scope="module")
def robots():
    return {name: load_robot(name) for name in ("artra2", "artra3", "ur5", "panda")}


def hold(arm, tau_of, seconds):
    """Step ``arm`` for ``seconds`` with the torque ``tau_of(arm)`` each control period."""
    qs = []
    for _ in range(int(round(seconds / DT))):
        arm.step(tau_of(arm), DT)
        qs.append(arm.q)
    return np.array(qs)


# --- the model ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["artra2", "artra3", "ur5", "panda"])
def test_model_agrees_with_pinocchio_at_load(robots, name):
    """M(q), g(q), C(q, v) v and the tool position at 6 seeded configurations, with the paper's
    armature and +10 % link masses on both sides: MuJoCo and Pinocchio agree to rounding."""
    arm = MujocoArm(robots[name], PlantConfig(mass_scale=1.1))
    a = arm.agreement
    assert a["configurations"] == 6
    for key in ("mass_matrix", "gravity", "coriolis", "tool_position"):
        assert a[key] < 1e-10, (key, a[key])
    assert a["tool_position_m"] < 1e-12


def _erd_robot(label):
    from controller.validation.discover import example_robot_data_jobs
    return next(j for j in example_robot_data_jobs() if j.label == label).load()


@pytest.mark.parametrize("label, link", [
    ("tiago_no_hand:wrist_ft_tool_link", "base_antenna_left_link"),  # a negative eigenvalue
    ("icub:l_gripper", "l_wrist_1"),  # a moving point mass
    ("icub:r_foot_dh_frame", "r_hip_2"),  # a point mass, −5.4e-20 kg·m² by rounding
    ("bolt:FL_FOOT", "FL_FOOT"),  # a welded 0 kg link with a rotational inertia
])
def test_welded_links_give_their_inertia_to_the_moving_link_as_in_pinocchio(label, link):
    """MuJoCo checks every body's own inertia, the welded ones too; Pinocchio sums a moving
    link's welded links first. With the welded inertias fused the way Pinocchio's parser does
    (rt.mujoco_model.fuse_fixed_links), arms MuJoCo refused at build (89 of
    example-robot-data's) load, and their dynamics agree with Pinocchio's (1e-16 to 1e-11
    relative; the load check's tolerance is 1e-6, asserted here at 1e-7)."""
    robot = _erd_robot(label)
    arm = MujocoArm(robot, PlantConfig(mass_scale=1.1))
    for key in ("mass_matrix", "gravity", "coriolis", "tool_position"):
        assert arm.agreement[key] < 1e-7, (key, arm.agreement[key], link)


def test_an_arm_mujoco_refused_before_the_fusion_passes_the_battery_on_mujoco():
    """finger_edu (issue 11's arm: the analysis against two plants) was refused by MuJoCo for
    a welded link's inertia; fused, the full battery runs on MuJoCo's physics and gives the
    verdict and, within friction's share, the figures of the project's plant (the
    conventional hold error 2.71 mm on MuJoCo, 2.47 mm on ours: on a finger the friction band
    is the disturbance, and MuJoCo's creeps where Karnopp's sticks; the median over the 201
    arms that pass on both is 0.4 %)."""
    import dataclasses

    from controller.validation import validate_arm
    from controller.validation.discover import example_robot_data_jobs

    job = next(j for j in example_robot_data_jobs() if j.label == "finger_edu")
    on_mujoco = validate_arm(dataclasses.replace(job, plant="mujoco"))
    ours = validate_arm(job)
    assert on_mujoco["status"] == ours["status"] == "pass", on_mujoco["reason"]
    assert on_mujoco["design_hash"] == ours["design_hash"]
    for mode in ("conventional", "pd"):  # d / K_o and d / (K_o + K_p) on both plants
        assert on_mujoco["sse_m"][mode] == pytest.approx(ours["sse_m"][mode], rel=0.15)


def test_a_moving_link_whose_inertia_is_not_physical_is_refused_naming_it():
    """Romeo's right shoulder-yaw link with what is welded to it breaks the triangle
    inequality A + B ≥ C: no body has that inertia, and MuJoCo refuses it by name."""
    with pytest.raises(ValueError, match="(?s)A \\+ B >= C.*RShoulderYawLink"):
        MujocoArm(_erd_robot("romeo_small:r_gripper"), PlantConfig())


def test_a_model_that_disagrees_with_the_urdf_is_refused(robots):
    """A Pinocchio model that is not the URDF's (a link 1 % heavier) cannot be checked against
    MuJoCo's import of the URDF: refused, naming the quantities that disagree."""
    robot = robots["artra2"]
    model = robot.copy_model()
    Y = model.inertias[2]
    model.inertias[2] = pin.Inertia(Y.mass * 1.01, Y.lever, Y.inertia * 1.01)
    with pytest.raises(ModelMismatchError, match="mass_matrix relative error"):
        MujocoArm(robot.with_model(model), PlantConfig())


# --- the plant variants on MuJoCo's model ------------------------------------------------------

MODEL_VARIANTS = ("mass_plus20", "mass_minus20", "payload_5kg", "long_forearm")


def _mj_at(arm, q):
    """MuJoCo's M(q), g(q) and tool position of ``arm`` (its own model, not Pinocchio's)."""
    import mujoco

    m, d = arm.mj_model, arm._scratch
    arm._set_qpos(d, q)
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return (M[np.ix_(arm._dof, arm._dof)], d.qfrc_bias[arm._dof].copy(),
            d.site_xpos[arm._s_tool].copy())


@pytest.mark.parametrize("name", ["artra2", "artra3", "ur5", "panda"])
@pytest.mark.parametrize("variant", MODEL_VARIANTS + ("high_friction",))
def test_variant_on_mujoco_agrees_with_the_variant_on_pinocchio(robots, name, variant):
    """The variant applied to MuJoCo's import of the URDF (rt.mujoco_model.apply_steps) and the
    variant applied to Pinocchio's model (controller.variants) agree on M, g, C v and the tool
    position at load, with the plant's +10 % masses and armature on both sides — and the
    MuJoCo model did change: it is no longer the nominal one."""
    robot = robots[name]
    cfg = PlantConfig(mass_scale=1.1)
    arm = MujocoArm(robot, cfg, variant=variant)
    a = arm.agreement
    for key in ("mass_matrix", "gravity", "coriolis", "tool_position"):
        assert a[key] < 1e-10, (key, a[key])
    assert arm.variant == variant and arm.plant_robot.name == f"{robot.name}+{variant}"
    pin_plant = SimulatedArm(apply_variant(robot, variant), cfg)  # the project's plant
    nominal = MujocoArm(robot, cfg)
    q = robot.q_home
    M, g, p = _mj_at(arm, q)
    M0, g0, p0 = _mj_at(nominal, q)
    M_p = pin.crba(pin_plant.model, pin_plant.model.createData(), q)
    M_p = np.triu(M_p) + np.triu(M_p, 1).T
    np.testing.assert_allclose(M, M_p, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(
        g, pin.computeGeneralizedGravity(pin_plant.model, pin_plant.model.createData(), q),
        rtol=1e-10, atol=1e-10)
    if variant == "high_friction":  # friction only: the same bodies, twice the friction
        np.testing.assert_array_equal(M, M0)
        np.testing.assert_allclose(arm.mj_model.dof_frictionloss[arm._dof],
                                   2.0 * nominal.mj_model.dof_frictionloss[nominal._dof])
        np.testing.assert_allclose(arm.mj_model.dof_frictionloss[arm._dof], pin_plant.coulomb)
        return
    assert np.linalg.norm(M - M0) > 1e-3 * np.linalg.norm(M0)
    if variant.startswith("mass"):
        f = 1.2 if variant == "mass_plus20" else 0.8
        np.testing.assert_allclose(M - np.diag(arm.mj_model.dof_armature[arm._dof]),
                                   f * (M0 - np.diag(nominal.mj_model.dof_armature[nominal._dof])),
                                   rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(g, f * g0, rtol=1e-10, atol=1e-10)
    if variant == "long_forearm":  # the tool 10 % further from the elbow, in MuJoCo's own FK
        assert np.linalg.norm(p - p0) > 1e-3
    else:
        np.testing.assert_allclose(p, p0, atol=1e-12)


def test_payload_variant_on_mujoco_is_5kg_half_a_metre_from_the_elbow_and_unsensed(robots):
    """artra2, forearm horizontal: MuJoCo's own gravity grows by m g 0.5 m at the elbow and
    m g (0.45 cos q1 + 0.5) m at the shoulder (m = 5 kg × the plant's 1.1, as on the project's
    plant); the wrist sensor does not feel it (inboard)."""
    robot = robots["artra2"]
    cfg = PlantConfig.ideal()
    loaded, nominal = MujocoArm(robot, cfg, variant="payload_5kg"), MujocoArm(robot, cfg)
    q = np.array([-0.3, 0.3])
    for arm in (loaded, nominal):
        arm.reset(q)
    dg = loaded.gravity_torque() - nominal.gravity_torque()
    np.testing.assert_allclose(np.abs(dg), [5.0 * G * (0.45 * np.cos(-0.3) + 0.5), 5.0 * G * 0.5],
                               rtol=1e-9)
    np.testing.assert_allclose(loaded.true_wrench(), nominal.true_wrench(), atol=1e-9)


def test_a_variant_applied_on_one_side_only_is_refused(robots):
    """The load-time check still means something with variants: a robot already perturbed on
    Pinocchio's side but not MuJoCo's, or steps on MuJoCo's side that Pinocchio's model does
    not carry, disagree and are refused."""
    robot = robots["artra2"]
    with pytest.raises(ModelMismatchError, match="mass_matrix relative error"):
        MujocoArm(apply_variant(robot, "payload_5kg"), PlantConfig())
    one_sided = PlantVariant("longer_in_mujoco_only", "", (Step("lengthen_forearm", 1.1),),
                             apply=lambda r: r.with_model(r.copy_model()))
    with pytest.raises(ModelMismatchError, match="with variant 'longer_in_mujoco_only'.*"
                       "tool_position relative error"):
        MujocoArm(robot, PlantConfig(), variant=one_sided)


@pytest.mark.parametrize("variant", MODEL_VARIANTS + ("high_friction",))
def test_plant_for_checks_mujoco_against_the_pinocchio_plant_of_the_battery(robots, variant):
    """validate's MuJoCo plant is checked against the same Pinocchio model as the battery's
    Pinocchio plant of that variant (friction, masses, payload, forearm, armature)."""
    robot = robots["artra3"]
    setup = design(robot, variant)
    mj = plant_for(robot, setup, variant, 0, plant="mujoco")
    ref = plant_for(robot, setup, variant, 0, plant="pinocchio")
    assert isinstance(mj, MujocoArm) and mj.variant == variant
    q = robot.q_home
    np.testing.assert_allclose(pin.crba(mj.model, mj.data, q),
                               pin.crba(ref.model, ref.model.createData(), q), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(mj.coulomb, ref.coulomb, rtol=1e-14)
    np.testing.assert_allclose(mj.viscous, ref.viscous, rtol=1e-14)
    assert mj.agreement["mass_matrix"] < 1e-10


@pytest.mark.parametrize("variant", MODEL_VARIANTS)
def test_closed_loop_on_a_mujoco_variant_is_the_pinocchio_plants_run(robots, variant):
    """PID on the nominal model of artra2 for 1 s against the variant plant (exact rigid bodies:
    no friction, lag or noise, which the two engines model differently): MuJoCo's endpoint
    follows the project's plant's to 1e-9 m, and the variant moves it (the 5 kg payload sags
    the arm by centimetres before the integral brings it back)."""
    robot = robots["artra2"]
    exp = Experiment()
    cfg = PlantConfig.ideal()
    paths = []
    for arm in (MujocoArm(robot, cfg, variant=variant),
                SimulatedArm(apply_variant(robot, variant), cfg)):
        arm.reset()
        ctrl = exp.controller(robot, 0.4, "pid")  # the nominal model
        s = arm.read()
        ctrl.reset(s.q, s.v)
        p0 = arm.endpoint_position()
        path = []
        for k in range(1000):
            s = arm.read()
            arm.step(ctrl.update(s.q, s.v, s.wrench, DT if k else 0.0), DT)
            path.append(arm.endpoint_position() - p0)
        paths.append(np.array(path))
    mj, ref = paths
    assert np.all(np.isfinite(mj))
    np.testing.assert_allclose(mj, ref, atol=1e-9)
    sag = float(np.max(np.abs(mj)))
    assert sag > (0.05 if variant == "payload_5kg" else 5e-4), sag


# --- the plant ---------------------------------------------------------------------------------

def test_zero_torque_swing_stays_bounded_and_matches_the_pinocchio_plant(robots):
    """artra2 falling from home with zero torque and no friction: energy is kept within 0.5 %
    over 2 s, and the first 0.5 s is the project's plant's swing to 1e-6 rad."""
    robot = robots["artra2"]
    cfg = PlantConfig.ideal()
    arm = MujocoArm(robot, cfg)
    arm.reset()
    model, data = arm.model, arm.data

    def energies():
        q, v = arm.q, arm.v
        return (pin.computeKineticEnergy(model, data, q, v),
                pin.computePotentialEnergy(model, data, q))

    zero = np.zeros(robot.nv)
    kinetic, total = [], []
    for _ in range(2000):
        arm.step(zero, DT)
        ek, ep = energies()
        kinetic.append(ek)
        total.append(ek + ep)
    assert np.all(np.isfinite(arm.q)) and np.max(np.abs(arm.v)) < 20.0
    assert max(kinetic) > 10.0  # [J] a real swing, not a sag
    assert np.ptp(total) < 0.005 * max(kinetic)

    ref = SimulatedArm(robot, cfg)
    ref.reset()
    mj = MujocoArm(robot, cfg)
    mj.reset()
    for _ in range(500):
        ref.step(zero, DT)
        mj.step(zero, DT)
    assert np.max(np.abs(ref.q - robot.q_home)) > 0.1  # it did swing
    np.testing.assert_allclose(mj.q, ref.q, atol=1e-6)


@pytest.mark.parametrize("name", ["artra2", "ur5", "panda"])
def test_gravity_compensation_from_the_controllers_model_holds_the_arm_still(robots, name):
    """τ = g(q) computed by Pinocchio on the controller's model holds MuJoCo's arm: < 1e-6 rad in 1 s."""
    robot = robots[name]
    arm = MujocoArm(robot, PlantConfig.ideal())
    arm.reset()
    model, data = robot.model, robot.model.createData()
    qs = hold(arm, lambda a: pin.computeGeneralizedGravity(model, data, a.q).copy(), 1.0)
    assert np.max(np.abs(qs - robot.q_home)) < 1e-6


@pytest.mark.parametrize("name", ["artra2", "ur5"])
@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.02, -0.01, 0.03)])
def test_static_payload_is_sensed_as_its_weight_on_the_arm_in_the_sensor_frame(robots, name, offset):
    """A held 0.5 kg payload: MuJoCo's force/torque sensors give f = m g (downwards, acting on
    the arm) and its moment about the sensor origin, in the sensor frame — SimulatedArm's value."""
    robot = robots[name]
    m = 0.5  # [kg]
    arm = MujocoArm(robot, PlantConfig.ideal())
    arm.attach_payload(m, offset)
    arm.reset()  # the actuators start at the plant's gravity torque, payload included
    hold(arm, lambda a: a.gravity_torque(), 0.2)
    w = arm.true_wrench()

    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, arm.q)
    oMs, oMt = data.oMf[robot.sensor_frame_id], data.oMf[robot.frame_id]
    f = np.array([0.0, 0.0, -m * G])  # weight of the payload, acting on the arm (world)
    r = oMt.translation + oMt.rotation @ np.asarray(offset) - oMs.translation
    np.testing.assert_allclose(w[:3], oMs.rotation.T @ f, atol=1e-6)
    np.testing.assert_allclose(w[3:], oMs.rotation.T @ np.cross(r, f), atol=1e-6)
    assert (oMs.rotation @ w[:3])[2] == pytest.approx(-m * G, abs=1e-6)  # down, on the arm

    ref = SimulatedArm(robot, PlantConfig.ideal())
    ref.reset(arm.q)
    ref.attach_payload(m, offset)
    np.testing.assert_allclose(w, ref.true_wrench(), atol=1e-6)


def test_environment_force_is_sensed_and_the_disturbance_is_not(robots):
    robot = robots["ur5"]
    arm = MujocoArm(robot, PlantConfig.ideal())
    arm.reset()
    arm.disturbance_force[:] = (0.0, 0.0, -20.0)
    arm.step(np.zeros(robot.nv), DT)
    np.testing.assert_allclose(arm.true_wrench(), 0.0, atol=1e-9)  # no mass beyond the sensor
    push = np.array([3.0, -4.0, 5.0])
    arm.disturbance_force[:] = 0.0
    arm.environment = lambda p, v: push
    arm.step(np.zeros(robot.nv), DT)
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, arm.q)
    R = data.oMf[robot.sensor_frame_id].rotation
    np.testing.assert_allclose(arm.true_wrench()[:3], R.T @ push, atol=1e-9)


def test_brakes_engage_after_the_delay_and_hold_the_geared_arm(robots):
    """Zero torque on the geared artra2 and the brakes requested: not engaged at 10 ms, engaged
    from 20 ms; the arm sags < 2 mrad before they hold, then moves < 1 µrad in 0.9 s; released,
    it falls."""
    robot = robots["artra2"]
    cfg = PlantConfig()
    arm = MujocoArm(robot, cfg, seed=1)
    arm.reset()
    zero = np.zeros(robot.nv)
    arm.set_brake(True)
    for _ in range(10):
        arm.step(zero, DT)
    assert not arm.brake_engaged
    qs = hold(arm, lambda a: zero, 0.09)
    assert arm.brake_engaged
    assert np.max(np.abs(qs - robot.q_home)) < 2e-3
    held = hold(arm, lambda a: zero, 0.9)
    assert np.max(np.abs(held - qs[-1])) < 1e-6
    arm.set_brake(False)
    assert not arm.brake_engaged
    fall = hold(arm, lambda a: zero, 0.2)
    assert np.max(np.abs(fall[-1] - held[-1])) > 1e-2


# --- the paper's experiment on MuJoCo --------------------------------------------------------

def test_pd_steady_state_error_is_a_quarter_of_conventional_on_mujoco(robots):
    """Exact-model, frictionless MuJoCo plant, unsensed constant -3 N vertical force:
    e_ss(PD) / e_ss(conventional) = K_o / (K_o + K_p) = 0.25 (SPEC §3), and conventional d / K_o."""
    robot = robots["artra2"]
    exp = Experiment()
    d = -3.0  # [N]
    e_ss = {}
    for mode in ("conventional", "pd"):
        ctrl = exp.controller(robot, 0.4, mode)
        arm = MujocoArm(robot, PlantConfig.ideal())
        arm.reset()
        arm.disturbance_force[:] = (0.0, 0.0, d)
        z0 = arm.endpoint_position()[2]
        s = arm.read()
        ctrl.reset(s.q, s.v)
        for k in range(5000):
            s = arm.read()
            assert not s.wrench.any()  # the disturbance is not sensed
            arm.step(ctrl.update(s.q, s.v, s.wrench, DT if k else 0.0), DT)
        e_ss[mode] = arm.endpoint_position()[2] - z0
    k_o = exp.impedance(0.4).stiffness[1]
    assert e_ss["conventional"] == pytest.approx(d / k_o, rel=0.03)
    assert e_ss["pd"] / e_ss["conventional"] == pytest.approx(0.25, abs=0.03)


@pytest.fixture(scope="module")
def mujoco_demo(tmp_path_factory):
    """``impedance demo --plant mujoco`` over 4 s (the load at 1 s, the steady-state error over
    the last second): 6 cases, about 20 s of CPU."""
    out = tmp_path_factory.mktemp("demo_mujoco")
    code = main(["demo", "--plant", "mujoco", "--duration", "4", "--jobs", "2",
                 "--json", str(out / "demo.json"), "--plot", str(out / "fig6.png")])
    return code, json.loads((out / "demo.json").read_text())


def test_demo_cli_runs_on_the_mujoco_plant_with_the_same_json(mujoco_demo):
    code, data = mujoco_demo
    assert code == 0
    assert list(data) == ["cases"]
    assert {(c["mode"], c["zeta"]) for c in data["cases"]} == {
        (m, z) for m in ("conventional", "pd", "pid") for z in (0.4, 0.1)
    }
    for c in data["cases"]:
        assert set(c) == {"mode", "zeta", "peak_error_m", "steady_state_error_m",
                          "settling_time_s", "stable", "peak_torque_nm"}
        assert c["stable"] is True


@pytest.mark.parametrize("zeta", [0.4, 0.1])
def test_demo_on_mujoco_reproduces_the_papers_qualitative_result(mujoco_demo, zeta):
    """PD's steady-state error below conventional's, PID's under 5 % of it (2–3 % at 4 s, 0.2 %
    at the demo's 7 s), both compensators' peaks below conventional's."""
    by_mode = {c["mode"]: c for c in mujoco_demo[1]["cases"] if c["zeta"] == zeta}
    conv, pd, pid = by_mode["conventional"], by_mode["pd"], by_mode["pid"]
    assert pd["steady_state_error_m"] < conv["steady_state_error_m"]
    assert pid["steady_state_error_m"] < 0.05 * conv["steady_state_error_m"]
    assert pd["peak_error_m"] < conv["peak_error_m"]
    assert pid["peak_error_m"] < conv["peak_error_m"]


def test_an_unknown_plant_is_refused():
    with pytest.raises(ValueError, match="plant_engine"):
        Experiment(plant_engine="bullet")
    with pytest.raises(SystemExit) as stop:
        main(["demo", "--plant", "bullet"])
    assert stop.value.code == 2
