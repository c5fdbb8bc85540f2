"""The simulated geared arm: what its sensors report and how its imperfections act."""

import numpy as np
import pinocchio as pin
import pytest

from rt.sim import PlantConfig, SimulatedArm


def test_static_payload_reads_its_weight_in_the_sensor_frame(artra2):
    arm = SimulatedArm(artra2, PlantConfig.ideal())
    arm.reset()
    arm.attach_payload(0.5)
    w = arm.read().wrench
    m = artra2.model
    d = m.createData()
    pin.framesForwardKinematics(m, d, arm.q)
    R = d.oMf[artra2.sensor_frame_id].rotation
    f_world = R @ w[:3]
    np.testing.assert_allclose(f_world, [0.0, 0.0, -0.5 * 9.81], atol=1e-9)
    # moment about the sensor: the load hangs 0.05 m further out along the forearm
    r = d.oMf[artra2.frame_id].translation - d.oMf[artra2.sensor_frame_id].translation
    np.testing.assert_allclose(R @ w[3:], np.cross(r, f_world), atol=1e-9)


def test_ideal_plant_with_gravity_compensation_stays_put(artra2):
    arm = SimulatedArm(artra2, PlantConfig.ideal())
    arm.reset()
    for _ in range(200):
        arm.step(arm.gravity_torque(), 1e-3)
    np.testing.assert_allclose(arm.q, artra2.q_home, atol=1e-6)


def test_friction_holds_a_small_torque_and_yields_to_a_large_one(artra2):
    cfg = PlantConfig(torque_lag_hz=None, velocity_noise=0.0, force_noise=0.0)
    arm = SimulatedArm(artra2, cfg)
    arm.reset()
    g = arm.gravity_torque()
    small = g + np.array([0.5 * arm.coulomb[0], 0.0])
    for _ in range(300):
        arm.step(small, 1e-3)
    np.testing.assert_allclose(arm.q, artra2.q_home, atol=1e-5)  # stuck
    large = g + np.array([3.0 * arm.coulomb[0], 0.0])
    for _ in range(300):
        arm.step(large, 1e-3)
    assert abs(arm.q[0] - artra2.q_home[0]) > 1e-2  # broke away


def test_torque_lag_is_first_order_at_20_hz(artra2):
    cfg = PlantConfig(friction_scale=0.0, viscous_scale=0.0, linearity_error=0.0)
    arm = SimulatedArm(artra2, cfg)
    arm.reset()
    start = arm.tau_actuator.copy()
    target = start + 10.0
    tau_c = 1.0 / (2 * np.pi * 20.0)
    arm.step(target, tau_c)
    np.testing.assert_allclose(arm.tau_actuator - start, 10.0 * (1 - np.exp(-1.0)), rtol=1e-2)


def test_non_finite_command_never_reaches_the_plant(artra2):
    arm = SimulatedArm(artra2)
    arm.reset()
    with pytest.raises(ValueError, match="tau_cmd"):
        arm.step(np.array([np.nan, 0.0]), 1e-3)


def test_sensors_are_quantised_and_noisy_but_unbiased(artra2):
    arm = SimulatedArm(artra2, PlantConfig(), seed=3)
    arm.reset()
    vs = np.array([arm.read().v.copy() for _ in range(2000)])
    assert abs(vs.mean()) < 2e-4 and 1e-3 < vs.std() < 3e-3
    q = arm.read().q
    res = PlantConfig().encoder_resolution
    np.testing.assert_allclose(q / res, np.round(q / res), atol=1e-6)
