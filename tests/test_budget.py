"""The battery's torque budget (controller.validation.budget): its two predictions held against
closed-loop simulation, and the design rules built on them."""

import dataclasses
import importlib

import numpy as np
import pinocchio as pin
import pytest

from controller import load_robot
from controller.analysis import _discrete_plant, _model_terms, force_step_torque
from controller.validation import battery, budget
from controller.validation.discover import example_robot_data_jobs
from rt.sim import PlantConfig, SimulatedArm

_design = importlib.import_module("controller.validation.design")


def _erd_robot(label):
    return next(j for j in example_robot_data_jobs() if j.label == label).load()


def _plant(robot, armature, velocity_noise=0.0, seed=0):
    """The analysis's plant: the controller's model, the design's armature, the 20 Hz lag;
    no friction, no model error, only the velocity noise asked."""
    cfg = dataclasses.replace(PlantConfig.ideal(physics_dt=1e-4), torque_lag_hz=20.0,
                              armature=armature, velocity_noise=velocity_noise)
    arm = SimulatedArm(robot, cfg, seed=seed)
    arm.tau_actuator[:] = pin.computeGeneralizedGravity(robot.model, robot.model.createData(),
                                                        arm.q)
    return arm


def _with_armature(robot, armature):
    model = robot.model.copy()
    model.armature = np.asarray(armature, dtype=float).copy()
    return model


def _run(ctrl, arm, seconds, at=None, force=None):
    """Commanded torques of ``seconds`` of closed loop; ``force`` (sensed and applied) from
    cycle ``at`` on."""
    ctrl.reset(arm.q, np.zeros(arm.model.nv))
    out = []
    for k in range(int(round(seconds / 1e-3))):
        if k == at:
            arm.environment = lambda p, v: force
        s = arm.read()
        tau = ctrl.update(s.q, s.v, s.wrench, 1e-3 if k else 0.0)
        out.append(tau.copy())
        arm.step(tau, 1e-3)
    return np.array(out)


@pytest.mark.parametrize("name, mode", [("panda", "pid"), ("xarm7", "pd"),
                                        ("artra3", "conventional")])
def test_the_step_transient_is_the_simulated_one(name, mode):
    """force_step_torque (the linearised loop driven by a sensed and applied force) against
    the simulated law on its own model with the armature and the lag: the commanded torque's
    change after a 2 N step, cycle by cycle, within 3 % of its peak."""
    robot = load_robot(name)
    setup = _design.design(robot)
    unit = np.array([0.0, 0.0, -1.0])
    f = 2.0
    predicted = f * force_step_torque(
        robot, setup.task, setup.impedance, setup.compensator, mode, unit,
        joint_damping=setup.joint_damping, posture_stiffness=setup.posture_stiffness,
        plant_model=_with_armature(robot, setup.armature), seconds=1.5)
    ctrl = _design.controller_for(robot, setup, mode)
    at = 300
    taus = _run(ctrl, _plant(robot, setup.armature), 1.8, at=at, force=f * unit)
    simulated = taus[at:] - taus[at - 1]
    peak = float(np.max(np.abs(predicted)))
    assert float(np.max(np.abs(simulated - predicted))) <= 0.03 * peak, peak
    assert peak > f * float(np.max(np.abs(_jacobian_t(robot) @ unit))) * 0.5  # not a trivial 0


@pytest.mark.parametrize("name, mode", [("panda", "pid"), ("xarm7", "pd"),
                                        ("artra3", "conventional")])
def test_the_step_transient_is_the_law_on_the_linear_plant(name, mode):
    """The same, on the linear plant the analysis assumes (its ZOH matrices, driven by the
    ImpedanceController itself at the state's configuration and velocity): equal to 1e-4 of the
    peak, which a force sensed one cycle late (7e-3) or an integral a cycle behind would break.
    The force is off every axis and the Panda's task is a pose: the sensed moment about the
    control frame and the task's rotational rows take part."""
    robot = load_robot(name)
    setup = _design.design(robot)
    model, data = robot.model, robot.model.createData()
    q0, nv = robot.q_home.copy(), robot.nv
    plant = _with_armature(robot, setup.armature)
    M, G = _model_terms(plant, q0)
    Ad, Bd, B_ext = _discrete_plant(M, G, np.zeros((nv, nv)), 1e-3, 20.0, external=True)
    unit = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])
    cycles = 600
    predicted = force_step_torque(
        robot, setup.task, setup.impedance, setup.compensator, mode, unit,
        joint_damping=setup.joint_damping, posture_stiffness=setup.posture_stiffness,
        plant_model=plant, seconds=cycles * 1e-3)
    ctrl = _design.controller_for(robot, setup, mode)
    ctrl.reset(q0, np.zeros(nv))
    g0 = pin.computeGeneralizedGravity(model, data, q0).copy()
    f = 1e-4 * unit  # small: the loop stays linear
    x = np.zeros(3 * nv)  # (δq, v, τ_a − g0)
    out, before = [], None
    for k in range(-50, cycles):
        q, v = pin.integrate(model, q0, x[:nv]), x[nv:2 * nv]
        pin.framesForwardKinematics(model, data, q)
        oMs, oMe = data.oMf[robot.sensor_frame_id], data.oMf[robot.frame_id]
        fk = f if k >= 0 else 0.0 * f
        moment = np.cross(oMe.translation - oMs.translation, fk)
        wrench = np.concatenate([oMs.rotation.T @ fk, oMs.rotation.T @ moment])
        tau = ctrl.update(q, v, wrench, 1e-3 if k > -50 else 0.0).copy()
        if k == -1:
            before = tau
        if k >= 0:
            out.append(tau)
        J = pin.computeFrameJacobian(model, data, q, robot.frame_id,
                                     pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
        x = Ad @ x + Bd @ (tau - g0) + B_ext @ (J.T @ fk)
    simulated = (np.array(out) - before) / 1e-4
    peak = float(np.max(np.abs(predicted)))
    assert float(np.max(np.abs(simulated - predicted))) <= 1e-4 * peak


def _jacobian_t(robot):
    data = robot.model.createData()
    J = pin.computeFrameJacobian(robot.model, data, robot.q_home, robot.frame_id,
                                 pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    return J[:3].T


@pytest.mark.parametrize("name, filter_hz", [("panda", 40.0), ("panda", 10.0), ("ur5", 40.0)])
def test_the_torque_noise_is_the_simulated_one(name, filter_hz):
    """velocity_noise_torque against the simulated law's commanded torque with only the
    velocity sensor's noise (2 mrad/s): one standard deviation within 5 % on the joint the
    noise loads most (of its rating), within 20 % on every joint (the prediction is open loop:
    the Panda's last wrist joint, 0.04 N·m of noise, moves with it and reads 17 % more)."""
    robot = load_robot(name)
    setup = dataclasses.replace(_design.design(robot), acceleration_filter_hz=filter_hz)
    ctrl = _design.controller_for(robot, setup, "pid")
    taus = _run(ctrl, _plant(robot, setup.armature, velocity_noise=budget.VELOCITY_NOISE), 4.0)
    measured = taus[500:].std(axis=0)
    predicted = budget.velocity_noise_torque(robot, setup.task, setup.impedance,
                                             setup.compensator, "pid", setup.joint_damping,
                                             filter_hz)
    assert np.allclose(measured, predicted, rtol=0.20), (measured, predicted)
    j = int(np.argmax(predicted / np.asarray(robot.torque_limit)))
    assert measured[j] == pytest.approx(predicted[j], rel=0.05)


def test_the_design_lowers_the_acceleration_filter_where_the_noise_would_saturate():
    """simple_humanoid's waist (21 kg·m² of joint inertia, rated 30 N·m): 2 mrad/s of velocity
    noise through the 40 Hz estimator is 3σ = 95 % of WAIST_R's rating on the right arm's
    chain (21 % at 10 Hz, 8 % at 5 Hz). The design lowers the
    cut-off until it fits NOISE_LOAD_MAX, keeps the loop stable, and says so in the rule; an
    arm whose noise fits keeps the law's default."""
    robot = _erd_robot("simple_humanoid:r_wrist")
    setup = _design.design(robot)
    gains = _design.Gains(setup.impedance, setup.compensator, setup.joint_damping,
                          setup.posture_stiffness, setup.gain_rule, setup.stability)
    assert np.max(budget.noise_share(robot, setup.task, gains, 40.0)) > 0.8
    assert setup.acceleration_filter_hz < 40.0
    assert np.max(budget.noise_share(robot, setup.task, gains,
                                     setup.acceleration_filter_hz)) <= budget.NOISE_LOAD_MAX
    assert setup.stability.stable
    assert f"acceleration filter {setup.acceleration_filter_hz:g} Hz" in setup.gain_rule
    panda = _design.design(load_robot("panda"))
    assert panda.acceleration_filter_hz == 40.0 and "acceleration filter" not in panda.gain_rule


def test_the_force_step_keeps_its_transient_within_the_load_budget():
    """simple_humanoid's left arm: K_o × 37 mm asked 72 N, 60 % of the waist's rating at rest
    but 130 % at the PID's peak 0.56 s later (the joint damping resisting the task's motion);
    the step is now sized on the transient: its peak, every mode, within STEP_LOAD_MAX."""
    robot = _erd_robot("simple_humanoid:l_wrist")
    setup = _design.design(robot)
    gains = _design.Gains(setup.impedance, setup.compensator, setup.joint_damping,
                          setup.posture_stiffness, setup.gain_rule, setup.stability)
    f = float(np.linalg.norm(setup.force))
    unit = setup.force / f
    plant = _design.plant_robot(robot)
    g, jt = _design.static_load(robot, plant)
    before = g - jt @ setup.hold_disturbance
    response = budget.step_response(robot, setup.task, gains, unit,
                                    _design.design_plant_model(robot, setup.armature),
                                    setup.acceleration_filter_hz, 1e-3)
    limit = np.asarray(robot.torque_limit)
    peak = np.max(np.abs(before + f * response) / limit)
    assert peak <= budget.STEP_LOAD_MAX + 1e-9
    static = np.max(np.abs(before - jt @ setup.force) / limit)
    assert static < peak  # the transient, not the static load, sized it
    k_step = float(setup.impedance.stiffness[setup.force_axis])
    assert f < 0.7 * k_step * 0.037  # cut from the 5 cm rule's push


def test_the_singular_approach_slows_where_the_law_on_its_own_model_would_saturate():
    """The pace: the law on its own model (no friction, noise or lag) follows the approach
    within STEP_LOAD_MAX — the Panda at the nominal pace; simple_humanoid's arm, whose waist
    saturated on 73 % of the approach from its joint damping, only slowed (0.95 of a rating at
    2×, 0.86 at 3×, 0.82 at 4×: the slowest pace tried, which the battery then takes; it took
    3× on 2026-12-21, with other versions of numpy and scipy). The battery then runs at that
    pace and passes its PID runs unsaturated."""
    assert battery.singular_pace(load_robot("panda"), _design.design(load_robot("panda"))) == 1.0
    robot = _erd_robot("simple_humanoid:l_wrist")
    setup = _design.design(robot)
    pace = battery.singular_pace(robot, setup)
    assert pace in battery.SINGULAR_SLOWDOWNS and pace >= 3.0
    job = next(j for j in example_robot_data_jobs() if j.label == "simple_humanoid:l_wrist")
    slow = battery.approach_singular(robot, dataclasses.replace(setup, singular_slowdown=pace),
                                     job, "pid")
    assert slow["stable"] and slow["saturation"] <= 0.01 and slow["slowdown"] == pace
